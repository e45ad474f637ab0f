"""Benchmark: a run's outputs phase (read back, metrics.json, figures), by rows against by columns.

After the flight ``mavform run`` reads ``timeseries.csv`` back and computes
metrics.json and the figures from it. This times that phase alone on an
existing run directory, in a child process per run, the two readers in turn
(A B A B ..., after one warm-up each):

- ``columns``: :func:`mavform.outputs.columns.read_timeseries_columns` of the
  columns metrics and figures declare (what ``mavform run`` does);
- ``rows``: :func:`mavform.outputs.files.read_timeseries`, a dict per row
  (what it did before 12-17).

Per run: wall time, CPU, the child's peak RSS (``wait4``), and its phases
(read, metrics, figures). Medians are quoted, with the load before and after.
Make a big run first, e.g. the 200 s real-time grid of 250 UAVs of
docs/scale.md::

    mavform scenario new grid -n 249 --turn-rate-dps 0.2 --duration-s 200 --out grid.toml
    mavform run grid.toml --realtime --out runs/grid-250

Writes tools/results/bench_outputs.json (``--out`` names another file) and
prints a table.

Usage: python tools/bench_outputs.py RUN_DIR SCENARIO [--pairs 3] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
MODES = ("columns", "rows")


def child(mode: str, run_dir: Path, scenario_ref: str) -> int:
    """One outputs phase as ``mavform run`` does it; prints its phases as JSON."""
    from mavform.outputs import metrics, plots
    from mavform.outputs.columns import read_timeseries_columns
    from mavform.outputs.files import read_timeseries
    from mavform.scenario.loader import load_scenario

    gc.disable()  # as the runner does while it reads back
    scenario = load_scenario(scenario_ref)
    path = run_dir / "timeseries.csv"
    t0 = time.perf_counter()
    if mode == "rows":
        rows: Any = read_timeseries(path)
    else:
        rows = read_timeseries_columns(path, {*metrics.COLUMNS_READ, *plots.COLUMNS_READ})
    t1 = time.perf_counter()
    metrics.compute_metrics(rows, scenario, wall_s=1.0)
    t2 = time.perf_counter()
    slots = {f.sysid: (f.slot.forward_m, f.slot.lateral_m) for f in scenario.followers}
    with tempfile.TemporaryDirectory() as out:
        plots.write_plots(
            rows, Path(out), slots=slots, title=scenario.name, d_min_m=scenario.avoidance.d_min_m
        )
    t3 = time.perf_counter()
    print(json.dumps({"rows": len(rows), "read_s": t1 - t0, "metrics_s": t2 - t1,
                      "plots_s": t3 - t2}))  # fmt: skip
    return 0


def _run_with_rusage(mode: str, run_dir: Path, scenario_ref: str) -> dict[str, Any]:
    """One child's outputs phase, with its CPU and peak RSS from ``wait4``."""
    argv = [sys.executable, __file__, "--child", mode, str(run_dir), scenario_ref]
    start = time.perf_counter()
    with tempfile.TemporaryFile() as out:
        pid = os.posix_spawn(argv[0], argv, os.environ, file_actions=[
            (os.POSIX_SPAWN_DUP2, out.fileno(), 1)])  # fmt: skip
        _, status, usage = os.wait4(pid, 0)
        wall = time.perf_counter() - start
        out.seek(0)
        text = out.read().decode()
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"bench_outputs: {mode} failed (exit {status})")
    result: dict[str, Any] = json.loads(text.strip().splitlines()[-1])
    result.update(
        wall_s=wall, cpu_s=usage.ru_utime + usage.ru_stime, peak_mib=usage.ru_maxrss / 1024.0
    )
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("scenario", help="the run's scenario (a bundled name or a file)")
    parser.add_argument("--pairs", type=int, default=3)
    parser.add_argument("--out", type=Path, default=ROOT / "tools/results/bench_outputs.json")
    args = parser.parse_args()
    if not (args.run_dir / "timeseries.csv").is_file():
        print(f"bench_outputs: no timeseries.csv in {args.run_dir}", file=sys.stderr)
        return 2
    if not 1 <= args.pairs <= 20:
        print("bench_outputs: --pairs must be 1..20", file=sys.stderr)
        return 2
    load_before = os.getloadavg()
    runs: dict[str, list[dict[str, Any]]] = {m: [] for m in MODES}
    for k in range(args.pairs + 1):  # the first pair warms up
        for mode in MODES:
            run = _run_with_rusage(mode, args.run_dir.resolve(), args.scenario)
            if k > 0:
                runs[mode].append(run)
    load_after = os.getloadavg()
    keys = ("wall_s", "cpu_s", "peak_mib", "read_s", "metrics_s", "plots_s")
    medians = {m: {key: statistics.median(r[key] for r in runs[m]) for key in keys} for m in MODES}
    ratios = {
        key: statistics.median(
            a[key] / b[key] for a, b in zip(runs["columns"], runs["rows"], strict=True)
        )
        for key in keys
    }
    doc = {
        "what": "outputs phase of a run: read back, metrics, figures; columns vs rows",
        "run_dir": str(args.run_dir),
        "scenario": args.scenario,
        "rows": runs["columns"][0]["rows"],
        "pairs": args.pairs,
        "load_before": load_before,
        "load_after": load_after,
        "runs": runs,
        "medians": medians,
        "columns_over_rows": ratios,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=2) + "\n")
    print(
        f"{doc['rows']} rows, {args.pairs} pairs, load {load_before[0]:.1f} -> {load_after[0]:.1f}"
    )
    print(f"| figure | {' | '.join(MODES)} | columns / rows (pairs) |")
    print("| --- | --- | --- | --- |")
    for key in keys:
        cells = " | ".join(f"{medians[m][key]:.2f}" for m in MODES)
        print(f"| {key} | {cells} | {ratios[key]:.3f} |")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        sys.exit(child(sys.argv[2], Path(sys.argv[3]), sys.argv[4]))
    sys.exit(main())
