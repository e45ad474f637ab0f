"""FormationController: commands for all, missing states, avoiding UAVs, determinism."""

from __future__ import annotations

import math

import pytest

from mavform.controller import FormationController, dead_reckon
from mavform.scenario import load_scenario
from mavform.types import Obstacle, VehicleState


def state(sysid: int, n: float, e: float, psi: float = 0.0, v: float = 10.0, w: float = 0.0):
    return VehicleState(sysid, 0.0, n, e, 0.0, psi, v, w, 0.0)


def paper_states() -> dict[int, VehicleState]:
    return {1: state(1, 0, 0), 2: state(2, -100, -100), 3: state(3, -100, 100)}


def test_leader_flies_its_arc_and_followers_get_commands() -> None:
    c = FormationController(load_scenario("paper-s1"))
    out = c.step(0.0, paper_states())
    assert set(out.commands) == {1, 2, 3} and set(out.diagnostics) == {2, 3}
    assert out.commands[1].speed_mps == 10.0
    assert out.commands[1].turn_rate_rps == pytest.approx(math.radians(0.5))
    d = out.diagnostics[2]
    assert d.status == "ok" and d.e_f_m == pytest.approx(10.0) and abs(d.e_l_m) < 1e-9
    assert d.v_star_mps < 10.0  # D ahead of the slot: slow down
    assert not d.avoidance_active and d.against is None


def test_missing_and_bad_states_are_handled() -> None:
    c = FormationController(load_scenario("paper-s1"))
    states = paper_states()
    del states[1]
    states[3] = VehicleState(3, 0.0, math.nan, 0.0, 0.0, 0.0, 10.0, 0.0, 0.0)
    out = c.step(0.0, states)
    assert set(out.commands) == {1, 2, 3}
    assert out.diagnostics[2].status == "no_leader" and math.isnan(out.diagnostics[2].e_f_m)
    assert out.diagnostics[3].status == "no_state"
    assert all(math.isfinite(cmd.speed_mps) for cmd in out.commands.values())
    assert all(math.isfinite(cmd.turn_rate_rps) for cmd in out.commands.values())


def test_followers_avoid_each_other_and_traffic() -> None:
    c = FormationController(load_scenario("paper-s1"))
    states = {1: state(1, 0, 0), 2: state(2, -100, -30), 3: state(3, -100, 30)}
    for k in range(10):
        out = c.step(0.05 * k, states)
    d2, d3 = out.diagnostics[2], out.diagnostics[3]
    assert d2.avoidance_active and d2.against == "uav-3" and d2.omega_v_rps < 0.0
    assert d3.avoidance_active and d3.against == "uav-2" and d3.omega_v_rps > 0.0
    c = FormationController(load_scenario("paper-s1"))
    traffic = [Obstacle("traffic-abc", "traffic", -60.0, -110.0)]
    for k in range(10):
        out = c.step(0.05 * k, paper_states(), traffic)
    assert out.diagnostics[2].against == "traffic-abc"
    assert not out.diagnostics[3].avoidance_active


def test_no_avoidance_option() -> None:
    c = FormationController(load_scenario("paper-s1"), avoidance=False)
    states = {1: state(1, 0, 0), 2: state(2, -100, -30), 3: state(3, -100, 30)}
    out = c.step(0.0, states)
    assert not out.diagnostics[2].avoidance_active and out.diagnostics[2].omega_v_rps == 0.0


def test_deterministic() -> None:
    outs = []
    for _ in range(2):
        c = FormationController(load_scenario("paper-s1"))
        outs.append([c.step(0.05 * k, paper_states()) for k in range(20)])
    assert outs[0] == outs[1]


def test_dead_reckon_is_consistent_along_the_arc() -> None:
    s = VehicleState(7, 1.0, 10.0, -5.0, 0.0, 0.3, 12.0, 0.05, 0.1)
    a = dead_reckon(dead_reckon(s, 4.0), 9.0)
    b = dead_reckon(s, 9.0)
    assert (a.north_m, a.east_m, a.heading_rad) == pytest.approx(
        (b.north_m, b.east_m, b.heading_rad)
    )
    straight = dead_reckon(VehicleState(7, 0.0, 0.0, 0.0, 0.0, math.pi / 2, 10.0, 0.0, 0.0), 3.0)
    assert (straight.north_m, straight.east_m) == pytest.approx((0.0, 30.0), abs=1e-9)
    assert dead_reckon(s, 1.0) is s
