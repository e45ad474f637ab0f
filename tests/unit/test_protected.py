"""The protected law through FormationController: every UAV avoids, bad traffic is survived."""

from __future__ import annotations

import math

import pytest

from mavform.laws.controller import FormationController
from mavform.laws.signals import Obstacle, VehicleState
from mavform.scenario.loader import load_scenario


def state(sysid: int, n: float, e: float, psi: float = 0.0, v: float = 10.0, t: float = 0.0):
    return VehicleState(sysid, t, n, e, 0.0, psi, v, 0.0, 0.0)


def formation(t: float = 0.0) -> dict[int, VehicleState]:
    d = 10.0 * t
    return {1: state(1, d, 0, t=t), 2: state(2, d - 100, -100, t=t), 3: state(3, d - 100, 100, t=t)}


def head_on(t: float) -> list[Obstacle]:
    """15 m/s dead ahead of the leader, on the reciprocal course, collision at t = 25 s."""
    return [Obstacle("traffic-e1", "traffic", 625.0 - 15.0 * t, 0.0, -15.0, 0.0)]


@pytest.mark.parametrize("law", ["paper", "protected"])
def test_only_the_protected_law_makes_the_leader_avoid(law: str) -> None:
    s = load_scenario("paper-s1")
    c = FormationController(s.with_law(law))
    for k in range(3):
        out = c.step(0.05 * k, formation(0.05 * k), head_on(0.05 * k))
    lead = out.commands[1]
    arc = (s.leader.speed_mps, s.leader.turn_rate_rps)
    if law == "paper":
        assert (lead.speed_mps, lead.turn_rate_rps) == arc and out.avoidance == {}
    else:
        assert lead.turn_rate_rps > arc[1] + 0.05  # head-on: it turns right, early
        assert set(out.avoidance) == {1, 2, 3}
        a = out.avoidance[1]
        assert a.active and a.filter_active and a.against == "traffic-e1"
        assert a.cpa_m < 5.0 and a.t_cpa_s == pytest.approx(25.0, abs=0.5)  # a collision


def test_a_departed_member_is_predicted_from_its_positions() -> None:
    # Follower-1 is frozen in place (departed) but still reports 10 m/s north;
    # Follower-2 (sysid 3) flies toward it, 180 m behind at the end: a conflict in 18 s.
    s = load_scenario("threat-fault")
    c = FormationController(s)
    for k in range(41):
        t = 0.05 * k
        states = {
            1: state(1, 300.0 + 10.0 * t, 0.0, t=t),
            2: state(2, 0.0, -60.0, t=t),  # it does not move
            3: state(3, -200.0 + 10.0 * t, -60.0, t=t),
        }
        out = c.step(t, states)
    a = out.avoidance[3]
    assert a.active and a.against == "uav-2"
    # Predicted from the positions (closing at 10 m/s: 80 m at the 10 s member horizon),
    # not from the reported speed (which says it keeps its distance, 180 m).
    assert a.closest_m == pytest.approx(180.0, abs=0.5)
    assert a.cpa_m == pytest.approx(80.0, abs=1.0) and a.t_cpa_s == 10.0


def test_bad_traffic_never_crashes_and_is_counted() -> None:
    c = FormationController(load_scenario("paper-s1"))
    reports = [
        Obstacle("traffic-a", "traffic", math.nan, 0.0),
        Obstacle("traffic-b", "traffic", 500.0, 0.0, math.nan, 1e9),
        Obstacle("traffic-c", "traffic", 800.0, 50.0, -10.0, 0.0),
        Obstacle("traffic-c", "traffic", 3000.0, 50.0, -10.0, 0.0),  # duplicate address
        Obstacle("traffic-d", "traffic", 900.0, 0.0, -10.0, 0.0, time_s=-100.0),  # stale
    ]
    out = c.step(0.0, formation(), reports)
    for cmd in out.commands.values():
        assert math.isfinite(cmd.speed_mps) and math.isfinite(cmd.turn_rate_rps)
    n = c.traffic_counters
    assert n["bad_position"] == 1 and n["bad_velocity"] == 1
    assert n["duplicates"] == 1 and n["stale"] == 1
    # Reports stop: the tracks are dead-reckoned for traffic_coast_s, then dropped.
    for k in range(1, 200):
        c.step(0.05 * k, formation(0.05 * k), [])
    assert c.traffic_counters["expired"] >= 3
    assert FormationController(load_scenario("paper-s1").with_law("paper")).traffic_counters == {}


def test_members_are_left_to_the_look_ahead_by_default() -> None:
    # Two followers 60 m apart flying parallel: the paper core would push them apart;
    # the protected core ignores members (core_members = false) and the look-ahead
    # sees no conflict in parallel flight.
    s = load_scenario("paper-s1")
    states = {1: state(1, 0, 0), 2: state(2, -100, -30), 3: state(3, -100, 30)}
    out = FormationController(s).step(0.0, states)
    assert out.avoidance[2].v_v_mps == 0.0 and out.avoidance[2].omega_v_rps == 0.0
    assert not out.avoidance[2].filter_active
    c = FormationController(s.with_law("paper"))
    for k in range(5):
        paper = c.step(0.05 * k, states)
    assert paper.diagnostics[2].avoidance_active and paper.diagnostics[2].against == "uav-3"


def ahead_of_slot(t: float) -> dict[int, VehicleState]:
    """paper-s1's formation with Follower-2 (sysid 3) 40 m ahead of its slot: the PI slows it."""
    d = 10.0 * t
    return {
        1: state(1, d, 0, t=t),
        2: state(2, d - 100, -100, t=t),
        3: state(3, d - 60, 100, v=8.3, t=t),
    }


@pytest.mark.parametrize("law", ["paper", "protected"])
def test_a_reported_fault_holds_the_protected_law_at_trim_speed(law: str) -> None:
    # Without the hold the protected law commands the band's 5 m/s floor here; with a
    # reported fault it flies the leader's nominal (trim) 10 m/s for fault_trim_hold_s
    # (2 s), then the floor again. The paper's law ignores the report.
    s = load_scenario("paper-s1").with_law(law)
    c = FormationController(s)
    hold_s = s.avoidance.fault_trim_hold_s
    assert hold_s == 2.0
    before = c.step(0.0, ahead_of_slot(0.0)).commands[3].speed_mps
    c.report_fault(3, True)
    c.report_fault(99, True)  # unknown: ignored
    held = []
    for k in range(1, 61):  # 3 s of ticks
        t = 0.05 * k
        held.append((t, c.step(t, ahead_of_slot(t)).commands[3].speed_mps))
    during = [v for t, v in held if t < 0.05 + hold_s - 1e-9]
    after = [v for t, v in held if t >= 0.05 + hold_s + 1e-9]
    if law == "paper":
        assert all(v < 9.0 for v in during + after)  # it slows, fault or not
        return
    assert before == pytest.approx(5.0)
    assert during and all(v == pytest.approx(s.leader.speed_mps) for v in during)
    assert after and all(v == pytest.approx(5.0) for v in after)
    c.report_fault(3, True)
    c.step(3.05, ahead_of_slot(3.05))
    c.report_fault(3, False)  # cleared: the hold ends at once
    assert c.step(3.1, ahead_of_slot(3.1)).commands[3].speed_mps == pytest.approx(5.0)
