"""Benchmark of the vehicle's numerical core: Fleet.step() cost for n = 1, 3 and 100.

Rate cases have a stuck aileron on vehicle 0 (so the MRAC adapts and projects
every step, the expensive path); ``n=1 healthy`` has none (dead zone: no
adaptation). Also records the inner-loop figures quoted in
README.md ("The vehicle's numerical core") (stuck-actuator survey at trim 10 m/s, MRAC vs
fixed-gain baseline), each case run twice, the second time from a 1e-12 rad
initial bank: where the two differ the case is chaotic and its figures are
only meaningful to that spread. Writes tools/results/bench_physics.json and
prints a table. Usage: ``python tools/bench_physics.py [--seconds S] [--rounds N]``.

The four rate cases are measured in ``--rounds`` interleaved rounds (n=1,
healthy, n=3, n=100, then again), each on a fresh fleet, in CPU time of this
process (``time.process_time``: what another process's load does not add);
the figures are the medians over the rounds, with their minimum and maximum,
and the load average before and after is recorded.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from sim_vehicle.dynamics.fleet import Fleet, InitialState, VehicleConfig

RESULTS = Path(__file__).resolve().parent / "results" / "bench_physics.json"


def _rate(n: int, min_seconds: float, faulted: bool = True) -> dict[str, float]:
    fleet = Fleet(VehicleConfig(), [InitialState(east_m=20.0 * i) for i in range(n)])
    if faulted:
        fleet.inject_fault(0, 2, math.radians(20.0))  # adaptation active on one vehicle
    for _ in range(200):
        fleet.step()
    steps = 0
    start = time.process_time()
    # Bounded: at most 200 000 steps or min_seconds of CPU time.
    while steps < 200_000:
        for _ in range(500):
            fleet.step()
        steps += 500
        if time.process_time() - start >= min_seconds:
            break
    elapsed = time.process_time() - start
    per_step = elapsed / steps
    return {
        "n": n,
        "faulted": faulted,
        "steps": steps,
        "steps_per_s": 1.0 / per_step,
        "us_per_step": per_step * 1e6,
        "us_per_vehicle_step": per_step * 1e6 / n,
    }


def _median(rows: list[dict[str, float]]) -> dict[str, Any]:
    """Medians of the rounds' figures, with the per-vehicle cost's spread."""
    per_vehicle = [r["us_per_vehicle_step"] for r in rows]
    out: dict[str, Any] = {k: rows[0][k] for k in ("n", "faulted")}
    for key in ("steps_per_s", "us_per_step", "us_per_vehicle_step"):
        out[key] = statistics.median(r[key] for r in rows)
    out["us_per_vehicle_step_min_max"] = [min(per_vehicle), max(per_vehicle)]
    return out


def _fault_case(
    adaptive: bool, actuator: int, stuck_deg: float, seconds: float = 60.0, bank0: float = 0.0
) -> dict:
    fleet = Fleet(VehicleConfig(), [InitialState(bank_rad=bank0)])
    fleet.set_adaptive(0, adaptive)
    steps = int(seconds / fleet.dt_s)
    bank = np.zeros(steps)
    heading = np.zeros(steps)
    departed_at = None
    for k in range(steps):
        if k == int(1.0 / fleet.dt_s):
            fleet.inject_fault(0, actuator, math.radians(stuck_deg))
        fleet.step()
        bank[k] = fleet.bank_rad[0]
        heading[k] = fleet.heading_rad[0]
        if departed_at is None and fleet.departed[0]:
            departed_at = fleet.time_s
    heading = np.unwrap(heading)
    return {
        "adaptive": adaptive,
        "actuator": ["elevator", "throttle", "aileron", "rudder"][actuator],
        "stuck_deg": stuck_deg,
        "rms_bank_error_deg": math.degrees(float(np.sqrt(np.mean(bank**2)))),
        "final_bank_deg": math.degrees(float(bank[-1])),
        "heading_drift_deg": math.degrees(float(heading[-1] - heading[0])),
        "departed_at_s": departed_at,
        "final_actuators_deg": [round(math.degrees(float(a)), 2) for a in fleet.actuator_rad[0]],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=1.0, help="CPU time per rate sample")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds (median)")
    args = parser.parse_args(argv)
    load_before = os.getloadavg()[0]
    cases = {"n=1": (1, True), "n=1 healthy": (1, False), "n=3": (3, True), "n=100": (100, True)}
    samples: dict[str, list[dict[str, float]]] = {name: [] for name in cases}
    for _ in range(max(1, args.rounds)):
        for name, (n, faulted) in cases.items():
            samples[name].append(_rate(n, args.seconds, faulted=faulted))
    medians = {name: _median(rows) for name, rows in samples.items()}
    one, healthy, three, batch = (medians[name] for name in cases)
    ratio = one["us_per_vehicle_step"] / batch["us_per_vehicle_step"]
    cpu_share_100hz = one["us_per_step"] * 1e-6 * 100.0
    faults = []
    for adaptive in (True, False):
        for act, deg in ((2, 20.0), (2, 30.0), (2, 40.0), (3, 13.0), (0, 5.0)):
            case = _fault_case(adaptive, act, deg)
            nudged = _fault_case(adaptive, act, deg, bank0=1e-12)
            case["perturbed_1e-12_rad"] = {
                k: nudged[k] for k in ("rms_bank_error_deg", "final_bank_deg", "departed_at_s")
            }
            faults.append(case)
    result = {
        "rounds": max(1, args.rounds),
        "clock": "process CPU time",
        "load_1min_before_after": [load_before, os.getloadavg()[0]],
        "single": one,
        "single_healthy": healthy,
        "fleet_3": three,
        "batch_100": batch,
        "per_vehicle_cost_ratio": ratio,
        "single_vehicle_core_share_at_100hz": cpu_share_100hz,
        "fault_survey_60s_trim_10mps": faults,
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2) + "\n")
    out = sys.stdout
    rounds = result["rounds"]
    out.write(f"CPU time, medians of {rounds} interleaved rounds; load {load_before:.2f}\n")
    out.write("case           steps/s      us/step   us/vehicle-step   (min..max)\n")
    for name, r in medians.items():
        lo, hi = r["us_per_vehicle_step_min_max"]
        out.write(
            f"{name:<11}{r['steps_per_s']:>12.0f}{r['us_per_step']:>12.1f}"
            f"{r['us_per_vehicle_step']:>16.2f}   ({lo:.2f}..{hi:.2f})\n"
        )
    out.write(f"batch is {ratio:.0f}x cheaper per vehicle; one vehicle at 100 Hz uses ")
    out.write(f"{100 * cpu_share_100hz:.2f}% of a core (physics + MRAC only)\n\n")
    out.write(
        "fault (t=1 s, 60 s, trim 10 m/s)  mode      rms bank  final bank  drift  departed"
        "   | 1e-12 rad nudge: rms  final\n"
    )
    for f in faults:
        dep = "-" if f["departed_at_s"] is None else f"{f['departed_at_s']:.2f} s"
        p = f["perturbed_1e-12_rad"]
        out.write(
            f"{f['actuator']:<9}{f['stuck_deg']:>6.0f} deg{'':<16}"
            f"{'MRAC' if f['adaptive'] else 'baseline':<9}{f['rms_bank_error_deg']:>9.2f}"
            f"{f['final_bank_deg']:>12.2f}{f['heading_drift_deg']:>7.0f}  {dep:<9}"
            f"|{p['rms_bank_error_deg']:>22.2f}{p['final_bank_deg']:>7.2f}\n"
        )
    out.write(f"\nwrote {RESULTS}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
