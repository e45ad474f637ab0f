"""Integration: every bundled scenario end to end in lockstep, over MAVLink/UDP processes.

Issue 3's invariants, checked on the real path (sim-vehicle processes, the
traffic source, the manager): with avoidance on no separation falls below
d_min in any bundled scenario; every follower whose fault (if any) the MRAC
accommodates ends within 2 m of its slot; a fault it cannot accommodate is
named as such in the metrics (``recovered_at_s`` null) while the others keep
formation around it. For the two threat scenarios the other side is shown
too: with ``--no-avoidance`` the separation does fall below d_min. The runs
fly the default (protected) avoidance law; threat-fault's departing member
is checked under the paper's law (see FAULT_DEPARTS). The encounter
scenarios (threat-head-on, threat-leader, threat-crossing) are in
test_encounter_scenarios.py.

Every scenario passes the same checks with vehicles in ArduPlane's dialect
(``--autopilot ardupilot``: GUIDED, forced roll and GUIDED_CHANGE_SPEED) as in
PX4's (OFFBOARD, velocity setpoints): the manager flies each dialect, which
its events show (``guided`` or ``offboard`` for every vehicle).

The runs are real ``mavform run --lockstep`` processes, flown two at a time by
a module fixture before the first check (as test_golden.py does): a lockstep
run's manager and vehicles work in series, so a second run fills the other
core, and its bytes do not depend on timing. Each test still checks, and
fails, on its own run.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Literal

import pytest

from mavform.scenario.loader import list_bundled, load_scenario

D_MIN_M = 50.0
FINAL_ERROR_M = {
    "paper-s1": 0.25,
    "paper-s2": 0.06,
    "threat-obstacle": 2.0,
    "threat-fault": 0.5,
    "ardupilot-s1": 0.6,
}
"""Bound on an accommodated follower's final |(e_f, e_l)|: about 3x the largest measured
(lockstep over MAVLink, deterministic, the default protected law, PX4 dialect): paper-s1
0.076 m, paper-s2 0.028 m, threat-obstacle 1.26 m (follower 2, after its manoeuvre; capped
at the issue's 2 m), threat-fault 0.12 m, ardupilot-s1 0.17 m."""
FAULT_DEPARTS = {"threat-fault"}
"""Scenarios whose fault the MRAC cannot accommodate under the paper's law: Follower-1's
13 deg stuck rudder makes it depart. Under the default (protected) law end to end it does
not (measured: 0.98 m of deviation, recovered at once): the protected law's bounded
turn-rate commands keep the marginal departure from starting (in-process it departs
on an AVX-512 machine, not on an AVX2 one). The departing member is therefore checked
under --avoidance-law paper.

The margin is thin enough that the CPU decides it in ArduPlane's dialect: on an AVX-512
machine every follower ended within the 0.5 m bound, on an AVX2 one (numpy's ``tan``
differs from libm's in the last bit, docs/testing.md) Follower-1 departs at 60 s,
Follower-2 avoids it at 150 s and ends
1.88 m off its slot at 200 s. A departure is allowed here (the metrics must name it), and
the others are then held to issue 3's 2 m (:data:`AFTER_DEPARTURE_M`)."""
AFTER_DEPARTURE_M = 2.0
"""Bound on the others' final |(e_f, e_l)| when a member departed: issue 3's invariant (the
tight per-scenario bounds assume no late encounter with a departing member)."""


def _min_separation_m(metrics: dict[str, Any]) -> float:
    sep = metrics["min_separation_m"]
    values = [sep["uav_uav"]]
    if sep["uav_obstacle"] is not None:
        values.append(sep["uav_obstacle"])
    return min(values)


RunKey = tuple[str, str, bool, str | None]
"""A run: (scenario, autopilot, avoidance, avoidance law or None for the scenario's)."""

PARALLEL_RUNS = max(1, min(2, os.cpu_count() or 1))
"""Runs in flight at once."""


def _fly(key: RunKey, out: Path) -> Path | Exception:
    """``mavform run`` of ``key`` into ``out`` (lockstep, no bus, no figures)."""
    name, autopilot, avoidance, law = key
    argv = [sys.executable, "-m", "mavform.cli", "run", name, "--lockstep", "--no-bus"]
    argv += ["--no-plots", "--autopilot", autopilot, "--out", str(out)]
    if not avoidance:
        argv.append("--no-avoidance")
    if law is not None:
        argv += ["--avoidance-law", law]
    try:
        proc = subprocess.run(argv, capture_output=True, text=True, timeout=600, check=False)
    except subprocess.TimeoutExpired as exc:
        return exc
    if proc.returncode != 0:
        return RuntimeError(f"{' '.join(argv[3:])} exited {proc.returncode}: {proc.stderr[-2000:]}")
    return out


def _key_of(item: pytest.Item) -> RunKey | None:
    """The run a collected test of this module checks (None: not one of them)."""
    params = getattr(item, "callspec", None)
    p = params.params if params is not None else {}
    name = getattr(item, "originalname", None)
    if name == "test_bundled_scenario_keeps_d_min_and_formation":
        return (p["name"], p["autopilot"], True, None)
    if name == "test_a_departing_member_is_avoided_under_the_papers_law":
        return ("threat-fault", "px4", True, "paper")
    if name == "test_threat_is_real_without_avoidance":
        return (p["name"], "px4", False, p["law"])
    return None


@pytest.fixture(scope="module")
def flown(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> dict[RunKey, Path | Exception]:
    """The run directory of every selected test's run, flown PARALLEL_RUNS at a time."""
    keys = list(dict.fromkeys(k for item in request.session.items if (k := _key_of(item))))
    root = tmp_path_factory.mktemp("bundled")
    outs = [root / "-".join(str(x) for x in key) for key in keys]
    with ThreadPoolExecutor(max_workers=PARALLEL_RUNS) as pool:
        return dict(zip(keys, pool.map(_fly, keys, outs), strict=True))


def _run(flown: dict[RunKey, Path | Exception], key: RunKey) -> tuple[dict[str, Any], Path]:
    """metrics.json and the directory of ``key``'s run (its failure raised here)."""
    out = flown[key]
    if isinstance(out, Exception):
        raise out
    return json.loads((out / "metrics.json").read_text(encoding="utf-8")), out


def _controlled(out: Path) -> set[tuple[str, int]]:
    events = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]
    return {(e["event"], e["sysid"]) for e in events if e["event"] in ("offboard", "guided")}


def test_every_bundled_scenario_is_covered() -> None:
    # jsbsim-s1 and jsbsim-s2 (the nonlinear airframe) are checked in test_jsbsim_scenarios.py;
    # threat-head-on, threat-leader and threat-crossing in test_encounter_scenarios.py.
    assert set(list_bundled()) == {
        "threat-head-on",
        "threat-leader",
        "threat-crossing",
        "paper-s1",
        "paper-s2",
        "threat-obstacle",
        "threat-fault",
        "jsbsim-s1",
        "jsbsim-s2",
        "ardupilot-s1",
    }


@pytest.mark.timeout(1200)  # the first test waits for the fixture's runs
@pytest.mark.parametrize(
    ("name", "autopilot"),
    [
        ("paper-s1", "ardupilot"),
        ("paper-s2", "px4"),
        ("paper-s2", "ardupilot"),
        ("threat-obstacle", "px4"),
        ("threat-obstacle", "ardupilot"),
        ("threat-fault", "px4"),
        ("threat-fault", "ardupilot"),
        ("ardupilot-s1", "px4"),
        ("ardupilot-s1", "ardupilot"),
    ],
)
def test_bundled_scenario_keeps_d_min_and_formation(
    name: str, autopilot: str, flown: dict[RunKey, Path | Exception]
) -> None:
    # paper-s1 with PX4's dialect is checked whole in test_run.py (shared fixture).
    m, out = _run(flown, (name, autopilot, True, None))
    event = {"px4": "offboard", "ardupilot": "guided"}[autopilot]
    sysids = load_scenario(name).sysids
    assert {(event, s) for s in sysids} <= _controlled(out)
    d_min_m = load_scenario(name).avoidance.d_min_m  # 50 m; ardupilot-s1's scaled 110 m
    assert _min_separation_m(m) >= d_min_m, m["min_separation_m"]
    unaccommodated = {str(f["sysid"]) for f in m["faults"] if f["recovered_at_s"] is None}
    bound_m = AFTER_DEPARTURE_M if unaccommodated else FINAL_ERROR_M[name]
    for sysid, f in m["followers"].items():
        if sysid in unaccommodated:
            continue
        final = math.hypot(f["final_e_f_m"], f["final_e_l_m"])
        assert final < bound_m, (sysid, f)
    if name not in FAULT_DEPARTS:
        assert not unaccommodated, m["faults"]
    assert m["vehicles_lost"] == []


@pytest.mark.timeout(1200)
def test_a_departing_member_is_avoided_under_the_papers_law(
    flown: dict[RunKey, Path | Exception],
) -> None:
    # threat-fault as designed: the stuck rudder is beyond the MRAC (the metrics must say
    # so) and Follower-2 keeps d_min from the departing Follower-1 (FAULT_DEPARTS).
    m, _ = _run(flown, ("threat-fault", "px4", True, "paper"))
    unaccommodated = [f for f in m["faults"] if f["recovered_at_s"] is None]
    assert unaccommodated, m["faults"]
    assert _min_separation_m(m) >= D_MIN_M, m["min_separation_m"]


@pytest.mark.timeout(1200)
@pytest.mark.parametrize(("name", "law"), [("threat-obstacle", None), ("threat-fault", "paper")])
def test_threat_is_real_without_avoidance(
    name: str, law: Literal["paper", "protected"] | None, flown: dict[RunKey, Path | Exception]
) -> None:
    m, _ = _run(flown, (name, "px4", False, law))
    assert _min_separation_m(m) < D_MIN_M, m["min_separation_m"]
    assert m["avoidance"] == []
