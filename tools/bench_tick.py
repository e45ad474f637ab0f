"""Benchmark: the lockstep manager loop per tick, whole processes, this tree against an old tree.

Both the tree of 2026-12-14 (before the restructuring) and today's log one
line at the end of the flight loop, ``manager loop: X s wall for N ticks``
(the runner's logger at INFO), so that figure is compared like for like; a
small wrapper turns that one logger on and calls the tree's own ``mavform``
entry point. Each run is a whole ``mavform run SCENARIO --no-bus`` process
(its vehicle processes and traffic source included); per run: that loop
time and its ticks, the wall time and the CPU of the process tree
(``RUSAGE_CHILDREN``).

Configurations, interleaved (every configuration once per round, the order
rotating each round, one warm-up each first):

- ``this``: the installed tree with its defaults (the protected law);
- ``this-paper``: the same with ``--avoidance-law paper`` (the paper's law,
  eq 9-13 alone, as the old tree flew);
- ``baseline``: with ``--baseline-venv DIR``, a virtual environment that has
  the old tree installed (``pip install --no-deps -e OLD``): its ``python``
  runs, its ``bin`` goes first on PATH (the old runner starts ``sim-vehicle``
  from PATH).

``--layout K`` passes ``--vehicles-per-process K`` to every configuration
(default 0: all UAVs in one host, today's default for 3 UAVs). Medians are
quoted, per configuration and as ratios pair by pair against ``baseline``
(or ``this-paper`` without one), with the load before and after.

Writes tools/results/bench_tick.json (``--out`` names another file) and
prints a table.

Usage: python tools/bench_tick.py [--scenario paper-s1] [--rounds 5]
       [--baseline-venv DIR] [--layout 0] [--only this,this-paper]
       [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from mavlayer.clock import wall_s

RESULTS_DIR = Path(__file__).resolve().parent / "results"
LOOP_LINE = re.compile(r"manager loop: ([0-9.]+) s wall for ([0-9]+) ticks")
# Turn on the runner's one INFO line (old module name, then today's) and run mavform.
WRAPPER = (
    "import logging, sys\n"
    "for name in ('mavform.runner', 'mavform.running.runner'):\n"
    "    logging.getLogger(name).setLevel(logging.INFO)\n"
    "try:\n"
    "    from mavform.cli.main import main\n"
    "except ImportError:\n"
    "    from mavform.cli import main\n"
    "sys.exit(main(sys.argv[1:]))\n"
)


def _one_run(python: str, bin_dir: Path, args: list[str], out: Path, cwd: Path) -> dict[str, Any]:
    env = dict(os.environ)
    env["PATH"] = f"{bin_dir}{os.pathsep}{env.get('PATH', '')}"
    env.pop("PYTHONPATH", None)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = wall_s()
    proc = subprocess.run(
        [python, "-c", WRAPPER, "run", *args, "--no-bus", "--out", str(out), "--force"],
        cwd=cwd,  # not a source tree: "" on sys.path would shadow the installed one
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        check=False,
        timeout=900,
    )
    wall = wall_s() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    match = LOOP_LINE.search(proc.stderr)
    if proc.returncode != 0 or match is None:
        tail = proc.stderr.strip().splitlines()[-3:]
        raise SystemExit(f"{python} run {' '.join(args)}: exit {proc.returncode}: {tail}")
    loop_s, ticks = float(match.group(1)), int(match.group(2))
    return {
        "loop_s": loop_s,
        "ticks": ticks,
        "tick_ms": 1000.0 * loop_s / ticks,
        "wall_s": wall,
        "cpu_s": (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime),
        "load_1min": os.getloadavg()[0],
    }


def _summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {"runs": len(runs)}
    for key in ("loop_s", "tick_ms", "wall_s", "cpu_s"):
        values = [float(r[key]) for r in runs]
        out[key] = statistics.median(values)
        out[f"{key}_min_max"] = [min(values), max(values)]
    out["ticks"] = runs[0]["ticks"]
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", default="paper-s1")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--baseline-venv", type=Path, default=None)
    parser.add_argument("--layout", type=int, default=0, help="--vehicles-per-process K")
    parser.add_argument("--only", default="", help="comma-separated configurations")
    parser.add_argument("--out", type=Path, default=None, help="the JSON file")
    args = parser.parse_args()
    this_bin = Path(sys.executable).parent
    common = [args.scenario, "--lockstep", "--vehicles-per-process", str(args.layout)]
    configs: dict[str, tuple[str, Path, list[str]]] = {
        "this": (sys.executable, this_bin, common),
        "this-paper": (sys.executable, this_bin, [*common, "--avoidance-law", "paper"]),
    }
    if args.baseline_venv is not None:
        venv = args.baseline_venv.resolve()
        configs["baseline"] = (str(venv / "bin" / "python"), venv / "bin", common)
    if args.only:
        configs = {k: v for k, v in configs.items() if k in args.only.split(",")}
    labels = list(configs)
    reference = "baseline" if "baseline" in configs else "this-paper"
    load_before = os.getloadavg()
    runs: dict[str, list[dict[str, Any]]] = {label: [] for label in labels}
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        for label in labels:  # one warm-up each
            _one_run(*configs[label], tmp / f"warm-{label}", tmp)
        for k in range(max(1, args.rounds)):
            order = labels[k % len(labels) :] + labels[: k % len(labels)]
            for label in order:
                runs[label].append(_one_run(*configs[label], tmp / f"{label}-{k}", tmp))
    ratios: dict[str, dict[str, float]] = {}
    if reference in runs:
        for label in labels:
            if label == reference:
                continue
            ratios[f"{label}/{reference}"] = {
                key: statistics.median(
                    a[key] / b[key] for a, b in zip(runs[label], runs[reference], strict=True)
                )
                for key in ("loop_s", "wall_s", "cpu_s")
            }
    load_after = os.getloadavg()
    result: dict[str, Any] = {
        "scenario": args.scenario,
        "layout_vehicles_per_process": args.layout,
        "rounds": args.rounds,
        "cpus": os.cpu_count(),
        "load_avg_1min_before_after": [load_before[0], load_after[0]],
        "configurations": {label: _summary(r) for label, r in runs.items()},
        "ratios_median_of_rounds": ratios,
        "per_run": runs,
    }
    results = args.out if args.out is not None else RESULTS_DIR / "bench_tick.json"
    results.parent.mkdir(parents=True, exist_ok=True)
    results.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    print(
        f"{args.scenario}, --vehicles-per-process {args.layout}, {args.rounds} rounds, "
        f"load {load_before[0]:.1f} -> {load_after[0]:.1f}"
    )
    print(f"{'':12} {'loop s':>8} {'ms/tick':>8} {'wall s':>8} {'cpu s':>8}")
    for label, s in result["configurations"].items():
        print(
            f"{label:12} {s['loop_s']:8.3f} {s['tick_ms']:8.3f} {s['wall_s']:8.3f} "
            f"{s['cpu_s']:8.3f}"
        )
    for name, r in ratios.items():
        print(f"{name}: loop {r['loop_s']:.3f}, wall {r['wall_s']:.3f}, cpu {r['cpu_s']:.3f}")
    print(f"-> {results}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
