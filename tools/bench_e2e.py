"""Benchmark: paper-s1 end to end in lockstep (processes, MAVLink over UDP) vs in-process.

Writes tools/results/bench_e2e.json and prints a table. Goal (issue 3): end to
end at least 50x real time (200 s of flight in under 4 s of wall time) and no
more than 3x the in-process time. Figures reported:

- ``e2e_total_s``: run_scenario wall time (process start, loop, metrics; no plots);
- ``e2e_loop_s``: the manager loop alone (the lockstep path itself);
- ``inprocess_s``: mavform.inprocess.run_inprocess flight loop (no MAVLink);
- ``loop_ms_per_tick``: the manager loop per 50 ms tick;
- ``manager_cpu_s`` / ``participants_cpu_s``: CPU time (user + system) of the
  manager process and of its children (3 sim-vehicles + traffic, start-up
  included) over the fastest run.

Usage: python tools/bench_e2e.py [--scenario paper-s1] [--repeat 1]
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import resource
import tempfile
from pathlib import Path

from mavform.clock import wall_s
from mavform.inprocess import run_inprocess
from mavform.runner import run_scenario
from mavform.scenario import load_scenario


class _LoopTimer(logging.Handler):
    """Picks the manager-loop wall time out of the runner's log line."""

    def __init__(self) -> None:
        super().__init__()
        self.loop_s: list[float] = []
        self.ticks: list[int] = []

    def emit(self, record: logging.LogRecord) -> None:
        if record.getMessage().startswith("manager loop:"):
            self.loop_s.append(float(record.args[0]))  # type: ignore[index]
            self.ticks.append(int(record.args[1]))  # type: ignore[index]


def _cpu_s(who: int) -> float:
    usage = resource.getrusage(who)
    return usage.ru_utime + usage.ru_stime


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", default="paper-s1")
    parser.add_argument("--repeat", type=int, default=1)
    args = parser.parse_args()
    scenario = load_scenario(args.scenario)
    timer = _LoopTimer()
    runner_log = logging.getLogger("mavform.runner")
    runner_log.setLevel(logging.INFO)
    runner_log.addHandler(timer)

    totals: list[float] = []
    cpu: list[tuple[float, float]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(max(1, args.repeat)):
            self0, kids0 = _cpu_s(resource.RUSAGE_SELF), _cpu_s(resource.RUSAGE_CHILDREN)
            t0 = wall_s()
            run_scenario(scenario, Path(tmp) / f"run{k}", make_plots=False)
            totals.append(wall_s() - t0)
            cpu.append(
                (
                    _cpu_s(resource.RUSAGE_SELF) - self0,
                    _cpu_s(resource.RUSAGE_CHILDREN) - kids0,
                )
            )
    inproc = [run_inprocess(scenario).wall_s for _ in range(max(1, args.repeat))]

    duration = scenario.info.duration_s
    e2e_total = min(totals)
    e2e_loop = min(timer.loop_s) if timer.loop_s else float("nan")
    ticks = timer.ticks[timer.loop_s.index(e2e_loop)] if timer.loop_s else 0
    best_cpu = cpu[totals.index(e2e_total)]
    inp = min(inproc)
    result = {
        "scenario": scenario.name,
        "duration_s": duration,
        "cpus": os.cpu_count(),
        "e2e_total_s": e2e_total,
        "e2e_loop_s": e2e_loop,
        "inprocess_s": inp,
        "ticks": ticks,
        "loop_ms_per_tick": 1e3 * e2e_loop / ticks if ticks else None,
        "manager_cpu_s": best_cpu[0],
        "participants_cpu_s": best_cpu[1],
        "e2e_realtime_factor": duration / e2e_total,
        "e2e_loop_realtime_factor": duration / e2e_loop,
        "inprocess_realtime_factor": duration / inp,
        "e2e_over_inprocess": e2e_total / inp,
        "e2e_loop_over_inprocess": e2e_loop / inp,
        "goal_realtime_factor": 50.0,
        "goal_over_inprocess": 3.0,
    }
    out = Path(__file__).resolve().parent / "results" / "bench_e2e.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"{'path':34s} {'wall s':>8s} {'x real time':>12s}")
    print(f"{'end to end (total)':34s} {e2e_total:8.2f} {duration / e2e_total:12.1f}")
    print(f"{'end to end (manager loop only)':34s} {e2e_loop:8.2f} {duration / e2e_loop:12.1f}")
    print(f"{'in-process (no MAVLink)':34s} {inp:8.2f} {duration / inp:12.1f}")
    if ticks:
        print(f"manager loop per tick: {1e3 * e2e_loop / ticks:.3f} ms ({ticks} ticks)")
    print(f"CPU: manager {best_cpu[0]:.2f} s, participants {best_cpu[1]:.2f} s (start-up included)")
    print(f"end to end / in-process: {e2e_total / inp:.2f}x (goal <= 3x); written {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
