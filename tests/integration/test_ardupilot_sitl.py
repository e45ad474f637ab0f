"""Integration: a three-UAV formation of real ArduPlane SITL instances led by the manager.

ArduPilot's own ArduPlane SITL (``../shared/ardupilot/arduplane`` beside the
repository, with its ``plane.parm``; missing is a failure, not a skip) flies
``ardupilot-s1`` (the paper's geometry scaled to 22 m/s) without its
obstacle (and, in the last test, with it): one instance per UAV, each taken
off and brought to GUIDED by the runner (at SITL speedup 10), then led by the
manager through the ArduPlane dialect (roll-only SET_ATTITUDE_TARGET and
GUIDED_CHANGE_SPEED) on the vehicles' own clocks, once at speedup 2 and once
at speedup 5. Both must
hold their slots after settling, equally well (the manager paces itself by
SYSTEM_TIME, not by the wall clock); every instance is stopped and its
directory removed. (Speedup 1 flew here until 2026-12-17, 100 s of the suite's
15 minutes; `python -m pytest ... -k 'holds_its_slots'` with (1.0, 90.0) in the
parameters flies it again.)

The default (protected) avoidance law flies, as a user's run does (the paper's
law until 2026-12-18, when a clock bug swung the followers under the default:
docs/porting.md). Measured 2026-12-18 under it: the settled error norm's RMS
over the last 50 s 2.5 and 1.6 m at speedup 2, 0.7 and 0.5 m at speedup 5
(max |e_f|, |e_l| after 50 s 1.9-3.7 m in 4 runs); our own vehicles on the same
scenario 0.05-0.4 m. The bounds are 2-3 times the worst seen. A third test flies
the whole scenario, obstacle included, at speedup 10 and holds d_min.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Any

import pytest

from mavform.outputs.files import read_timeseries
from mavform.running.options import RunOptions
from mavform.running.runner import run_scenario
from mavform.scenario.loader import load_scenario

ROOT = Path(__file__).resolve().parents[2]
RMS_BOUND_M = 5.0
"""Settled error norm RMS (last 50 s) bound per follower."""
MAX_BOUND_M = 10.0
"""Largest |e_f| or |e_l| after settling (:data:`SETTLED_S`) per follower."""
SETTLED_S = 50.0
"""When a follower has regained its slot from where the pre-flight left it (up to 160 m
off). The default law took up to 45 s (a CI run of 12-18: 12.0 m at 30 s, 10.6 m at
40 s, 3.3 m after 50 s), the paper's law under 30 s; after 50 s 1.9-3.7 m in 4 runs."""


def sitl_binary() -> Path:
    """``shared/ardupilot/arduplane`` beside the repository (or beside one of its parents)."""
    for folder in (ROOT, *ROOT.parents):
        candidate = folder.parent / "shared" / "ardupilot" / "arduplane"
        if candidate.is_file():
            return candidate
    pytest.fail(f"ArduPlane SITL not found at {ROOT.parent / 'shared' / 'ardupilot'}")


def _fly(speedup: float, duration_s: float, out: Path, *, obstacle: bool = False) -> dict[str, Any]:
    scenario = load_scenario("ardupilot-s1")
    if not obstacle:
        scenario = dataclasses.replace(scenario, obstacles=())
    options = RunOptions(
        duration_s=duration_s,
        make_plots=False,
        ardupilot_sitl=sitl_binary(),
        sitl_speedup=speedup,
        sitl_preflight_speedup=10.0,
        # The default (protected) law, as a user flies it. It flew the paper's law until
        # 2026-12-18: the first tick read the state received before the fleet clock's sync
        # timed minutes back, and the protected law's leader turned to a heading 130 deg off
        # for 10 s, swinging the followers up to 200 m (docs/porting.md).
    )
    return run_scenario(scenario, out, options)


@pytest.mark.parametrize(("speedup", "duration_s"), [(2.0, 90.0), (5.0, 150.0)])
def test_arduplane_sitl_formation_holds_its_slots(
    speedup: float, duration_s: float, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    m = _fly(speedup, duration_s, out)
    assert m["duration_s"] == pytest.approx(duration_s, abs=0.1)
    assert m["vehicles_lost"] == []
    events = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]
    assert {e["sysid"] for e in events if e["event"] == "guided"} == {1, 2, 3}
    handed = {e["sysid"]: e["result"] for e in events if e["event"] == "handed_back"}
    assert handed == {1: 0, 2: 0, 3: 0}  # left in LOITER, accepted
    rows = read_timeseries(out / "timeseries.csv")
    for sysid, f in m["followers"].items():
        assert f["rms_e_last_50s_m"] < RMS_BOUND_M, (sysid, f)
        settled = [
            max(abs(float(r["e_f_m"])), abs(float(r["e_l_m"])))  # type: ignore[arg-type]
            for r in rows
            if r["sysid"] == int(sysid) and float(r["time_s"]) >= SETTLED_S  # type: ignore[arg-type]
        ]
        assert settled and max(settled) < MAX_BOUND_M, (sysid, max(settled, default=None), f)
    # Real ArduPlane state in the time series: airspeed near the commands, banks it chose.
    leader = [r for r in rows if r["sysid"] == 1 and r["time_s"] > 30.0]
    assert all(15.0 < r["speed_mps"] < 29.0 for r in leader)
    assert max(abs(r["bank_rad"]) for r in leader) < math.radians(30.0)
    # Every instance was stopped.
    procs = json.loads((out / "processes.json").read_text())["processes"]
    assert len([p for p in procs if p["name"].startswith("arduplane-")]) == 3
    for p in procs:
        with pytest.raises(ProcessLookupError):
            os.kill(p["pid"], 0)


D_MIN_M = 110.0
"""ardupilot-s1's d_min (the paper's 50 m scaled by 2.2)."""
ENCOUNTER_RMS_BOUND_M = 2.5
"""Settled error norm RMS (last 50 s) per follower after the encounter (0.64-0.80 m measured)."""
ENCOUNTER_FINAL_BOUND_M = 3.0
"""Final error norm per follower after the encounter (0.2-0.7 m measured)."""


def test_arduplane_sitl_keeps_d_min_from_the_obstacle_under_the_default_law(
    tmp_path: Path,
) -> None:
    # The whole scenario, its obstacle included, at speedup 10 (200 s in about 30 s of
    # wall time). Measured 2026-12-18 at speedup 1, 5 and 10: 123-125 m from the obstacle,
    # 312 m between UAVs (tools/porting_figures.py); the paper's law came to 78 m.
    m = _fly(10.0, 200.0, tmp_path / "run", obstacle=True)
    assert m["vehicles_lost"] == []
    sep = m["min_separation_m"]
    assert sep["uav_obstacle"] >= D_MIN_M, sep
    assert sep["uav_uav"] >= D_MIN_M, sep
    for sysid, f in m["followers"].items():
        assert f["rms_e_last_50s_m"] < ENCOUNTER_RMS_BOUND_M, (sysid, f)
        assert math.hypot(f["final_e_f_m"], f["final_e_l_m"]) < ENCOUNTER_FINAL_BOUND_M, (sysid, f)
