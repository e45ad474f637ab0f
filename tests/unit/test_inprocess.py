"""In-process runs (Fleet physics + controller): bundled scenarios meet their invariants."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import pytest

from mavform.running.inprocess import InProcessError, run_inprocess
from mavform.scenario.loader import Scenario, load_scenario

D_MIN_M = 50.0


def shortened(s: Scenario, duration_s: float) -> Scenario:
    return dataclasses.replace(s, info=dataclasses.replace(s.info, duration_s=duration_s))


def min_separation(metrics: dict) -> float:
    seps = [v for v in metrics["min_separation_m"].values() if v is not None]
    return min(seps)


FINAL_ERROR_M = {
    "paper-s1": 0.15,
    "paper-s2": 0.1,
    "threat-obstacle": 2.0,
    "threat-fault": 1.2,
    "threat-head-on": 1.6,
    "threat-leader": 1.2,
    "threat-crossing": 2.0,
}
"""Bound on a (non-faulty) follower's final |(e_f, e_l)|, at the end of the run: about 3x
the largest measured (in-process, deterministic, the default protected law), capped at
the issue's 2 m: paper-s1 0.060 m (paper law 0.046 m), paper-s2 0.031 m, threat-obstacle
1.27 m (follower 2, after its manoeuvre; paper law 0.78 m), threat-fault 0.19 m,
threat-head-on 0.55 m, threat-leader 0.40 m, threat-crossing 1.24 m."""


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper-s1", "paper-s2"])
def test_paper_scenarios_keep_separation_and_formation(name: str) -> None:
    m = run_inprocess(load_scenario(name)).metrics
    assert min_separation(m) >= D_MIN_M
    for sysid, f in m["followers"].items():
        assert math.hypot(f["final_e_f_m"], f["final_e_l_m"]) < FINAL_ERROR_M[name], sysid
    for fault in m["faults"]:  # paper-s2: the MRAC accommodates the stuck aileron
        # measured: 1.24 m at most under the default (its 2 s at trim speed after the fault;
        # the paper's law 1.105 m), never beyond the 2 m recovery threshold (the paper: ~1.2 m)
        assert fault["recovered_at_s"] == pytest.approx(fault["at_s"])
        assert 0.5 < fault["max_deviation_m"] < 2.0


THREATS = [
    ("threat-obstacle", 105.0),
    ("threat-fault", 100.0),
    ("threat-head-on", 100.0),
    ("threat-leader", 100.0),
    ("threat-crossing", 110.0),
]


@pytest.mark.slow
@pytest.mark.parametrize(("name", "encounter_end_s"), THREATS)
def test_threat_scenarios_need_the_avoidance(name: str, encounter_end_s: float) -> None:
    scenario = load_scenario(name)
    # threat-fault's threat is sized under the paper's law: under the default a reported
    # fault holds Follower-1 at trim speed for 2 s, and without avoidance its stuck rudder
    # then does not depart within the 100 s (measured: 141 m apart, 6.0 m of deviation).
    law = "paper" if name == "threat-fault" else None
    short = shortened(scenario, encounter_end_s)
    without = run_inprocess(short, avoidance=False, law=law).metrics
    assert min_separation(without) < D_MIN_M  # the threat is real
    with_ = run_inprocess(scenario, avoidance=True, law=law).metrics  # None: the default
    assert min_separation(with_) >= D_MIN_M
    assert with_["avoidance"], "the avoidance must have acted"
    _others_hold_their_slots(name, with_)
    for fault in with_["faults"]:  # a stuck rudder is not accommodated: named as such
        assert fault["recovered_at_s"] is None
    if law is not None:
        # Under the default the departure is marginal, and the CPU decides it: on an
        # AVX-512 machine Follower-1 departs and is avoided; on an AVX2 one (numpy's last
        # bits, docs/testing.md) the MRAC holds it (2.7 m of deviation, recovered at 65.5 s)
        # and nothing needs avoiding. Either way d_min holds, and a departure is avoided.
        default = run_inprocess(scenario, avoidance=True).metrics
        assert min_separation(default) >= D_MIN_M
        if any(f["recovered_at_s"] is None for f in default["faults"]):
            assert default["avoidance"], "the departing member must have been avoided"
        _others_hold_their_slots(name, default)


def _others_hold_their_slots(name: str, metrics: dict[str, Any]) -> None:
    """Every follower without a fault ends within the scenario's bound of its slot."""
    for sysid, f in metrics["followers"].items():
        faulty = any(x["sysid"] == int(sysid) for x in metrics["faults"])
        if not faulty:
            final = math.hypot(f["final_e_f_m"], f["final_e_l_m"])
            assert final < FINAL_ERROR_M[name], sysid


@pytest.mark.slow
@pytest.mark.parametrize("name", ["threat-head-on", "threat-leader", "threat-crossing"])
def test_the_paper_law_alone_falls_inside_d_min(name: str) -> None:
    # Head-on and crossing encounters, and any on the leader, are outside what
    # eq 9-13 alone covers: 4 s of warning inside d_max, and no leader avoidance.
    m = run_inprocess(shortened(load_scenario(name), 110.0), law="paper").metrics
    assert min_separation(m) < 0.6 * D_MIN_M


