"""Integration: the paper's scenarios on the nonlinear airframe, end to end over MAVLink (issue 10).

``jsbsim-s1`` and ``jsbsim-s2`` fly ``jsbsim:small-uav`` at its 25 m/s cruise
in real ``sim-vehicle`` processes (one per UAV) in lockstep with the
manager. They must pass paper-s1's and paper-s2's checks (no separation
below the scenario's d_min, every follower within 2 m of its slot at the
end, the stuck aileron recovered with the MRAC), and the fixed-gain loop
(``--no-ftc``) must do measurably worse on the stuck aileron, so that this
test fails if the MRAC stops helping on a plant that is not its design model.

Measured (jsbsim 1.3.3, this machine): jsbsim-s1 min UAV-obstacle
separation 158.8 m (d_min 125 m), final errors 0.71 m and 0.02 m;
jsbsim-s2 with MRAC under the default law (a faulty follower at trim speed
for 2 s after the fault): peak deviation of Follower-2 25.3 m, recovered
(< 2 m to the end) at 145.35 s (73.5 m before that hold; the paper's law
70.6 m at 108.0 s); with --no-ftc it departs under the default law (3132 m;
under the paper's law 110.6 m, recovered at 145.8 s).
A crash on the nonlinear airframe (a stuck elevator) reaches the ground,
is reported and stops there.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import pytest

from mavform.running.options import RunOptions
from mavform.running.runner import run_scenario
from mavform.scenario.loader import FaultConfig, load_scenario

FINAL_ERROR_M = 2.0


def _run(name: str, out: Path, *, ftc: bool = True) -> dict[str, Any]:
    return run_scenario(load_scenario(name), out, RunOptions(ftc=ftc, make_plots=False))


@pytest.fixture(scope="module")
def s2_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[bool, dict[str, Any]]:
    """jsbsim-s2 with the MRAC (True) and with the fixed-gain loop (False)."""
    root = tmp_path_factory.mktemp("jsbsim-s2")
    return {ftc: _run("jsbsim-s2", root / f"ftc-{ftc}", ftc=ftc) for ftc in (True, False)}


def _check_paper_invariants(m: dict[str, Any], name: str) -> None:
    d_min = load_scenario(name).avoidance.d_min_m
    sep = m["min_separation_m"]
    assert sep["uav_uav"] >= d_min, sep
    if sep["uav_obstacle"] is not None:
        assert sep["uav_obstacle"] >= d_min, sep
    for sysid, f in m["followers"].items():
        assert math.hypot(f["final_e_f_m"], f["final_e_l_m"]) < FINAL_ERROR_M, (sysid, f)
    assert m["vehicles_lost"] == [] and m["crashed"] == []


def test_jsbsim_s1_keeps_d_min_and_formation(tmp_path: Path) -> None:
    m = _run("jsbsim-s1", tmp_path / "run")
    _check_paper_invariants(m, "jsbsim-s1")
    # Still an encounter: the obstacle comes inside d_max and the avoidance acts.
    assert m["min_separation_m"]["uav_obstacle"] < load_scenario("jsbsim-s1").avoidance.d_max_m
    assert m["avoidance"], m["avoidance"]


def test_jsbsim_s2_recovers_the_stuck_aileron_with_mrac(
    s2_runs: dict[bool, dict[str, Any]],
) -> None:
    m = s2_runs[True]
    _check_paper_invariants(m, "jsbsim-s2")
    (fault,) = m["faults"]
    assert fault["recovered_at_s"] is not None, fault
    assert fault["max_deviation_m"] < 3.0 * 25.3, fault  # measured 25.3 m


def test_fixed_gain_is_measurably_worse_on_the_stuck_aileron(
    s2_runs: dict[bool, dict[str, Any]],
) -> None:
    """MRAC 25.3 m peak deviation, recovered at 145.35 s; fixed gain departs (3132 m)."""
    (mrac,) = s2_runs[True]["faults"]
    (fixed,) = s2_runs[False]["faults"]
    assert mrac["max_deviation_m"] < 0.8 * fixed["max_deviation_m"], (mrac, fixed)
    assert fixed["recovered_at_s"] is None or (
        mrac["recovered_at_s"] < fixed["recovered_at_s"] - 10.0
    ), (mrac, fixed)


def test_a_crash_is_reported_and_the_vehicle_stops_on_the_ground(tmp_path: Path) -> None:
    """Follower-2's elevator stuck at +15 deg (nose down): it hits the ground within
    seconds (5.6 s end to end, 4.1 s alone in-process), says so, and lies still where it
    hit."""
    base = load_scenario("jsbsim-s2")
    scenario = dataclasses.replace(
        base,
        info=dataclasses.replace(base.info, duration_s=20.0),
        faults=(FaultConfig(sysid=3, at_s=1.0, actuator="elevator", stuck_deg=15.0),),
    )
    out = tmp_path / "run"
    m = run_scenario(scenario, out, RunOptions(make_plots=False))
    assert m["crashed"] == [3], m["crashed"]
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    crash = [e for e in events if e["event"] == "crashed"]
    assert len(crash) == 1 and crash[0]["sysid"] == 3, crash
    # Measured 5.6 s end to end in lockstep (4.1 s alone in-process), 4.6 s after the fault.
    assert 4.0 < crash[0]["time_s"] < 8.0, crash
    rows = [r for r in _timeseries(out) if r["sysid"] == "3" and float(r["time_s"]) > 16.0]
    assert rows
    home_height_m = 100.0  # JsbsimOptions default: down_m = 100 is the ground
    for r in rows:
        assert float(r["down_m"]) == pytest.approx(home_height_m, abs=1.0), r
        assert float(r["speed_mps"]) == 0.0, r
    assert len({(r["north_m"], r["east_m"]) for r in rows}) == 1
    # The others fly on.
    others = [r for r in _timeseries(out) if r["sysid"] != "3" and float(r["time_s"]) > 16.0]
    assert all(float(r["speed_mps"]) > 15.0 for r in others)


def _timeseries(out: Path) -> list[dict[str, str]]:
    import csv

    with (out / "timeseries.csv").open(newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))
