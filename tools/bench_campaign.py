"""Benchmark: campaigns on Dask, runs per minute with 1 and 2 workers, and Dask's overhead.

For each mode (in-process, end to end), each repeat measures, in this order
(interleaved, so load from other users of the machine spreads over all):

- ``alone``: the same scenario flown once in this process, warm (in-process:
  ``run_inprocess``; end to end: ``run_scenario``, lockstep, no bus, no plots);
- ``1 worker`` and ``2 workers``: a campaign of N identical runs of it (one
  ``[[random]]`` over ``scenario.seed``, which an in-process run does not use
  and a perfect link ignores) on a fresh embedded ``LocalCluster``.

Figures per campaign: ``cluster_s`` (LocalCluster and Client start),
``warm_s`` (every worker's first imports, run once on each before the
campaign), ``fly_s`` (first submission to last result), ``finish_s``
(runs.csv, summary.json, figures), ``runs_per_min = 60 N / fly_s``,
``task_s`` (median wall time of a run on its worker) and, with one worker
(which flies the runs one after the other), ``overhead_per_run_s = (fly_s -
the sum of the runs' wall times) / N``: what Dask (pickling, scheduling, the
result's trip back and its file) adds to each run, whatever the load makes
the runs cost. Goals: 2 workers within 15 % of 2x one worker (speed-up >=
1.7), and the overhead under 5 % of a run alone. Medians over the repeats;
the 1-minute load average is recorded before and after.
Writes tools/results/bench_campaign.json and prints a table.

Usage: python tools/bench_campaign.py [--repeat 3] [--runs 16] [--e2e-runs 4] [--skip-e2e]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import statistics
import tempfile
import textwrap
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from mavform.campaign.engine import CampaignProgress, open_client, run_campaign
from mavform.campaign.grid import expand
from mavform.campaign.loader import parse_campaign
from mavform.running.inprocess import run_inprocess
from mavform.running.options import RunOptions
from mavform.running.runner import run_scenario
from mavform.scenario.loader import Scenario, parse_scenario
from mavlayer.clock import wall_s

RESULTS = Path(__file__).resolve().parent / "results" / "bench_campaign.json"


def _campaign_text(mode: str, runs: int, duration_s: float) -> str:
    return textwrap.dedent(
        f"""
        [campaign]
        name = "bench-{mode}"
        scenario = "paper-s1"
        mode = "{mode}"

        [set]
        "scenario.duration_s" = {duration_s!r}

        [[random]]
        key = "scenario.seed"
        integers = [0, 1000000]
        samples = {runs}
        """
    )


def _load() -> float:
    return os.getloadavg()[0]


def _alone(mode: str, scenario: Scenario, tmp: Path) -> float:
    start = wall_s()
    if mode == "inprocess":
        run_inprocess(scenario)
    else:
        run_scenario(scenario, tmp / "alone", RunOptions(force=True, make_plots=False))
    return wall_s() - start


def _warm() -> None:
    """On every worker: the imports a run makes on its first call (numpy, scipy, the laws)."""
    import mavform.campaign.engine
    import mavform.running.inprocess
    import mavform.running.runner  # noqa: F401


@contextlib.contextmanager
def _timed_client(workers: int, out: dict[str, float]) -> Iterator[Any]:
    start = wall_s()
    with open_client(None, workers) as client:
        client.wait_for_workers(workers, timeout=120)
        out["cluster_s"] = wall_s() - start
        client.run(_warm)  # a cluster's start, not a run's cost
        out["ready_at_s"] = wall_s()
        out["warm_s"] = out["ready_at_s"] - start - out["cluster_s"]
        yield client


def _campaign(mode: str, text: str, workers: int, tmp: Path) -> dict[str, Any]:
    spec = parse_campaign(text)
    runs = expand(spec)
    times: dict[str, float] = {}
    last: list[float] = []

    def progress(p: CampaignProgress) -> None:
        if p.done > 0:
            last.append(wall_s())

    out = tmp / f"{mode}-{workers}"
    start = wall_s()
    run_campaign(
        spec, runs, out, lambda: _timed_client(workers, times), force=True, on_progress=progress
    )
    end = wall_s()
    walls = []
    for f in (out / "results").glob("*.json"):
        result = json.loads(f.read_text())
        if result["error"]:
            raise RuntimeError(f"run {result['index']} failed: {result['error']}")
        walls.append(float(result["wall_s"]))
    fly_s = last[-1] - times["ready_at_s"]  # from the cluster ready to the last result
    return {
        "workers": workers,
        "runs": len(runs),
        "cluster_s": times["cluster_s"],
        "warm_s": times["warm_s"],
        "fly_s": fly_s,
        "finish_s": end - last[-1],
        "total_s": end - start,
        "runs_per_min": 60.0 * len(runs) / fly_s,
        "task_s": statistics.median(walls),
        "task_sum_s": sum(walls),
        # One worker flies the runs one after the other: what is not inside a run is Dask's.
        "outside_runs_per_run_s": (workers * fly_s - sum(walls)) / len(runs),
    }


def _median(samples: list[dict[str, Any]], key: str) -> float:
    return float(statistics.median(s[key] for s in samples))


def _bench_mode(mode: str, runs: int, duration_s: float, repeat: int, tmp: Path) -> dict[str, Any]:
    text = _campaign_text(mode, runs, duration_s)
    base = expand(parse_campaign(text))[0]
    scenario = parse_scenario(base.scenario_text)
    _alone(mode, scenario, tmp)  # warm this process (imports, caches)
    alone: list[float] = []
    one: list[dict[str, Any]] = []
    two: list[dict[str, Any]] = []
    for k in range(repeat):
        print(f"  {mode}: repeat {k + 1}/{repeat} (load {_load():.2f})", flush=True)
        alone.append(_alone(mode, scenario, tmp))
        one.append(_campaign(mode, text, 1, tmp))
        two.append(_campaign(mode, text, 2, tmp))
    alone_s = statistics.median(alone)
    per_run_1 = _median(one, "fly_s") / runs
    task_1 = _median(one, "task_s")
    overhead = _median(one, "outside_runs_per_run_s")
    rate_1, rate_2 = _median(one, "runs_per_min"), _median(two, "runs_per_min")
    return {
        "mode": mode,
        "scenario": "paper-s1",
        "duration_s": duration_s,
        "runs": runs,
        "alone_s": alone_s,
        "alone_samples_s": alone,
        "one_worker": one,
        "two_workers": two,
        "runs_per_min_1": rate_1,
        "runs_per_min_2": rate_2,
        "speedup_2": rate_2 / rate_1,
        "goal_speedup_2": 1.7,
        "task_s_1": task_1,
        "per_run_1_s": per_run_1,
        "overhead_per_run_s": overhead,
        "overhead_pct_of_alone": 100.0 * overhead / alone_s,
        "goal_overhead_pct": 5.0,
        "task_over_alone": task_1 / alone_s,
        "cluster_s": _median(one + two, "cluster_s"),
        "finish_s": _median(one + two, "finish_s"),
    }


def _table(results: list[dict[str, Any]]) -> str:
    lines = [
        "| mode | run alone | runs/min, 1 worker | 2 workers | speed-up (goal >= 1.7) "
        "| Dask overhead per run (goal < 5 %) | cluster start |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in results:
        lines.append(
            f"| {r['mode']} ({r['duration_s']:g} s of paper-s1, {r['runs']} runs) "
            f"| {r['alone_s']:.2f} s | {r['runs_per_min_1']:.1f} | {r['runs_per_min_2']:.1f} "
            f"| {r['speedup_2']:.2f}x | {1000 * r['overhead_per_run_s']:.0f} ms "
            f"({r['overhead_pct_of_alone']:.1f} %) | {r['cluster_s']:.1f} s |"
        )
    return "\n".join(lines)


def main() -> None:
    """Run the benchmark, write the JSON, print the table."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--runs", type=int, default=16, help="in-process runs per campaign")
    p.add_argument("--duration-s", type=float, default=200.0, help="in-process flight time")
    p.add_argument("--e2e-runs", type=int, default=4, help="end-to-end runs per campaign")
    p.add_argument("--e2e-duration-s", type=float, default=100.0, help="end-to-end flight time")
    p.add_argument("--skip-e2e", action="store_true")
    args = p.parse_args()
    logging.getLogger("distributed").setLevel(logging.ERROR)
    load_before = _load()
    results = []
    with tempfile.TemporaryDirectory(prefix="bench-campaign-") as tmp:
        results.append(_bench_mode("inprocess", args.runs, args.duration_s, args.repeat, Path(tmp)))
        if not args.skip_e2e:
            results.append(
                _bench_mode("e2e", args.e2e_runs, args.e2e_duration_s, args.repeat, Path(tmp))
            )
    import dask
    import distributed

    doc = {
        "cpus": os.cpu_count(),
        "load_avg_1min_before": load_before,
        "load_avg_1min_after": _load(),
        "repeat": args.repeat,
        "dask": dask.__version__,
        "distributed": distributed.__version__,
        "results": results,
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(doc, indent=2) + "\n")
    print(_table(results))
    print(
        f"load (1 min) {load_before:.2f} before, {doc['load_avg_1min_after']:.2f} after; {RESULTS}"
    )


if __name__ == "__main__":
    main()
