"""The protected law's traffic input path: bad reports ignored, counted, repaired or coasted."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavform.laws.signals import Obstacle
from mavform.laws.traffic import MemberVelocity, TrafficInput, TrafficInputConfig


def report(
    ident: str, n: float, e: float, vn: float = 0.0, ve: float = 0.0, t: float | None = None
) -> Obstacle:
    return Obstacle(ident, "traffic", n, e, vn, ve, t)


def test_a_good_report_passes_unchanged() -> None:
    ti = TrafficInput()
    out = ti.update(1.0, [report("traffic-a", 100.0, 50.0, -10.0, 2.0)])
    assert [(o.ident, o.north_m, o.east_m, o.north_mps, o.east_mps) for o in out] == [
        ("traffic-a", 100.0, 50.0, -10.0, 2.0)
    ]
    assert ti.counters.reports == 1 and ti.counters.bad_position == 0


def test_non_finite_positions_are_ignored_and_counted() -> None:
    ti = TrafficInput()
    out = ti.update(0.0, [report("traffic-a", math.nan, 0.0), report("traffic-b", 0.0, math.inf)])
    assert out == [] and ti.counters.bad_position == 2


@pytest.mark.parametrize("bad", [(math.nan, 0.0), (0.0, math.inf), (250.0, 0.0), (90.0, 90.0)])
def test_absurd_velocities_are_replaced_by_the_positions_own(bad: tuple[float, float]) -> None:
    ti = TrafficInput(TrafficInputConfig(max_speed_mps=100.0))
    # The aircraft really flies 10 m/s north; its reported velocity is garbage.
    for k in range(5):
        t = 0.2 * k
        out = ti.update(t, [report("traffic-a", 10.0 * t, 0.0, *bad, t)])
    assert ti.counters.bad_velocity == 5
    assert out[0].north_mps == pytest.approx(10.0) and out[0].east_mps == pytest.approx(0.0)


def test_duplicate_addresses_become_separate_tracks() -> None:
    ti = TrafficInput()
    # Two aircraft squawk one ICAO address, 2 km apart: both are kept (and avoided).
    a, b = report("traffic-a", 0.0, 0.0, 10.0, 0.0), report("traffic-a", 2000.0, 0.0, -10.0, 0.0)
    out = ti.update(0.0, [a, b])
    assert sorted(o.ident for o in out) == ["traffic-a", "traffic-a#2"]
    assert ti.counters.duplicates == 1 and ti.counters.split == 1
    out = ti.update(
        1.0,
        [report("traffic-a", 10.0, 0.0, 10.0, 0.0), report("traffic-a", 1990.0, 0.0, -10.0, 0.0)],
    )
    by = {o.ident: o for o in out}
    assert by["traffic-a"].north_m == pytest.approx(10.0)
    assert by["traffic-a#2"].north_m == pytest.approx(1990.0)
    assert ti.counters.split == 1  # each report found its own track again


def test_stopped_reports_are_dead_reckoned_then_dropped() -> None:
    ti = TrafficInput(TrafficInputConfig(coast_s=5.0))
    ti.update(0.0, [report("traffic-a", 0.0, 0.0, 10.0, -5.0)])
    out = ti.update(3.0, [])
    assert len(out) == 1 and (out[0].north_m, out[0].east_m) == pytest.approx((30.0, -15.0))
    assert ti.counters.coasting == 1
    assert ti.update(5.0, [])  # still within coast_s
    assert ti.update(5.05, []) == [] and ti.counters.expired == 1


def test_stale_and_future_stamps() -> None:
    ti = TrafficInput(TrafficInputConfig(coast_s=5.0))
    assert ti.update(20.0, [report("traffic-a", 0.0, 0.0, 10.0, 0.0, t=10.0)]) == []
    assert ti.counters.stale == 1
    out = ti.update(20.0, [report("traffic-b", 0.0, 0.0, 10.0, 0.0, t=25.0)])
    assert ti.counters.future == 1 and out[0].north_m == 0.0  # taken as current
    # A late report is carried to the tick time along its velocity.
    out = ti.update(21.0, [report("traffic-b", 5.0, 0.0, 10.0, 0.0, t=20.5)])
    assert out[0].north_m == pytest.approx(10.0)


def test_garbage_never_crashes() -> None:
    rng = np.random.default_rng(7)
    ti = TrafficInput()
    values = [math.nan, math.inf, -math.inf, 1e300, -1e300, 0.0, 5.0, -3.0]
    for k in range(300):
        reps = [
            report(
                f"traffic-{int(rng.integers(3))}",
                float(rng.choice(values) * rng.uniform(0, 1)),
                float(rng.choice(values)),
                float(rng.choice(values)),
                float(rng.choice(values)),
                None if rng.random() < 0.5 else float(rng.choice(values)),
            )
            for _ in range(int(rng.integers(4)))
        ]
        out = ti.update(0.05 * k, reps)
        for o in out:
            assert math.isfinite(o.north_m) and math.isfinite(o.east_m)
            assert math.isfinite(o.north_mps) and math.isfinite(o.east_mps)
            assert math.hypot(o.north_mps, o.east_mps) <= ti.config.max_speed_mps


def test_member_velocity_follows_positions_when_the_report_lies() -> None:
    mv = MemberVelocity(window_s=1.0, tolerance_mps=2.0)
    # A departed UAV spirals in place but still reports 10 m/s along its heading.
    for k in range(40):
        v = mv.update(2, 0.05 * k, 500.0, 300.0, (10.0, 0.0))
    assert v == pytest.approx((0.0, 0.0), abs=1e-9)
    # A UAV that flies what it reports keeps its report.
    for k in range(40):
        v = mv.update(3, 0.05 * k, 10.0 * 0.05 * k, 0.0, (10.0, 0.0))
    assert v == (10.0, 0.0)
