"""The quiet followers' nominals as arrays (mavform.laws.quiet): the scalar law's bits.

``pi_law`` against ``ProtectedLaw._pi`` on random states, saturating and not;
and whole formations flown with the batch and without it, every command and
diagnostic compared at every tick, with traffic crossing and a fault held at
trim, so that followers enter and leave the batch.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavform.laws import quiet
from mavform.laws.controller import FormationController
from mavform.laws.signals import VehicleState
from mavform.scenario.loader import Scenario
from mavlayer.flight import coordinated_turn_rate_rps_scalar
from tests.unit.test_protected_index import dense_grid
from tools.bench_controller import closed_loop


def _law(scenario: Scenario):  # type: ignore[no-untyped-def]
    ctl = FormationController(scenario)
    law = ctl._protected
    assert law is not None
    return ctl, law


def test_py_min_and_max_keep_pythons_ties_and_signed_zeros() -> None:
    a = np.array([0.0, -0.0, 1.0, 2.0, -0.0])
    b = np.array([-0.0, 0.0, 1.0, 1.0, -1.0])
    for i in range(a.size):
        for got, want in ((quiet.py_min, min), (quiet.py_max, max)):
            value = float(got(a, b)[i])
            expect = want(float(a[i]), float(b[i]))
            assert value == expect and math.copysign(1.0, value) == math.copysign(1.0, expect)


@pytest.mark.parametrize("spread", [1.0, 30.0, 400.0])
def test_pi_law_is_the_scalar_pi_bit_for_bit(spread: float) -> None:
    scenario = dense_grid(29, 60.0, jitter_m=10.0, seed=4)
    _ctl, law = _law(scenario)
    rng = np.random.default_rng(int(spread))
    n = 2000
    lead = [
        VehicleState(
            sysid=1,
            time_s=0.0,
            north_m=float(rng.normal(0.0, spread)),
            east_m=float(rng.normal(0.0, spread)),
            down_m=0.0,
            heading_rad=float(rng.uniform(-4.0, 4.0)),
            speed_mps=float(rng.uniform(5.0, 20.0)),
            turn_rate_rps=float(rng.uniform(-0.2, 0.2)),
            bank_rad=0.0,
        )
        for _ in range(n)
    ]
    # Half near their slot (small errors: the limits mostly open), half anywhere.
    near = np.arange(n) % 2 == 0
    sigma = np.where(near, 0.02 * spread, spread)
    f, lat = law.slot_f[2], law.slot_l[2]
    own = []
    for i, ld in enumerate(lead):
        c, s_ = math.cos(ld.heading_rad), math.sin(ld.heading_rad)
        own.append(
            VehicleState(
                sysid=2,
                time_s=0.0,
                north_m=ld.north_m + f * c - lat * s_ + float(rng.normal(0.0, sigma[i])),
                east_m=ld.east_m + f * s_ + lat * c + float(rng.normal(0.0, sigma[i])),
                down_m=0.0,
                heading_rad=ld.heading_rad
                + float(rng.normal(0.0, 0.05) if near[i] else rng.uniform(-4.0, 4.0)),
                speed_mps=float(rng.uniform(5.0, 20.0)),
                turn_rate_rps=0.0,
                bank_rad=0.0,
            )
        )
    int_f = rng.normal(0.0, 1.0, n) * sigma
    int_l = rng.normal(0.0, 1.0, n) * sigma
    speed = np.array([o.speed_mps for o in own])
    w_max = coordinated_turn_rate_rps_scalar(speed, law.bank_rad, min_speed_mps=0.1)
    assert isinstance(w_max, np.ndarray)
    got = quiet.pi_law(
        law._pi_gains,
        quiet.PiInputs(
            np.array([o.north_m for o in own]),
            np.array([o.east_m for o in own]),
            np.array([o.heading_rad for o in own]),
            np.array([o.north_m for o in lead]),
            np.array([o.east_m for o in lead]),
            np.array([o.heading_rad for o in lead]),
            np.array([o.speed_mps for o in lead]),
            np.array([o.turn_rate_rps for o in lead]),
            np.full(n, law.slot_f[2]),
            np.full(n, law.slot_l[2]),
            int_f,
            int_l,
            w_max,
        ),
    )
    saturated = 0
    for i in range(n):
        law.int_f[2], law.int_l[2] = float(int_f[i]), float(int_l[i])
        w_m = float(
            coordinated_turn_rate_rps_scalar(own[i].speed_mps, law.bank_rad, min_speed_mps=0.1)
        )
        assert w_m == float(w_max[i])
        want = law._pi(2, own[i], lead[i], w_m, False)
        have = (
            float(got.v_star_mps[i]),
            float(got.omega_star_rps[i]),
            bool(got.saturated[i]),
            float(got.e_f_m[i]),
            float(got.e_l_m[i]),
        )
        assert repr(have) == repr(want), f"element {i}"
        saturated += want[2]
    assert 0 < saturated < n  # both branches of every limit are compared


def _fly(scenario: Scenario, batch: bool, ticks: int) -> tuple[list[str], list[int]]:
    ctl, law = _law(scenario)
    law.quiet_batch = batch
    batched: list[int] = []
    inner = law._quiet_nominals

    def counted(*args, **kwargs):  # type: ignore[no-untyped-def]
        out = inner(*args, **kwargs)
        batched.append(len(out))
        return out

    law._quiet_nominals = counted  # type: ignore[method-assign]
    record: list[str] = []
    for k, out in enumerate(closed_loop(scenario, ticks, ctl)):
        if k == 40:
            law.report_fault(9, True)  # held at trim: out of the batch for fault_trim_hold_s
        record.append(repr((sorted(out.commands.items()), sorted(out.avoidance.items()))))
        record.append(repr(out.diagnostics))
    return record, batched


@pytest.mark.parametrize(("spacing_m", "seed"), [(45.0, 1), (140.0, 3)])
def test_the_batch_gives_the_commands_of_the_scalar_law(spacing_m: float, seed: int) -> None:
    sc = dense_grid(29, spacing_m, jitter_m=0.4 * spacing_m, seed=seed)
    one_by_one, none = _fly(sc, batch=False, ticks=120)
    batched, counts = _fly(sc, batch=True, ticks=120)
    assert none == []
    # Followers enter and leave the batch (traffic, encounters, the fault), and it is
    # used: measured over 120 ticks of 29 followers, 18-29 a tick (21.4 on average) at
    # 45 m, 27-29 (28.2) at 140 m.
    assert max(counts) == 29 and min(counts) < 29
    assert sum(counts) > 0.65 * 29 * len(counts)
    for k, (a, b) in enumerate(zip(one_by_one, batched, strict=True)):
        assert a == b, f"record {k} differs"
