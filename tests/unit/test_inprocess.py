"""In-process runs (Fleet physics + controller): bundled scenarios meet their invariants."""

from __future__ import annotations

import dataclasses
import math

import pytest

from mavform.running.inprocess import InProcessError, run_inprocess
from mavform.scenario.loader import Scenario, load_scenario

D_MIN_M = 50.0


def shortened(s: Scenario, duration_s: float) -> Scenario:
    return dataclasses.replace(s, info=dataclasses.replace(s.info, duration_s=duration_s))


def min_separation(metrics: dict) -> float:
    seps = [v for v in metrics["min_separation_m"].values() if v is not None]
    return min(seps)


FINAL_ERROR_M = {"paper-s1": 0.15, "paper-s2": 0.1, "threat-obstacle": 2.0, "threat-fault": 1.2}
"""Bound on a (non-faulty) follower's final |(e_f, e_l)|, 200 s in: about 3x the largest
measured (in-process, deterministic): paper-s1 0.046 m, paper-s2 0.031 m,
threat-obstacle 0.78 m (follower 2, after its manoeuvre), threat-fault 0.38 m."""


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper-s1", "paper-s2"])
def test_paper_scenarios_keep_separation_and_formation(name: str) -> None:
    m = run_inprocess(load_scenario(name)).metrics
    assert min_separation(m) >= D_MIN_M
    for sysid, f in m["followers"].items():
        assert math.hypot(f["final_e_f_m"], f["final_e_l_m"]) < FINAL_ERROR_M[name], sysid
    for fault in m["faults"]:  # paper-s2: the MRAC accommodates the stuck aileron
        # measured: 1.105 m at most, never beyond the 2 m recovery threshold (the paper: ~1.2 m)
        assert fault["recovered_at_s"] == pytest.approx(fault["at_s"])
        assert 0.5 < fault["max_deviation_m"] < 2.0


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "encounter_end_s"), [("threat-obstacle", 105.0), ("threat-fault", 100.0)]
)
def test_threat_scenarios_need_the_avoidance(name: str, encounter_end_s: float) -> None:
    scenario = load_scenario(name)
    without = run_inprocess(shortened(scenario, encounter_end_s), avoidance=False).metrics
    assert min_separation(without) < D_MIN_M  # the threat is real
    with_ = run_inprocess(scenario, avoidance=True).metrics
    assert min_separation(with_) >= D_MIN_M
    assert with_["avoidance"], "the avoidance must have acted"
    for sysid, f in with_["followers"].items():
        faulty = any(x["sysid"] == int(sysid) for x in with_["faults"])
        if not faulty:
            final = math.hypot(f["final_e_f_m"], f["final_e_l_m"])
            assert final < FINAL_ERROR_M[name], sysid
    for fault in with_["faults"]:  # a stuck rudder is not accommodated: named as such
        assert fault["recovered_at_s"] is None


def test_reruns_are_identical() -> None:
    scenario = shortened(load_scenario("paper-s2"), 70.0)  # through the fault at 60 s
    a = run_inprocess(scenario).rows
    b = run_inprocess(scenario).rows
    assert a == b
    assert any(r.fault for r in a)


def test_unicycle_paper_s1_matches_the_study() -> None:
    # docs/equations.md: at 10 m/s the paper's obstacle passes at ~58 m without avoidance.
    s = shortened(load_scenario("paper-s1"), 100.0)  # it passes at 68-80 s
    off = run_inprocess(s, vehicles="unicycle", avoidance=False).metrics
    on = run_inprocess(s, vehicles="unicycle", avoidance=True).metrics
    assert 50.0 < off["min_separation_m"]["uav_obstacle"] < on["min_separation_m"]["uav_obstacle"]
    assert on["avoidance"][0]["against"].startswith("traffic-")


def test_rates_that_do_not_divide_are_rejected() -> None:
    s = load_scenario("paper-s1")
    bad = dataclasses.replace(s, outer_loop=dataclasses.replace(s.outer_loop, rate_hz=30.0))
    with pytest.raises(InProcessError, match="rate_hz"):
        run_inprocess(shortened(bad, 1.0))