@pytest.mark.slow
def test_paper_s1_manoeuvre_is_one_turn_away_and_back() -> None:
    s = load_scenario("paper-s1")
    m = run_inprocess(s).metrics
    (ep,) = [e for e in m["avoidance"] if e["sysid"] == 2]  # Follower-1's one encounter
    assert ep["against"] == s.obstacles[0].ident
    assert ep["bank_reversals"] <= 1 and ep["peak_bank_deg"] <= 35.0
    assert ep["closest_m"] >= D_MIN_M
    # The look-ahead acted on a prediction inside d_min + margin, long before d_max.
    assert ep["predicted_closest_m"] < s.avoidance.d_min_m + s.avoidance.margin_m
    assert ep["start_s"] < ep["predicted_at_s"] - 20.0
    for sysid, f in m["followers"].items():
        assert math.hypot(f["final_e_f_m"], f["final_e_l_m"]) < 2.0, sysid
    paper = run_inprocess(s, law="paper").metrics
    (p_ep,) = [e for e in paper["avoidance"] if e["sysid"] == 2]
    assert p_ep["bank_reversals"] >= 3 and p_ep["peak_bank_deg"] > 50.0  # the limit cycle


@pytest.mark.parametrize("law", ["paper", "protected"])
def test_reruns_are_identical(law: str) -> None:
    scenario = shortened(load_scenario("paper-s2"), 70.0).with_law(law)  # fault at 60 s
    a = run_inprocess(scenario).rows
    b = run_inprocess(scenario).rows
    assert a == b
    assert any(r.fault for r in a)


def test_pipelined_commands_fly_one_tick_later() -> None:
    """``pipeline``: the command computed at tick k is flown from tick k + 1 (as
    ``mavform run --pipeline`` flies it): the first tick flies the start, the flight
    differs from the default's, by little (measured at 70 s of paper-s2: follower 3's
    largest |e_l| 1.08 m either way to 0.01 m), and reruns are identical."""
    scenario = shortened(load_scenario("paper-s2"), 70.0)
    plain = run_inprocess(scenario)
    piped = run_inprocess(scenario, pipeline=True)
    assert piped.rows == run_inprocess(scenario, pipeline=True).rows
    assert piped.rows != plain.rows
    n = len(scenario.sysids)
    assert piped.rows[:n] == plain.rows[:n]  # tick 0: the same start, nothing flown yet
    assert piped.rows[n : 2 * n] != plain.rows[n : 2 * n]  # tick 1: plain flew tick 0's command
    for sid, f in plain.metrics["followers"].items():
        g = piped.metrics["followers"][sid]
        assert abs(g["max_abs_e_l_m"] - f["max_abs_e_l_m"]) < 0.05, (sid, g, f)
        assert abs(g["final_e_l_m"] - f["final_e_l_m"]) < 0.1, (sid, g, f)


def test_unicycle_paper_s1_matches_the_study() -> None:
    # docs/equations.md: at 10 m/s the paper's obstacle passes at ~58 m without avoidance.
    s = shortened(load_scenario("paper-s1"), 100.0).with_law("paper")  # it passes at 68-80 s
    off = run_inprocess(s, vehicles="unicycle", avoidance=False).metrics
    on = run_inprocess(s, vehicles="unicycle", avoidance=True).metrics
    assert 50.0 < off["min_separation_m"]["uav_obstacle"] < on["min_separation_m"]["uav_obstacle"]
    assert on["avoidance"][0]["against"].startswith("traffic-")


def test_rates_that_do_not_divide_are_rejected() -> None:
    s = load_scenario("paper-s1")
    bad = dataclasses.replace(s, outer_loop=dataclasses.replace(s.outer_loop, rate_hz=30.0))
    with pytest.raises(InProcessError, match="rate_hz"):
        run_inprocess(shortened(bad, 1.0))


def test_traffic_is_reported_from_its_first_report_time() -> None:
    s = shortened(load_scenario("threat-head-on"), 60.0)  # collision course at 80 s
    ob = dataclasses.replace(s.obstacles[0], reported_from_s=40.0)
    rows = run_inprocess(dataclasses.replace(s, obstacles=(ob,)), vehicles="unicycle").rows
    # The conflict (a predicted CPA inside d_min + margin) is seen from the first report on.
    before = [r for r in rows if r.time_s < 40.0 and r.cpa_m is not None]
    after = [r for r in rows if r.time_s >= 40.0 and r.sysid == 2 and r.cpa_m is not None]
    assert before and all(r.cpa_m > 100.0 for r in before)  # the other UAVs only
    assert min(r.cpa_m for r in after) < 60.0


def stuck_aileron(at_s: float, hold_s: float | None = None) -> Scenario:
    """paper-s2 with Follower-2's aileron stuck at 25 deg at ``at_s``, flown 60 s on."""
    s = load_scenario("paper-s2")
    fault = dataclasses.replace(s.faults[0], at_s=at_s, stuck_deg=25.0)
    s = dataclasses.replace(shortened(s, at_s + 60.0), faults=(fault,))
    if hold_s is not None:
        s = dataclasses.replace(
            s, avoidance=dataclasses.replace(s.avoidance, fault_trim_hold_s=hold_s)
        )
    return s


@pytest.mark.slow
@pytest.mark.parametrize("at_s", [7.368, 30.0])
def test_the_default_law_recovers_a_25_deg_stuck_aileron(at_s: float) -> None:
    # Before the trim hold the default law lost Follower-2 at both fault times (527.5 m,
    # 518.5 m; the paper's law recovers both). Measured with the hold (2 s at trim speed):
    # 2.66 m and 2.56 m, back within 2 m 30.7 s and 27.7 s after the fault.
    fault = run_inprocess(stuck_aileron(at_s)).metrics["faults"][0]
    assert fault["recovered_at_s"] is not None, fault
    assert fault["max_deviation_m"] < 5.0, fault
    before = run_inprocess(stuck_aileron(at_s, hold_s=0.0)).metrics["faults"][0]
    assert before["recovered_at_s"] is None and before["max_deviation_m"] > 400.0, before
