"""Eq 8 PI law: error dynamics, convergence (1, 2, 5 followers, chain), limits, anti-windup."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from mavform.laws.formation import FormationLaw, FormationLawError, OuterLoopConfig, pi_command
from mavform.laws.geometry import error_rates
from mavform.running.inprocess import run_inprocess
from mavform.scenario.loader import Scenario, scenario_from_dict


def formation(
    followers: list[dict[str, Any]],
    duration_s: float = 150.0,
    turn_rate_dps: float = 0.5,
    outer_loop: dict[str, Any] | None = None,
) -> Scenario:
    data: dict[str, Any] = {
        "scenario": {"name": "test", "duration_s": duration_s},
        "leader": {
            "sysid": 1,
            "start": {"north_m": 0.0, "east_m": 0.0},
            "speed_mps": 10.0,
            "turn_rate_dps": turn_rate_dps,
        },
        "follower": followers,
        "avoidance": {"enabled": False},
    }
    if outer_loop:
        data["outer_loop"] = outer_loop
    return scenario_from_dict(data)


def follower(sysid: int, slot: tuple[float, float], start: tuple[float, float], **kw: Any):
    return {
        "sysid": sysid,
        "start": {"north_m": start[0], "east_m": start[1], "heading_deg": kw.pop("hdg", 0.0)},
        "slot": {"forward_m": slot[0], "lateral_m": slot[1]},
        **kw,
    }


def final_errors(rows, sysid: int, last_s: float = 20.0) -> float:
    t_end = max(r.time_s for r in rows)
    errs = [
        math.hypot(r.e_f_m, r.e_l_m)
        for r in rows
        if r.sysid == sysid and r.time_s >= t_end - last_s
    ]
    return max(errs)


def settle_time(rows, sysid: int, threshold_m: float = 2.0) -> float:
    """First time after which the error norm stays below ``threshold_m``."""
    settled = math.inf
    for r in rows:
        if r.sysid != sysid:
            continue
        if math.hypot(r.e_f_m, r.e_l_m) >= threshold_m:
            settled = math.inf
        elif settled == math.inf:
            settled = r.time_s
    return settled


@pytest.mark.parametrize("seed", range(10))
def test_pi_law_gives_the_designed_error_dynamics(seed: int) -> None:
    # Plugging eq 8 into eq 3/7 must give e' = -kP e - kI int e (docs/equations.md).
    rng = np.random.default_rng(seed)
    cfg = OuterLoopConfig(k1p=0.3, k1i=0.01, k2p=0.25, k2i=0.02, control_point_m=7.0)
    e_f, e_l, i_f, i_l = rng.uniform(-50, 50, 4)
    d_f, d_l = rng.uniform(-150, 150, 2)
    e_psi = rng.uniform(-1.5, 1.5)
    v_l, w_l = rng.uniform(5, 20), rng.uniform(-0.2, 0.2)
    v, w = pi_command(e_f, e_l, i_f, i_l, d_f, d_l, e_psi, v_l, w_l, cfg)
    ef_dot, el_dot = error_rates(d_f, d_l, e_psi, v, w, v_l, w_l, cfg.control_point_m)
    assert float(ef_dot) == pytest.approx(-cfg.k1p * e_f - cfg.k1i * i_f, abs=1e-9)
    assert float(el_dot) == pytest.approx(-cfg.k2p * e_l - cfg.k2i * i_l, abs=1e-9)


def test_control_point_must_be_positive() -> None:
    with pytest.raises(FormationLawError, match="control_point_m"):
        FormationLaw(OuterLoopConfig(control_point_m=0.0), 1)


CASES = {
    "one": [follower(2, (-100, -100), (-130, -60))],
    "two": [
        follower(2, (-100, -100), (-70, -140)),
        follower(3, (-100, 100), (-140, 120), hdg=10.0),
    ],
    "five": [
        follower(2, (-100, -100), (-80, -130)),
        follower(3, (-100, 100), (-120, 70)),
        follower(4, (-200, -200), (-230, -180)),
        follower(5, (-200, 200), (-170, 230), hdg=-10.0),
        follower(6, (-200, 0), (-220, 30)),
    ],
    "chain": [
        follower(2, (-80, 0), (-60, 20)),
        follower(3, (-80, 0), (-170, -25), leader=2),
        follower(4, (-80, 0), (-240, 10), leader=3),
        follower(5, (-50, 60), (-270, 90), leader=4),
    ],
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_pi_converges_with_unicycles(case: str) -> None:
    scenario = formation(CASES[case], duration_s=150.0)
    rows = run_inprocess(scenario, vehicles="unicycle").rows
    for f in scenario.followers:
        initial = max(
            math.hypot(r.e_f_m, r.e_l_m) for r in rows if r.sysid == f.sysid and r.time_s < 1
        )
        assert initial > 5.0  # it really started off its slot
        assert final_errors(rows, f.sysid) < 0.5, f.sysid


def test_pi_converges_through_the_fleet_physics_chain_and_tree() -> None:
    followers = [
        follower(2, (-100, -100), (-80, -130)),
        follower(3, (-100, 100), (-120, 70)),
        follower(4, (-80, 0), (-200, -80), leader=2),
    ]
    scenario = formation(followers, duration_s=150.0)
    rows = run_inprocess(scenario, vehicles="fleet").rows
    for f in scenario.followers:
        assert final_errors(rows, f.sysid) < 0.5, f.sysid


def _law(anti_windup: bool) -> FormationLaw:
    return FormationLaw(OuterLoopConfig(anti_windup=anti_windup), 2)


def _big_error_step(law: FormationLaw, hold=None):
    # Follower 0 is 500 m behind its slot: its speed command saturates.
    return law.step(
        0.05,
        e_f_m=[-500.0, -1.0],
        e_l_m=[0.0, 0.5],
        d_f_m=[-600.0, -101.0],
        d_l_m=[0.0, 0.5],
        heading_error_rad=[0.0, 0.0],
        leader_speed_mps=[10.0, 10.0],
        leader_turn_rate_rps=[0.0, 0.0],
        speed_now_mps=[10.0, 10.0],
        speed_limits_mps=(5.0, 20.0),
        hold=hold,
    )


def test_commands_are_limited_to_the_speed_band_and_bank_limit() -> None:
    out = _big_error_step(_law(True))
    assert out.speed_mps[0] == 20.0 and out.saturated[0]
    law = _law(True)
    out = law.step(
        0.05,
        [0, 0],
        [300.0, -300.0],
        [-100, -100],
        [300.0, -300.0],
        [0, 0],
        [10, 10],
        [0, 0],
        [10, 10],
        (5.0, 20.0),
    )
    w_max = 9.80665 * math.tan(math.radians(60.0)) / 10.0
    np.testing.assert_allclose(np.abs(out.turn_rate_rps), w_max)
    assert out.turn_rate_rps[0] < 0 < out.turn_rate_rps[1]  # turns toward the slot


def test_anti_windup_holds_integrators_while_saturated() -> None:
    law = _law(True)
    for _ in range(100):
        _big_error_step(law)
    assert law.int_e_f_ms[0] == 0.0  # saturated: held
    assert law.int_e_f_ms[1] == pytest.approx(-1.0 * 0.05 * 100)  # unsaturated: integrates
    free = _law(False)
    for _ in range(100):
        _big_error_step(free)
    assert free.int_e_f_ms[0] == pytest.approx(-500.0 * 0.05 * 100)


def test_hold_mask_freezes_integrators() -> None:
    law = _law(True)
    for _ in range(10):
        _big_error_step(law, hold=[False, True])
    assert law.int_e_f_ms[1] == 0.0 and law.int_e_l_ms[1] == 0.0


def test_recovery_after_saturation_is_faster_with_anti_windup() -> None:
    # A follower 400 m behind its slot flies at the speed limit for a long time.
    fs = [follower(2, (-100, -100), (-500, -100))]
    times = {}
    for aw in (True, False):
        rows = run_inprocess(
            formation(fs, duration_s=200.0, outer_loop={"anti_windup": aw}), vehicles="unicycle"
        ).rows
        times[aw] = settle_time(rows, 2)
    assert times[True] < math.inf
    assert times[True] + 10.0 < times[False]
