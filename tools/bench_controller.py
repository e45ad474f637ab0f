"""Benchmark: FormationController CPU cost per manager tick for 2 to 100 followers.

Each case flies a synthetic formation closed-loop on the in-process unicycle
model (mavform.running.inprocess.UnicycleFleet, one step per 20 Hz tick): the leader
on its arc, followers in a grid behind it (rows follow the row ahead, so
chains are exercised), starting a few metres off their slots, and one
traffic obstacle crossing the formation so that avoidance acts. Only
``FormationController.step`` is timed (mavlayer.clock.wall_s around each
call). ``paper-s1`` is the bundled scenario itself (3 vehicles). Each
case runs with the automatic kernel choice and with each kernel forced.
``--law-class module:Class`` times a user's law instead, through the wrapper a
run uses (``interface.UserLawController``: dead reckoning, checks, eq 2 errors
and each follower's closest distance), e.g. the bundled example with
``PYTHONPATH=examples --law-class proportional_law:ProportionalLaw``.

Writes tools/results/bench_controller.json and prints a table. Targets:
<= 80 us per tick for the 3-vehicle paper formation, <= 2 ms for 100 followers.

    python tools/bench_controller.py [--ticks 1000] [--sizes 3,10,100,249] [--law-class M:C]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import statistics
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from mavform.laws.controller import ControllerOutput, FormationController
from mavform.laws.interface import OuterLoop, make_controller
from mavform.laws.signals import Obstacle, VehicleState
from mavform.running.inprocess import UnicycleFleet, traffic_at
from mavform.scenario.loader import (
    FollowerConfig,
    LawConfig,
    LeaderConfig,
    ObstacleConfig,
    Scenario,
    ScenarioInfo,
    Slot,
    Start,
    load_scenario,
)
from mavlayer.clock import wall_s

RESULTS = Path(__file__).resolve().parent / "results" / "bench_controller.json"
SPACING_M = 120.0
"""Slot spacing, m (above d_max: the formation alone does not trigger avoidance)."""


def grid_scenario(n_followers: int) -> Scenario:
    """Leader plus ``n_followers`` in rows of up to 10 behind it, one crossing obstacle."""
    cols = min(n_followers, 10)
    followers = []
    for k in range(n_followers):
        row, col = divmod(k, cols)
        lateral = (col - (cols - 1) / 2.0) * SPACING_M
        sysid = 2 + k
        # Row 0 follows the leader, later rows the follower ahead (chains).
        leader = 1 if row == 0 else sysid - cols
        lat_rel = lateral if row == 0 else 0.0
        start = Start(
            north_m=-SPACING_M * (row + 1) + 7.0 * math.sin(k),
            east_m=lateral + 5.0 * math.cos(k),
        )
        followers.append(FollowerConfig(sysid, leader, start, Slot(-SPACING_M, lat_rel)))
    obstacle = ObstacleConfig(north_m=400.0, east_m=-800.0, north_mps=-2.0, east_mps=18.0)
    return Scenario(
        info=ScenarioInfo(name=f"bench-{n_followers}", duration_s=50.0),
        leader=LeaderConfig(1, Start(0.0, 0.0), speed_mps=10.0, turn_rate_dps=0.5),
        followers=tuple(followers),
        obstacles=(obstacle,),
    )


StepFn = Callable[[float, dict[int, VehicleState], list[Obstacle]], ControllerOutput]


def closed_loop(
    scenario: Scenario, ticks: int, ctl: OuterLoop, step: StepFn | None = None
) -> Iterator[ControllerOutput]:
    """Fly ``ticks`` controller ticks closed loop on the unicycle model; each tick's output.

    ``step`` (default ``ctl.step``) is what is called with each tick's states and
    traffic, so a caller can time or record it.
    """
    step = ctl.step if step is None else step
    sysids = scenario.sysids
    starts = []
    for sid in sysids:
        st = scenario.start_of(sid)
        starts.append((st.north_m, st.east_m, math.radians(st.heading_deg), 10.0))
    dt = ctl.nominal_dt_s
    fleet = UnicycleFleet(starts, dt_s=dt)
    for k in range(ticks):
        t = k * dt
        n, e, h = fleet.north_m, fleet.east_m, fleet.heading_rad
        v, w = fleet.airspeed_mps, fleet.turn_rate_rps
        states = {
            sid: VehicleState(
                sid, t, float(n[i]), float(e[i]), 0.0, float(h[i]), float(v[i]), float(w[i]), 0.0
            )
            for i, sid in enumerate(sysids)
        }
        out = step(t, states, traffic_at(scenario, t))
        yield out
        fleet.command_velocity_all(
            np.array([out.commands[s].speed_mps for s in sysids]),
            np.array([out.commands[s].turn_rate_rps for s in sysids]),
        )
        fleet.step()


def measure(scenario: Scenario, ticks: int, kernel: str) -> dict[str, float]:
    """Fly ``ticks`` manager ticks closed-loop; per-tick controller cost in us."""
    ctl: OuterLoop
    if scenario.law.is_paper:
        ctl = FormationController(scenario, kernel=kernel)  # type: ignore[arg-type]
    else:
        ctl = make_controller(scenario)
    costs: list[float] = []
    cpu: list[float] = []

    def timed(
        t: float, states: dict[int, VehicleState], traffic: list[Obstacle]
    ) -> ControllerOutput:
        c0 = time.process_time()
        t0 = wall_s()
        out = ctl.step(t, states, traffic)
        costs.append(wall_s() - t0)
        cpu.append(time.process_time() - c0)
        return out

    active = 0
    for out in closed_loop(scenario, ticks, ctl, timed):
        active += sum(d.avoidance_active for d in out.diagnostics.values())
    us = [c * 1e6 for c in costs[ticks // 10 :]]  # drop the warm-up tenth
    cpu_us = [c * 1e6 for c in cpu[ticks // 10 :]]
    return {
        "cpu_mean_us": statistics.fmean(cpu_us),
        "mean_us": statistics.fmean(us),
        "median_us": statistics.median(us),
        "p99_us": sorted(us)[int(0.99 * (len(us) - 1))],
        "avoiding_follower_ticks": active,
    }


def main() -> None:
    """Run the cases, write the JSON, print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=1000)
    ap.add_argument(
        "--sizes", default="3,10,100,249", help="follower counts, comma separated (249: 250 UAVs)"
    )
    ap.add_argument(
        "--law",
        choices=("protected", "paper"),
        default="protected",
        help="avoidance law (protected: the default of every scenario)",
    )
    ap.add_argument(
        "--kernels",
        default="auto,scalar,vector",
        help="the paper law's kernels to run (the protected law has one)",
    )
    ap.add_argument(
        "--law-class",
        metavar="MODULE:CLASS",
        help="a user's law (importable), timed through the run's wrapper instead",
    )
    ap.add_argument("--out", type=Path, default=RESULTS, help="JSON file to write")
    args = ap.parse_args()
    user = args.law_class is not None
    kernels = ("auto",) if args.law == "protected" or user else tuple(args.kernels.split(","))
    cases: list[tuple[str, Scenario]] = [("paper-s1", load_scenario("paper-s1"))]
    cases += [(f"grid-{n}", grid_scenario(n)) for n in map(int, args.sizes.split(","))]
    results: list[dict[str, float | int | str]] = []
    for name, sc in cases:
        sc = sc.with_law(args.law)
        if user:
            sc = dataclasses.replace(sc, law=LawConfig(class_path=args.law_class))
        for kernel in kernels:
            r = measure(sc, args.ticks, kernel)
            results.append({"case": name, "followers": len(sc.followers), "kernel": kernel, **r})
    payload = {
        "benchmark": "bench_controller",
        "law": args.law_class if user else args.law,
        "load_1min": os.getloadavg()[0],
        "ticks": args.ticks,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "machine": platform.machine(),
        "targets_us": {"paper-s1": 80.0, "grid-100": 2000.0},
        "results": results,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(payload, indent=2) + "\n", encoding="utf-8")
    print(
        f"{'case':<10} {'followers':>9} {'kernel':<7} {'mean us':>9} {'median':>9} {'p99':>9}"
        f" {'CPU us':>9}"
    )
    for row in results:
        print(
            f"{row['case']:<10} {row['followers']:>9} {row['kernel']:<7} {row['mean_us']:>9.1f} "
            f"{row['median_us']:>9.1f} {row['p99_us']:>9.1f} {row['cpu_mean_us']:>9.1f}"
        )
    print(f"wrote {args.out} (law {payload['law']}, 1-min load {payload['load_1min']:.1f})")


if __name__ == "__main__":
    main()
