"""Benchmark of the vehicle's numerical core: Fleet.step() cost for n = 1, 3 and 100.

Rate cases have a stuck aileron on vehicle 0 (so the MRAC adapts and projects
every step, the expensive path); ``n=1 healthy`` has none (dead zone: no
adaptation). Also records the inner-loop figures quoted in
README.md ("The vehicle's numerical core") (stuck-actuator survey at trim 10 m/s, MRAC vs
fixed-gain baseline), each case run twice, the second time from a 1e-12 rad
initial bank: where the two differ the case is chaotic and its figures are
only meaningful to that spread. Writes tools/results/bench_physics.json and
prints a table. Usage: ``python tools/bench_physics.py [--seconds S]``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from mavlayer.clock import wall_s
from sim_vehicle.dynamics.fleet import Fleet, InitialState, VehicleConfig

RESULTS = Path(__file__).resolve().parent / "results" / "bench_physics.json"


def _rate(n: int, min_seconds: float, faulted: bool = True) -> dict[str, float]:
    fleet = Fleet(VehicleConfig(), [InitialState(east_m=20.0 * i) for i in range(n)])
    if faulted:
        fleet.inject_fault(0, 2, math.radians(20.0))  # adaptation active on one vehicle
    for _ in range(200):
        fleet.step()
    steps = 0
    start = wall_s()
    # Bounded: at most 200 000 steps or min_seconds of wall time.
    while steps < 200_000:
        for _ in range(500):
            fleet.step()
        steps += 500
        if wall_s() - start >= min_seconds:
            break
    elapsed = wall_s() - start
    per_step = elapsed / steps
    return {
        "n": n,
        "faulted": faulted,
        "steps": steps,
        "steps_per_s": 1.0 / per_step,
        "us_per_step": per_step * 1e6,
        "us_per_vehicle_step": per_step * 1e6 / n,
    }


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
    parser.add_argument("--seconds", type=float, default=2.0, help="wall time per rate case")
    args = parser.parse_args(argv)
    one = _rate(1, args.seconds)
    healthy = _rate(1, args.seconds, faulted=False)
    three = _rate(3, args.seconds)
    batch = _rate(100, args.seconds)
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
    out.write("case           steps/s      us/step   us/vehicle-step\n")
    for name, r in (("n=1", one), ("n=1 healthy", healthy), ("n=3", three), ("n=100", batch)):
        out.write(
            f"{name:<11}{r['steps_per_s']:>12.0f}{r['us_per_step']:>12.1f}"
            f"{r['us_per_vehicle_step']:>16.2f}\n"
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
