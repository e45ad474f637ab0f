"""The look-ahead safety filter: pass-through, one flyable turn, sides held, limits kept."""

from __future__ import annotations

import math

import pytest

from mavform.laws.safety import FilterObstacle, SafetyConfig, SafetyFilter
from mavlayer.flight import coordinated_turn_rate_rps_scalar

BAND = (5.0, 20.0)


def fly(
    obstacle: tuple[float, float, float, float],
    seconds: float = 80.0,
    config: SafetyConfig | None = None,
    speed: float = 10.0,
) -> dict:
    """Close the loop on an exact unicycle flying north, the nominal straight and level."""
    f = SafetyFilter(config or SafetyConfig())
    n = e = psi = 0.0
    v = speed
    on, oe, ovn, ove = obstacle
    dt = 0.05
    rec: dict = {"d": [], "w": [], "v": [], "active": [], "feasible": [], "sides": [], "rel": []}
    for k in range(round(seconds / dt)):
        t = k * dt
        ob = FilterObstacle("traffic-x", on + ovn * t, oe + ove * t, ovn, ove)
        dec = f.step("uav", n, e, psi, v, speed, 0.0, BAND, [ob])
        rec["d"].append(math.hypot(ob.north_m - n, ob.east_m - e))
        rec["rel"].append((ob.north_m - n, ob.east_m - e))
        rec["w"].append(dec.turn_rate_rps)
        rec["v"].append(dec.speed_mps)
        rec["active"].append(dec.active)
        rec["feasible"].append(dec.feasible)
        rec["sides"].append(dict(f.sides))
        v = dec.speed_mps
        half = 0.5 * dec.turn_rate_rps * dt
        n += v * dt * math.cos(psi + half)
        e += v * dt * math.sin(psi + half)
        psi += dec.turn_rate_rps * dt
    rec["filter"] = f
    return rec


def reversals(w: list[float], thr: float = 0.02) -> int:
    side, count = 0, 0
    for x in w:
        if x > thr:
            count += side < 0
            side = 1
        elif x < -thr:
            count += side > 0
            side = -1
    return count


def test_a_safe_nominal_passes_through_unchanged() -> None:
    f = SafetyFilter(SafetyConfig())
    far = FilterObstacle("traffic-x", 3000.0, 3000.0, 0.0, 0.0)
    dec = f.step("uav", 0.0, 0.0, 0.3, 10.0, 10.37, 0.0123, BAND, [far])
    assert (dec.speed_mps, dec.turn_rate_rps, dec.active) == (10.37, 0.0123, False)
    dec = f.step("uav", 0.0, 0.0, 0.3, 10.0, 10.37, 0.0123, BAND, [])
    assert (dec.speed_mps, dec.turn_rate_rps) == (10.37, 0.0123) and dec.cpa_m == math.inf


def test_head_on_one_turn_right_and_d_min_kept() -> None:
    # 15 m/s obstacle 1500 m dead ahead on the reciprocal course: a collision in 60 s.
    r = fly((1500.0, 0.0, -15.0, 0.0))
    assert min(r["d"]) >= 55.0  # d_safe = 60 m predicted, d_min = 50 m
    first = next(w for w, a in zip(r["w"], r["active"], strict=True) if a)
    assert first > 0.0  # head-on: turn right
    assert reversals(r["w"]) <= 1  # one turn away, one back
    w_max = coordinated_turn_rate_rps_scalar(10.0, math.radians(30.0), min_speed_mps=0.1)
    assert max(abs(w) for w in r["w"]) <= w_max + 1e-12
    assert all(BAND[0] <= v <= BAND[1] for v in r["v"])
    assert all(r["feasible"])
    assert r["filter"].sides == {}  # released once the obstacle is behind


def test_crossing_from_the_right_is_passed_behind() -> None:
    # 15 m/s from the right, 90 deg to the course, on a collision course in 40 s.
    r = fly((400.0, 600.0, 0.0, -15.0))
    assert min(r["d"]) >= 55.0
    # Where it crosses the UAV's track (east offset changes sign) it is ahead: passed behind.
    k = next(i for i, (dn, de) in enumerate(r["rel"]) if de < 0.0)
    assert r["rel"][k][0] > 0.0
    assert reversals(r["w"]) <= 1


def test_the_side_is_held_while_the_obstacle_crosses_the_heading() -> None:
    # An obstacle that crosses the UAV's heading from right to left while it closes.
    r = fly((700.0, 150.0, -12.0, -4.0))
    held = [s["uav", "traffic-x"] for s in r["sides"] if ("uav", "traffic-x") in s]
    assert held and len(set(held)) == 1  # chosen once, never flipped
    assert min(r["d"]) >= 55.0


def test_too_late_is_best_effort_not_a_crash() -> None:
    f = SafetyFilter(SafetyConfig())
    close = FilterObstacle("traffic-x", 25.0, 5.0, -15.0, 0.0)  # 25 m ahead, closing fast
    dec = f.step("uav", 0.0, 0.0, 0.0, 10.0, 10.0, 0.0, BAND, [close])
    assert dec.active and not dec.feasible
    assert math.isfinite(dec.turn_rate_rps) and dec.turn_rate_rps < 0.0  # away, to the left
    assert BAND[0] <= dec.speed_mps <= BAND[1]


def test_members_are_predicted_over_their_own_horizon() -> None:
    cfg = SafetyConfig(horizon_s=30.0, member_horizon_s=10.0)
    # 400 m ahead, closing at 20 m/s: a conflict in 20 s; traffic engages, a member not yet.
    traffic = SafetyFilter(cfg).step(
        "uav", 0, 0, 0, 10, 10, 0, BAND, [FilterObstacle("t", 400.0, 0.0, -10.0, 0.0)]
    )
    member = SafetyFilter(cfg).step(
        "uav", 0, 0, 0, 10, 10, 0, BAND, [FilterObstacle("uav-3", 400.0, 0.0, -10.0, 0.0, True)]
    )
    assert traffic.active and not member.active


@pytest.mark.parametrize("speed", [10.0, 20.0])
def test_overtaking_traffic_is_let_by_not_outrun(speed: float) -> None:
    # 1.5 x faster, dead astern, collision course: the UAV must not flee at full speed.
    r = fly((-300.0, 0.0, 1.5 * speed, 0.0), seconds=120.0, speed=speed)
    assert min(r["d"]) >= 55.0
    assert r["filter"].sides == {}  # the encounter ends: the obstacle is past
