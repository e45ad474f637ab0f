"""How much of a run's formation error is the leader's course as MAVLink carries it.

Reads a run's ``timeseries.csv`` (``mavform run ... --out DIR``) and, over its
last ``--window-s`` seconds: the leader's course residual about a quadratic
fit in time (what the manager reads from GLOBAL_POSITION_INT's ``vx``, ``vy``
in cm/s), and per follower the standard deviation of ``e_f``, ``e_l`` (eq 2)
against its distance from the leader. A course error ``d psi`` rotates a
follower's slot about its leader, so it shows in ``e_l`` as distance x
``d psi``: at 10 m/s one cm/s of rounding across the track is 1 mrad, uniform
rounding of each component about 0.29 mrad of standard deviation.

Writes tools/results/course_noise.json (``--json NAME``) and prints a table.

    python tools/course_noise.py RUN_DIR [--window-s 10] [--json course_noise]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from pathlib import Path
from typing import Any

import numpy as np

from mavform.outputs.files import read_timeseries

RESULTS_DIR = Path(__file__).resolve().parent / "results"
BANDS_M = ((0.0, 300.0), (300.0, 800.0), (800.0, 1400.0), (1400.0, 1e9))


def analyse(run_dir: Path, window_s: float) -> dict[str, Any]:
    """The leader's course residual and the followers' error spread by distance."""
    rows: list[dict[str, Any]] = read_timeseries(run_dir / "timeseries.csv")
    end_s = max(float(r["time_s"]) for r in rows)
    by: dict[int, list[dict[str, Any]]] = {}
    for r in rows:
        if float(r["time_s"]) >= end_s - window_s - 1e-9:
            by.setdefault(int(r["sysid"]), []).append(r)
    leader_id = next(s for s, rs in by.items() if rs[0]["role"] == "leader")
    lead = by[leader_id]
    t = np.array([float(r["time_s"]) for r in lead])
    heading = np.unwrap(np.array([float(r["heading_rad"]) for r in lead]))
    residual = heading - np.polyval(np.polyfit(t, heading, 2), t)
    followers = []
    for sid, rs in sorted(by.items()):
        if sid == leader_id or len(rs) != len(lead):
            continue
        distance = statistics.mean(
            math.hypot(a["north_m"] - b["north_m"], a["east_m"] - b["east_m"])
            for a, b in zip(rs, lead, strict=True)
        )
        followers.append(
            {
                "sysid": sid,
                "distance_m": round(distance, 1),
                "e_f_sd_m": round(statistics.pstdev(a["e_f_m"] for a in rs), 4),
                "e_l_sd_m": round(statistics.pstdev(a["e_l_m"] for a in rs), 4),
            }
        )
    d = np.array([f["distance_m"] for f in followers])
    sl = np.array([f["e_l_sd_m"] for f in followers])
    bands = []
    for lo, hi in BANDS_M:
        inside = [f for f in followers if lo <= f["distance_m"] < hi]
        if inside:
            bands.append(
                {
                    "from_m": lo,
                    "to_m": None if hi >= 1e9 else hi,
                    "followers": len(inside),
                    "e_l_sd_median_m": round(statistics.median(f["e_l_sd_m"] for f in inside), 3),
                    "e_f_sd_median_m": round(statistics.median(f["e_f_sd_m"] for f in inside), 3),
                }
            )
    return {
        "run": str(run_dir),
        "window_s": window_s,
        "leader_course_residual_sd_mrad": round(float(residual.std()) * 1e3, 3),
        "leader_course_residual_max_mrad": round(float(abs(residual).max()) * 1e3, 3),
        "e_l_sd_per_distance_mrad": (
            round(float(d @ sl / (d @ d)) * 1e3, 3) if len(followers) else None
        ),
        "e_l_sd_distance_correlation": (
            round(float(np.corrcoef(d, sl)[0, 1]), 3) if len(followers) > 2 else None
        ),
        "bands": bands,
        "followers": followers,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--window-s", type=float, default=10.0)
    ap.add_argument("--json", default="course_noise")
    args = ap.parse_args(argv)
    if not (args.run_dir / "timeseries.csv").is_file():
        print(f"course_noise: no timeseries.csv in {args.run_dir}", file=sys.stderr)
        return 2
    out = analyse(args.run_dir, args.window_s)
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    path = RESULTS_DIR / f"{args.json}.json"
    path.write_text(json.dumps(out, indent=2) + "\n", encoding="utf-8")
    print(
        f"leader course residual: sd {out['leader_course_residual_sd_mrad']} mrad, "
        f"max {out['leader_course_residual_max_mrad']} mrad (last {args.window_s:g} s)"
    )
    print(
        f"e_l sd per distance: {out['e_l_sd_per_distance_mrad']} mrad "
        f"(correlation {out['e_l_sd_distance_correlation']})"
    )
    print("| distance from the leader | followers | e_l sd (median) | e_f sd (median) |")
    print("| --- | --- | --- | --- |")
    for b in out["bands"]:
        to = "" if b["to_m"] is None else f"{b['to_m']:.0f}"
        print(
            f"| {b['from_m']:.0f}-{to} m | {b['followers']} | {b['e_l_sd_median_m']:.3f} m | "
            f"{b['e_f_sd_median_m']:.3f} m |"
        )
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
