"""Integration: a three-UAV formation of real ArduPlane SITL instances led by the manager.

ArduPilot's own ArduPlane SITL (``../shared/ardupilot/arduplane`` beside the
repository, with its ``plane.parm``; missing is a failure, not a skip) flies
``ardupilot-s1`` (the paper's geometry scaled to 22 m/s) without its
obstacle: one instance per UAV, each taken off and brought to GUIDED by the
runner (at SITL speedup 10), then led by the manager through the ArduPlane
dialect (roll-only SET_ATTITUDE_TARGET and GUIDED_CHANGE_SPEED) on the
vehicles' own clocks, once at speedup 2 and once at speedup 5. Both must
hold their slots after settling, equally well (the manager paces itself by
SYSTEM_TIME, not by the wall clock); every instance is stopped and its
directory removed. (Speedup 1 flew here until 2026-12-17, 100 s of the suite's
15 minutes; `python -m pytest ... -k 'holds_its_slots'` with (1.0, 90.0) in the
parameters flies it again.)

Measured (2026-12-16, shared 2-core machine, load ~8): at speedup 5 the
settled error norm's RMS over the last 50 s was 0.5-1.7 m per follower
(max |e_f|, |e_l| after 30 s within 3 m); our own vehicles on the same
scenario 0.05-0.3 m. The bounds are about 3 times the worst seen.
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
"""Largest |e_f| or |e_l| after settling (30 s) per follower."""


def sitl_binary() -> Path:
    """``shared/ardupilot/arduplane`` beside the repository (or beside one of its parents)."""
    for folder in (ROOT, *ROOT.parents):
        candidate = folder.parent / "shared" / "ardupilot" / "arduplane"
        if candidate.is_file():
            return candidate
    pytest.fail(f"ArduPlane SITL not found at {ROOT.parent / 'shared' / 'ardupilot'}")


def _fly(speedup: float, duration_s: float, out: Path) -> dict[str, Any]:
    scenario = dataclasses.replace(load_scenario("ardupilot-s1"), obstacles=())
    options = RunOptions(
        duration_s=duration_s,
        make_plots=False,
        ardupilot_sitl=sitl_binary(),
        sitl_speedup=speedup,
        sitl_preflight_speedup=10.0,
        # The paper's law, as measured below: the default protected law's margins are not
        # scaled to ardupilot-s1's 22 m/s and 2.2x geometry and swing the followers up to
        # 200 m sideways on ArduPlane (docs/porting.md; re-measured 2026-12-16 under the
        # default: speedup 1 RMS 8.3 / 31.5 m, speedup 5 an 11.3 m error after settling);
        # this test is about the port.
        avoidance_law="paper",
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
    for sysid, f in m["followers"].items():
        assert f["rms_e_last_50s_m"] < RMS_BOUND_M, (sysid, f)
        assert max(f["max_abs_e_f_m"], f["max_abs_e_l_m"]) < MAX_BOUND_M, (sysid, f)
    # Real ArduPlane state in the time series: airspeed near the commands, banks it chose.
    rows = read_timeseries(out / "timeseries.csv")
    leader = [r for r in rows if r["sysid"] == 1 and r["time_s"] > 30.0]
    assert all(15.0 < r["speed_mps"] < 29.0 for r in leader)
    assert max(abs(r["bank_rad"]) for r in leader) < math.radians(30.0)
    # Every instance was stopped.
    procs = json.loads((out / "processes.json").read_text())["processes"]
    assert len([p for p in procs if p["name"].startswith("arduplane-")]) == 3
    for p in procs:
        with pytest.raises(ProcessLookupError):
            os.kill(p["pid"], 0)
