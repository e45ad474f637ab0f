"""Benchmark: the manager's garbage-collector pauses in one whole ``mavform run``.

Runs ``mavform run ARGS...`` in this process (the manager's own process: its
vehicle hosts are started as usual) with a ``gc.callbacks`` hook that times
every collection, and writes per generation the count, the total and the
longest pause, the full collections' pauses one by one and the objects they
freed, beside the run's tick figures (metrics.json ``ticks``, ``timing_s``).
``--no-freeze`` runs the manager's flight without :func:`mavlayer.heap.frozen_setup`
(as before 12-17; its vehicle hosts keep theirs), for comparison in one tree.

Measured with it (docs/scale-history.md, "The collector's full passes"): the 40 s
turning grid of 250 UAVs in real time::

    mavform scenario new grid -n 249 --turn-rate-dps 0.2 --duration-s 40 --out grid40.toml
    python tools/gc_pauses.py --json gc_pauses_rt250 -- grid40.toml --realtime --out runs/g

Writes tools/results/<json>.json and prints a table.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
import os
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RESULTS_DIR = ROOT / "tools" / "results"


class Pauses:
    """Every collection's duration by generation (a ``gc.callbacks`` entry)."""

    def __init__(self) -> None:
        self.count = [0, 0, 0]
        self.total_s = [0.0, 0.0, 0.0]
        self.max_s = [0.0, 0.0, 0.0]
        self.full: list[tuple[float, int]] = []
        """Each full collection: (pause s, objects freed)."""
        self._t0 = 0.0

    def __call__(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
            return
        pause = time.perf_counter() - self._t0
        g = info["generation"]
        self.count[g] += 1
        self.total_s[g] += pause
        self.max_s[g] = max(self.max_s[g], pause)
        if g == 2:
            self.full.append((pause, info["collected"]))


@contextlib.contextmanager
def _unfrozen() -> Iterator[None]:
    """The flight without the freeze (the manager's ``frozen_setup`` made a no-op)."""
    from mavform.running import manager

    @contextlib.contextmanager
    def nothing() -> Iterator[None]:
        yield

    saved = manager.frozen_setup
    manager.frozen_setup = nothing
    try:
        yield
    finally:
        manager.frozen_setup = saved


def _out_dir(run_args: list[str]) -> Path | None:
    for k, arg in enumerate(run_args[:-1]):
        if arg == "--out":
            return Path(run_args[k + 1])
    return None


def main() -> int:
    """Run ``mavform run`` with the hook, write the JSON, print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default="gc_pauses", help="tools/results/<name>.json")
    ap.add_argument(
        "--no-freeze", action="store_true", help="the manager's flight without frozen_setup"
    )
    ap.add_argument("run_args", nargs=argparse.REMAINDER, help="-- then mavform run's arguments")
    args = ap.parse_args()
    run_args = args.run_args[1:] if args.run_args[:1] == ["--"] else []
    out = _out_dir(run_args)
    if not run_args or out is None:
        print("gc_pauses: give mavform run's arguments after --, with --out DIR", file=sys.stderr)
        return 2
    from mavform.cli.main import main as mavform_main

    pauses = Pauses()
    load = os.getloadavg()[0]
    gc.callbacks.append(pauses)
    try:
        with _unfrozen() if args.no_freeze else contextlib.nullcontext():
            code = mavform_main(["run", *run_args])
    finally:
        gc.callbacks.remove(pauses)
    if code != 0:
        print(f"gc_pauses: mavform run exited {code}", file=sys.stderr)
        return code
    metrics = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    doc: dict[str, Any] = {
        "tool": "tools/gc_pauses.py",
        "run": run_args,
        "freeze": not args.no_freeze,
        "load_1min": load,
        "generations": [
            {
                "generation": g,
                "count": pauses.count[g],
                "total_ms": 1e3 * pauses.total_s[g],
                "max_ms": 1e3 * pauses.max_s[g],
            }
            for g in range(3)
        ],
        "full_pauses_ms": [round(1e3 * p, 2) for p, _ in pauses.full],
        "full_freed": [n for _, n in pauses.full],
        "ticks": metrics.get("ticks"),
        "timing_s": metrics.get("timing_s"),
        "flight_realtime_factor": metrics.get("flight_realtime_factor"),
    }
    path = RESULTS_DIR / f"{args.json}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    print(f"{'generation':>10} {'count':>6} {'total ms':>9} {'max ms':>8}")
    for row in doc["generations"]:
        g, n, total, longest = row["generation"], row["count"], row["total_ms"], row["max_ms"]
        print(f"{g:>10} {n:>6} {total:>9.1f} {longest:>8.1f}")
    ticks = doc["ticks"] or {}
    print(
        f"freeze {doc['freeze']}; full collections freed {sum(doc['full_freed'])} objects; "
        f"ticks skipped {ticks.get('skipped_ticks')}, late {ticks.get('late_ticks')}; "
        f"wrote {path} (load {load:.1f})"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
