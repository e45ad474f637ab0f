"""Benchmark: the protected avoidance law per tick, replayed on one scenario's recorded inputs.

Flies SCENARIO in-process once (``run_inprocess``, the law the file names),
records every tick's inputs to ``ProtectedLaw.step`` (time, step, the states
carried to now, the states as received, the traffic), then replays them
through a fresh ``ProtectedLaw`` ``--repeat`` times, timing the CPU of each
replay (``time.process_time``; each step's output dropped as it comes): the
law's own cost per tick, with no vehicles, no sockets and no outputs around
it. It also prints a digest of every replayed command and diagnostic
(``repr``, from an untimed replay after each timed one), so two trees that
must give the same bits can be compared: run this file with
``PYTHONPATH=OTHER_TREE`` for the other side, the two interleaved.

The paper's law is timed the same way for comparison (``FormationController``
with ``[avoidance] law = "paper"``, replayed on the same states).

Writes tools/results/bench_protected.json (``--out`` names another file) and
prints a table.

Usage: python tools/bench_protected.py [--scenario paper-s1] [--repeat 5]
       [--out FILE.json]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import time
from pathlib import Path
from typing import Any

RESULTS_DIR = Path(__file__).resolve().parent / "results"


def _record(scenario_name: str) -> tuple[Any, list[tuple[Any, ...]]]:
    from mavform.laws import protected
    from mavform.running.inprocess import run_inprocess
    from mavform.scenario.loader import load_scenario

    scenario = load_scenario(scenario_name).with_law("protected")
    inputs: list[tuple[Any, ...]] = []
    original = protected.ProtectedLaw.step

    def recording(self: Any, t_s: float, dt: float, now: Any, raw: Any, traffic: Any) -> Any:
        inputs.append((t_s, dt, dict(now), dict(raw), list(traffic)))
        return original(self, t_s, dt, now, raw, traffic)

    protected.ProtectedLaw.step = recording  # type: ignore[method-assign]
    try:
        run_inprocess(scenario)
    finally:
        protected.ProtectedLaw.step = original  # type: ignore[method-assign]
    return scenario, inputs


def _replay(scenario: Any, inputs: list[tuple[Any, ...]]) -> float:
    """The CPU of one replay through a fresh law, its outputs dropped as they come.

    Kept, a big fleet's outputs (a command, a follower tuple and a diagnostic
    per UAV and tick) grow the heap the collector walks, and the figure with it
    (main's law at 250 UAVs on 12-18: 8.2-15.3 ms a tick in three runs kept,
    8.1-8.2 ms in two dropped)."""
    from mavform.laws.protected import ProtectedLaw

    law = ProtectedLaw(scenario)
    step = law.step
    t0 = time.process_time()
    for x in inputs:
        step(*x)
    return time.process_time() - t0


def _digest(scenario: Any, inputs: list[tuple[Any, ...]]) -> str:
    """A digest of every command and diagnostic of one replay (not timed)."""
    from mavform.laws.protected import ProtectedLaw

    law = ProtectedLaw(scenario)
    digest = hashlib.sha256()
    for x in inputs:
        out = law.step(*x)
        digest.update(repr((out.commands, out.followers, out.avoidance)).encode())
    return digest.hexdigest()[:16]


def _replay_paper(scenario: Any, inputs: list[tuple[Any, ...]]) -> float:
    from mavform.laws.interface import make_controller

    paper = scenario.with_law("paper")
    controller = make_controller(paper)
    t0 = time.process_time()
    for t_s, _dt, _now, raw, traffic in inputs:
        controller.step(t_s, raw, traffic)
    return time.process_time() - t0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", default="paper-s1")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--out", type=Path, default=None, help="the JSON file")
    args = parser.parse_args()
    scenario, inputs = _record(args.scenario)
    ticks = len(inputs)
    protected_s: list[float] = []
    paper_s: list[float] = []
    digests: set[str] = set()
    for _ in range(max(1, args.repeat)):
        protected_s.append(_replay(scenario, inputs))
        digests.add(_digest(scenario, inputs))
        paper_s.append(_replay_paper(scenario, inputs))
    result: dict[str, Any] = {
        "scenario": args.scenario,
        "ticks": ticks,
        "repeat": args.repeat,
        "cpus": os.cpu_count(),
        "load_avg_1min": os.getloadavg()[0],
        "protected_us_per_tick": 1e6 * statistics.median(protected_s) / ticks,
        "protected_us_per_tick_min_max": [
            1e6 * min(protected_s) / ticks,
            1e6 * max(protected_s) / ticks,
        ],
        "paper_us_per_tick": 1e6 * statistics.median(paper_s) / ticks,
        "digest": sorted(digests),
    }
    results = args.out if args.out is not None else RESULTS_DIR / "bench_protected.json"
    results.parent.mkdir(parents=True, exist_ok=True)
    results.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    print(
        f"{args.scenario}: {ticks} ticks, {args.repeat} replays, "
        f"load {result['load_avg_1min']:.1f}: "
        f"protected {result['protected_us_per_tick']:.1f} us CPU/tick, "
        f"paper {result['paper_us_per_tick']:.1f}; digest {','.join(sorted(digests))}"
    )
    print(f"-> {results}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
