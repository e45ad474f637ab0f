"""Formation figures of the porting work: each dialect, and real ArduPlane SITL at each speedup.

Runs, end to end (``mavform run`` in-process, no bus, no plots):

- ``paper-s1`` and ``ardupilot-s1`` with our own vehicles in PX4's dialect and
  in ArduPlane's (lockstep, deterministic);
- ``ardupilot-s1`` with real ArduPlane SITL instances (``--ardupilot-sitl``,
  the binary in ``../shared/ardupilot/`` or ``--sitl PATH``) at SITL speedup
  1, 5 and 10 (real time on the vehicles' clocks; the pre-flight at 10).

and writes ``tools/results/porting_figures.json`` (per run and follower: the
settled error norm's RMS over the last 50 s, the largest |e_f|, |e_l| after
30 s, the final errors, the smallest separations, wall time) and prints a
table. ``--quick`` skips the speedup-1 SITL run (the slow one)::

    python tools/porting_figures.py            # about 6 minutes on 2 cores
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

from mavform.running.options import RunOptions
from mavform.running.runner import run_scenario
from mavform.scenario.loader import load_scenario

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "tools" / "results" / "porting_figures.json"


def default_sitl() -> Path | None:
    """``shared/ardupilot/arduplane`` beside the repository or one of its parents."""
    for folder in (ROOT, *ROOT.parents):
        candidate = folder.parent / "shared" / "ardupilot" / "arduplane"
        if candidate.is_file():
            return candidate
    return None


def _summary(name: str, how: str, m: dict[str, Any]) -> dict[str, Any]:
    followers = {
        sysid: {
            "rms_last_50s_m": round(f["rms_e_last_50s_m"], 3),
            "max_after_30s_m": round(max(f["max_abs_e_f_m"], f["max_abs_e_l_m"]), 3),
            "final_m": round((f["final_e_f_m"] ** 2 + f["final_e_l_m"] ** 2) ** 0.5, 3),
        }
        for sysid, f in m["followers"].items()
    }
    sep = m["min_separation_m"]
    return {
        "scenario": name,
        "vehicles": how,
        "followers": followers,
        "min_uav_uav_m": round(sep["uav_uav"], 1),
        "min_uav_obstacle_m": None
        if sep["uav_obstacle"] is None
        else round(sep["uav_obstacle"], 1),
        "duration_s": m["duration_s"],
        "wall_s": round(m["wall_s"], 1),
        "vehicles_lost": m["vehicles_lost"],
    }


def main(argv: list[str] | None = None) -> int:
    """Run the set, write the JSON, print the table."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sitl", type=Path, default=default_sitl(), help="the arduplane binary")
    p.add_argument("--quick", action="store_true", help="skip the speedup-1 SITL run")
    args = p.parse_args(argv)
    runs: list[tuple[str, str, RunOptions]] = [
        (name, dialect, RunOptions(autopilot=dialect, make_plots=False))
        for name in ("paper-s1", "ardupilot-s1")
        for dialect in ("px4", "ardupilot")
    ]
    if args.sitl is None:
        sys.stderr.write("porting_figures: no ArduPlane SITL binary (--sitl PATH)\n")
        return 2
    for speedup in (5.0, 10.0) if args.quick else (1.0, 5.0, 10.0):
        options = RunOptions(make_plots=False, ardupilot_sitl=args.sitl, sitl_speedup=speedup)
        runs.append(("ardupilot-s1", f"ArduPlane SITL x{speedup:g}", options))
    out: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="porting-") as tmp:
        for k, (name, how, options) in enumerate(runs):
            metrics = run_scenario(load_scenario(name), Path(tmp) / f"run-{k}", options)
            label = how if "SITL" in how else f"our vehicles, {how} dialect"
            out.append(_summary(name, label, metrics))
            sys.stderr.write(f"done: {name} {label}\n")
    load = os.getloadavg()[0]
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps({"load_1min": round(load, 1), "runs": out}, indent=2) + "\n")
    print(
        f"{'scenario':<14} {'vehicles':<30} {'F2 rms':>7} {'F3 rms':>7} {'F2 max':>7} "
        f"{'F3 max':>7} {'uav-uav':>8} {'uav-obst':>8} {'wall':>6}"
    )
    for r in out:
        f2, f3 = r["followers"]["2"], r["followers"]["3"]
        obst = "-" if r["min_uav_obstacle_m"] is None else f"{r['min_uav_obstacle_m']:.0f}"
        print(
            f"{r['scenario']:<14} {r['vehicles']:<30} {f2['rms_last_50s_m']:>7.2f} "
            f"{f3['rms_last_50s_m']:>7.2f} {f2['max_after_30s_m']:>7.1f} "
            f"{f3['max_after_30s_m']:>7.1f} {r['min_uav_uav_m']:>8.0f} {obst:>8} "
            f"{r['wall_s']:>6.0f}"
        )
    print(f"load (1 min) {load:.1f}; {RESULTS.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
