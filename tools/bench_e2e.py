"""Benchmark: paper-s1 end to end in lockstep (processes, MAVLink over UDP) vs in-process.

Runs the scenario in two configurations: one ``sim-vehicle`` process per UAV
(``vehicles_per_process=1``, the default) and every UAV hosted in one process
(``vehicles_per_process=0``); the traffic source is its own process in both.
Writes tools/results/bench_e2e.json and prints a table. Goal: end to
end at least 50x real time (200 s of flight in under 4 s of wall time) and no
more than 3x the in-process time. Figures per configuration (min over the
repeats, each figure on its own):

- ``total_s``: run_scenario wall time (process start, loop, stop, metrics; no plots);
- ``start_s``: starting the processes until every port line was read;
- ``loop_s``: the manager loop alone (the lockstep path itself), ``ms_per_tick``;
- ``stop_s``: stopping every process (``stop_all``);
- ``manager_cpu_s`` / ``children_cpu_s``: CPU time (user + system) of this
  process and of its children (start-up included) over the fastest run;
- ``over_inprocess``: total / in-process, against ``inprocess_s``
  (mavform.running.inprocess.run_inprocess flight loop, no MAVLink).

Usage: python tools/bench_e2e.py [--scenario paper-s1] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import resource
import tempfile
from pathlib import Path
from typing import Any

from mavform.running.inprocess import run_inprocess
from mavform.running.options import RunOptions
from mavform.running.runner import run_scenario
from mavform.scenario.loader import Scenario, load_scenario
from mavlayer.clock import wall_s

CONFIGS = (("one process per vehicle", 1), ("all vehicles in one host", 0))
"""(label, vehicles_per_process) of the configurations measured."""


class _RunnerTimes(logging.Handler):
    """Picks the start, loop and stop wall times out of the runner's log lines."""

    def __init__(self) -> None:
        super().__init__()
        self.start_s: list[float] = []
        self.loop_s: list[float] = []
        self.ticks: list[int] = []
        self.stop_s: list[float] = []

    def emit(self, record: logging.LogRecord) -> None:
        msg = record.getMessage()
        args: tuple[Any, ...] = record.args if isinstance(record.args, tuple) else ()
        if msg.startswith("manager loop:"):
            self.loop_s.append(float(args[0]))
            self.ticks.append(int(args[1]))
        elif msg.startswith("processes started:"):
            self.start_s.append(float(args[0]))
        elif msg.startswith("processes stopped:"):
            self.stop_s.append(float(args[0]))

    def clear(self) -> None:
        self.start_s.clear()
        self.loop_s.clear()
        self.ticks.clear()
        self.stop_s.clear()


def _cpu_s(who: int) -> float:
    usage = resource.getrusage(who)
    return usage.ru_utime + usage.ru_stime


def _measure(
    scenario: Scenario, per_process: int, repeat: int, times: _RunnerTimes, tmp: Path
) -> dict[str, Any]:
    """``repeat`` end-to-end runs with ``vehicles_per_process=per_process``."""
    times.clear()
    totals: list[float] = []
    cpu: list[tuple[float, float]] = []
    for k in range(repeat):
        self0, kids0 = _cpu_s(resource.RUSAGE_SELF), _cpu_s(resource.RUSAGE_CHILDREN)
        t0 = wall_s()
        run_scenario(
            scenario,
            tmp / f"k{per_process}-run{k}",
            RunOptions(make_plots=False, vehicles_per_process=per_process),
        )
        totals.append(wall_s() - t0)
        cpu.append((_cpu_s(resource.RUSAGE_SELF) - self0, _cpu_s(resource.RUSAGE_CHILDREN) - kids0))
    total = min(totals)
    loop = min(times.loop_s)
    ticks = times.ticks[times.loop_s.index(loop)]
    best_cpu = cpu[totals.index(total)]
    return {
        "vehicles_per_process": per_process,
        "totals_s": totals,
        "total_s": total,
        "start_s": min(times.start_s),
        "loop_s": loop,
        "stop_s": min(times.stop_s),
        "ticks": ticks,
        "ms_per_tick": 1e3 * loop / ticks,
        "manager_cpu_s": best_cpu[0],
        "children_cpu_s": best_cpu[1],
        "realtime_factor": scenario.info.duration_s / total,
        "loop_realtime_factor": scenario.info.duration_s / loop,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", default="paper-s1")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    repeat = max(1, args.repeat)
    scenario = load_scenario(args.scenario)
    times = _RunnerTimes()
    runner_log = logging.getLogger("mavform.running.runner")
    runner_log.setLevel(logging.INFO)
    runner_log.addHandler(times)

    configs: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, per_process in CONFIGS:
            configs[label] = _measure(scenario, per_process, repeat, times, Path(tmp))
    inproc = min(run_inprocess(scenario).wall_s for _ in range(repeat))
    duration = scenario.info.duration_s
    for figures in configs.values():
        figures["over_inprocess"] = figures["total_s"] / inproc
        figures["loop_over_inprocess"] = figures["loop_s"] / inproc
        figures["meets_realtime_goal"] = figures["realtime_factor"] >= 50.0
        figures["meets_inprocess_goal"] = figures["over_inprocess"] <= 3.0
    result = {
        "scenario": scenario.name,
        "duration_s": duration,
        "cpus": os.cpu_count(),
        "load_avg_1min": os.getloadavg()[0],
        "repeat": repeat,
        "inprocess_s": inproc,
        "inprocess_realtime_factor": duration / inproc,
        "goal_realtime_factor": 50.0,
        "goal_over_inprocess": 3.0,
        "configurations": configs,
    }
    out = Path(__file__).resolve().parent / "results" / "bench_e2e.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    head = f"{'configuration':26s} {'total s':>8s} {'x rt':>6s} {'start s':>8s} {'loop s':>7s}"
    print(f"{head} {'ms/tick':>8s} {'stop s':>7s} {'/inproc':>8s} {'child CPU s':>12s}")
    for label, f in configs.items():
        print(
            f"{label:26s} {f['total_s']:8.2f} {f['realtime_factor']:6.1f} {f['start_s']:8.2f} "
            f"{f['loop_s']:7.2f} {f['ms_per_tick']:8.3f} {f['stop_s']:7.3f} "
            f"{f['over_inprocess']:7.2f}x {f['children_cpu_s']:12.2f}"
        )
    print(f"{'in-process (no MAVLink)':26s} {inproc:8.2f} {duration / inproc:6.1f}")
    print(f"goals: >= 50x real time, <= 3x in-process; load {result['load_avg_1min']:.1f}")
    print(f"written {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
