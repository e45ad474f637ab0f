"""Benchmark and evidence for the airframe seam: linear (the paper's) vs JSBSim (small-uav).

Writes ``tools/results/bench_airframes.json``, prints tables, and (unless
``--no-figures``) draws ``docs/img/airframe-aileron20.png`` and
``docs/img/airframe-fault-survey.png``. Sections (``--only`` picks some):

- ``trim``: the speeds small-uav trims at (100 m above the ground), with the trim;
- ``matrices``: its linearisation at 25 m/s reduced to the paper's 8 states,
  beside the paper's A, B; open-loop modes and the nominal closed loop's poles;
- ``cost``: Fleet.step() cost per vehicle-step, linear vs JSBSim, n = 1, 10,
  100 (stuck aileron on vehicle 0, as tools/bench_physics.py), measured
  interleaved (linear, JSBSim, linear, ...) over ``--rounds`` rounds, medians;
  JSBSim at the inner rate (1 substep, the default) and at 200 Hz (2);
  start-up per vehicle; 250 JSBSim vehicles' wall and CPU time per simulated
  second, in one host and as two hosts of 125 run at once; JSBSim's run()
  alone for 1..250 instances stepped in turn (each FGFDMExec is about 250 KB:
  beyond about 10 they no longer fit the 2 MB per-core L2 cache and a run costs
  several times more). Wall and CPU (getrusage) time are both recorded: on
  this shared 2-core host the wall figures swing with the other load, CPU less;
- ``isolated``: the same per-vehicle-step cost with every configuration in a
  fresh child process (no other fleet's JSBSim instances in its caches), rounds
  interleaved (linear, JSBSim, JSBSim through the old stepper, ...), CPU
  medians; "old stepper" is the Python around ``run()`` before it was written
  out as closures (a list comprehension over the 14 getters), so the same run
  measures what that change bought;
- ``hosts``: the whole vehicle side of one ``sim-vehicle`` process without its
  sockets: a :class:`~sim_vehicle.endpoint.host.VehicleHost` over n vehicles
  with the default telemetry streams, stepped in 50 ms ticks with every queued
  frame taken (the MAVLink encoding included), CPU and wall per simulated
  second: 250 linear, 250 JSBSim in one host, and two hosts of 125 at once
  (one per core), interleaved;
- ``faults``: stuck-actuator survey, MRAC vs fixed gain, both airframes (linear
  at the paper's 10 m/s, small-uav at its 25 m/s cruise), fault at t = 1 s,
  60 s: "inner" holds wings level (as tools/bench_physics.py), "track" adds a
  20 Hz cross-track hold (psi_ref = -atan(y / 50 m), omega = 0.5 (psi_ref - psi),
  the outer loop a formation law is), which shows the sideslip moving the track.

Usage: ``python tools/bench_airframes.py [--only cost,isolated,hosts,faults] [--rounds 3]
[--seconds 1]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from mavlayer.clock import wall_s
from sim_vehicle.dynamics import jsbsim_model as jm
from sim_vehicle.dynamics.aircraft import paper_input_matrix, paper_state_matrix
from sim_vehicle.dynamics.airframe import make_fleet
from sim_vehicle.dynamics.fleet import Fleet, InitialState, VehicleConfig
from sim_vehicle.dynamics.jsbsim_fleet import JsbsimFleet, JsbsimOptions
from sim_vehicle.dynamics.nominal import design_nominal

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "tools" / "results" / "bench_airframes.json"
FIG_AILERON = ROOT / "docs" / "img" / "airframe-aileron20.png"
FIG_SURVEY = ROOT / "docs" / "img" / "airframe-fault-survey.png"
MODEL = "small-uav"
UAV = f"jsbsim:{MODEL}"
CRUISE_MPS = 25.0
PAPER_MPS = 10.0
HOME_M = 100.0
ACTUATORS = ("elevator", "throttle", "aileron", "rudder")


def _fleet(airframe: str, n: int, adaptive: bool = True, substeps: int = 1) -> Fleet:
    speed = PAPER_MPS if airframe == "linear" else CRUISE_MPS
    cfg = VehicleConfig(trim_speed_mps=speed, adaptive=adaptive)
    initial = [InitialState(east_m=60.0 * i) for i in range(n)]
    opts = None if airframe == "linear" else JsbsimOptions(substeps=substeps)
    fleet = make_fleet(cfg, initial, airframe, jsbsim=opts)
    assert isinstance(fleet, Fleet)
    return fleet


# -- trim ---------------------------------------------------------------------------------------


def trim_section() -> dict[str, Any]:
    """small-uav's trims from 12 to 42 m/s."""
    rows: list[dict[str, Any]] = []
    for speed, tp in jm.trim_range(MODEL, HOME_M, [float(v) for v in range(12, 43)]):
        if isinstance(tp, str):
            rows.append({"speed_mps": speed, "trimmed": False, "reason": tp})
            continue
        rows.append(
            {
                "speed_mps": speed,
                "trimmed": True,
                "alpha_deg": round(math.degrees(tp.alpha_rad), 2),
                "throttle": round(tp.throttle, 3),
                "elevator_deg": round(math.degrees(tp.elevator_rad), 2),
                "aileron_deg": round(math.degrees(tp.aileron_rad), 3),
                "rudder_deg": round(math.degrees(tp.rudder_rad), 3),
                "beta_deg": round(math.degrees(tp.beta_rad), 3),
            }
        )
    ok = [r["speed_mps"] for r in rows if r["trimmed"]]
    return {"altitude_m": HOME_M, "rows": rows, "lowest_mps": min(ok), "highest_mps": max(ok)}


# -- matrices -----------------------------------------------------------------------------------


def _modes(a: np.ndarray) -> list[list[float]]:
    ev = np.linalg.eigvals(a)
    ev = ev[np.lexsort((ev.imag, ev.real))]
    return [[round(float(e.real), 4), round(float(e.imag), 4)] for e in ev]


def matrices_section() -> dict[str, Any]:
    """The reduced linearisation beside the paper's model, and both nominal closed loops."""
    lin = jm.linearise(MODEL, CRUISE_MPS, HOME_M)
    out: dict[str, Any] = {
        "trim_speed_mps": CRUISE_MPS,
        "dropped_coupling": round(lin.dropped_coupling, 4),
    }
    from sim_vehicle.dynamics.aircraft import AircraftModel

    for name, a, b, v in (
        ("paper", paper_state_matrix(), paper_input_matrix(), PAPER_MPS),
        (MODEL, lin.a, lin.b, CRUISE_MPS),
    ):
        design = design_nominal(AircraftModel(trim_speed_mps=v, a=np.array(a), b=np.array(b)), 0.01)
        poles = np.log(np.linalg.eigvals(design.am).astype(complex)) / 0.01
        out[name] = {
            "A": np.round(a, 4).tolist(),
            "B": np.round(b, 4).tolist(),
            "open_loop_modes": _modes(a),
            "closed_loop_poles_100hz": _modes(np.diag(poles)),
            "K": np.round(design.k, 4).tolist(),
        }
    return out


# -- cost ---------------------------------------------------------------------------------------


def _cpu_s() -> float:
    """This process's CPU time (user + system), s: steadier than wall time on a shared host."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _per_vehicle_step_us(fleet: Fleet, seconds: float) -> tuple[float, float]:
    """(wall, CPU) microseconds per vehicle-step."""
    fleet.inject_fault(0, 2, math.radians(20.0))  # vehicle 0 adapts (the expensive path)
    for _ in range(100):
        fleet.step()
    steps = 0
    start, cpu0 = wall_s(), _cpu_s()
    while steps < 100_000:
        for _ in range(50):
            fleet.step()
        steps += 50
        if wall_s() - start >= seconds:
            break
    wall, cpu = wall_s() - start, _cpu_s() - cpu0
    return wall / steps / fleet.n * 1e6, cpu / steps / fleet.n * 1e6


def cost_section(rounds: int, seconds: float) -> dict[str, Any]:
    """Interleaved per-vehicle-step costs; start-up; 250 vehicles against real time."""
    kinds = (("linear", 1), (UAV, 1), (UAV, 2))
    samples: dict[str, list[float]] = {}
    cpu: dict[str, list[float]] = {}
    fleets = {
        (kind, sub, n): _fleet(kind, n, substeps=sub) for kind, sub in kinds for n in (1, 10, 100)
    }
    for _ in range(rounds):
        for n in (1, 10, 100):
            for kind, sub in kinds:
                key = f"{kind} substeps={sub} n={n}" if kind != "linear" else f"linear n={n}"
                wall_us, cpu_us = _per_vehicle_step_us(fleets[(kind, sub, n)], seconds)
                samples.setdefault(key, []).append(wall_us)
                cpu.setdefault(key, []).append(cpu_us)
    medians = {k: round(statistics.median(v), 2) for k, v in samples.items()}
    cpu_medians = {k: round(statistics.median(v), 2) for k, v in cpu.items()}
    ratio = {
        f"n={n}": round(cpu_medians[f"{UAV} substeps=1 n={n}"] / cpu_medians[f"linear n={n}"], 1)
        for n in (1, 10, 100)
    }
    # Start-up with the trim cached, then 250 vehicles against the clock.
    start = wall_s()
    big = _fleet(UAV, 250)
    startup_s = wall_s() - start
    for _ in range(20):
        big.step()
    start, cpu0 = wall_s(), _cpu_s()
    for _ in range(200):
        big.step()
    wall_per_sim_s = (wall_s() - start) / (200 * big.dt_s)
    cpu_per_sim_s = (_cpu_s() - cpu0) / (200 * big.dt_s)
    # The same 250 as two hosts of 125 (two processes, one per core), at the same time.
    procs = [
        subprocess.Popen(
            [sys.executable, __file__, "--child-fleet", "125"],
            stdout=subprocess.PIPE,
            text=True,
        )
        for _ in range(2)
    ]
    halves = [json.loads(p.communicate(timeout=600)[0]) for p in procs]
    return {
        "load_average": list(os.getloadavg()),
        "rounds": rounds,
        "per_vehicle_cpu_us_by_fleet_size": _cache_curve(),
        "two_hosts_of_125": halves,
        "samples_us": {k: [round(x, 2) for x in v] for k, v in samples.items()},
        "median_us_per_vehicle_step": medians,
        "cpu_samples_us": {k: [round(x, 2) for x in v] for k, v in cpu.items()},
        "median_cpu_us_per_vehicle_step": cpu_medians,
        "jsbsim_over_linear_cpu": ratio,
        "inner_rate_hz": 100.0,
        "jsbsim_rate_hz": 100.0,
        "startup_s_250_vehicles": round(startup_s, 2),
        "startup_ms_per_vehicle": round(startup_s / 250 * 1e3, 1),
        "wall_s_per_simulated_s_250": round(wall_per_sim_s, 3),
        "cpu_s_per_simulated_s_250": round(cpu_per_sim_s, 3),
        "real_time_250_on_one_core": cpu_per_sim_s < 1.0,
    }


def _cache_curve() -> dict[str, float]:
    """CPU us per JSBSim run() alone, stepping 1..250 instances in turn (working-set effect)."""
    out = {}
    for n in (1, 10, 50, 250):
        fleet = _fleet(UAV, n)
        assert isinstance(fleet, JsbsimFleet)
        runs = [ac.fdm.run for ac in fleet._aircraft]
        reps = max(20, 5000 // n)
        cpu0 = _cpu_s()
        for _ in range(reps):
            for run in runs:
                run()
        out[f"n={n}"] = round((_cpu_s() - cpu0) / reps / n * 1e6, 2)
    return out


def _child_fleet(n: int) -> int:
    """One host of ``n`` JSBSim vehicles: wall and CPU per simulated second, as JSON."""
    fleet = _fleet(UAV, n)
    for _ in range(20):
        fleet.step()
    start, cpu0 = wall_s(), _cpu_s()
    for _ in range(300):
        fleet.step()
    sim = 300 * fleet.dt_s
    json.dump(
        {
            "n": n,
            "wall_s_per_simulated_s": round((wall_s() - start) / sim, 3),
            "cpu_s_per_simulated_s": round((_cpu_s() - cpu0) / sim, 3),
        },
        sys.stdout,
    )
    return 0


# -- isolated and hosts: one configuration per fresh process ------------------------------------


def _old_stepper(ac: jm.JsbsimAircraft) -> jm.Stepper:
    """The stepper as it was before :func:`sim_vehicle.dynamics.jsbsim_model._bind_steppers`."""
    setters, getters, run, substeps = ac._set, ac._get, ac._run, ac.substeps

    def step_norm(elevator: float, throttle: float, aileron: float, rudder: float) -> list[float]:
        setters[0](elevator)
        setters[1](throttle)
        setters[2](aileron)
        setters[3](rudder)
        for _ in range(substeps):
            run()
        return [g() for g in getters]

    return step_norm


def _child_cost(spec: str, seconds: float) -> int:
    """``KIND:N`` (linear, jsbsim, jsbsim-old) -> per-vehicle-step CPU and wall us, as JSON."""
    kind, n_text = spec.split(":")
    airframe = "linear" if kind == "linear" else UAV
    fleet = _fleet(airframe, int(n_text))
    if kind == "jsbsim-old":
        assert isinstance(fleet, JsbsimFleet)
        fleet._steppers = [_old_stepper(ac) for ac in fleet._aircraft]
    wall_us, cpu_us = _per_vehicle_step_us(fleet, seconds)
    json.dump({"wall_us": round(wall_us, 3), "cpu_us": round(cpu_us, 3)}, sys.stdout)
    return 0


def _spawn(args: list[str]) -> subprocess.Popen[str]:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")  # as the runner starts sim-vehicle
    return subprocess.Popen(
        [sys.executable, __file__, *args], stdout=subprocess.PIPE, text=True, env=env
    )


def _collect(proc: subprocess.Popen[str]) -> dict[str, Any]:
    out, _ = proc.communicate(timeout=900)
    if proc.returncode != 0:
        raise RuntimeError(f"benchmark child exited {proc.returncode}")
    result: dict[str, Any] = json.loads(out)
    return result


def isolated_section(rounds: int, seconds: float) -> dict[str, Any]:
    """Per-vehicle-step cost, one fresh process per sample, interleaved rounds, medians."""
    kinds = ("linear", "jsbsim", "jsbsim-old")
    load_before = list(os.getloadavg())
    cpu: dict[str, list[float]] = {}
    wall: dict[str, list[float]] = {}
    for _ in range(rounds):
        for n in (1, 10, 100):
            for kind in kinds:
                r = _collect(_spawn(["--child-cost", f"{kind}:{n}", "--seconds", str(seconds)]))
                cpu.setdefault(f"{kind} n={n}", []).append(r["cpu_us"])
                wall.setdefault(f"{kind} n={n}", []).append(r["wall_us"])
    med = {k: round(statistics.median(v), 2) for k, v in cpu.items()}
    return {
        "load_average_before": load_before,
        "load_average_after": list(os.getloadavg()),
        "rounds": rounds,
        "cpu_samples_us": cpu,
        "wall_samples_us": wall,
        "median_cpu_us_per_vehicle_step": med,
        "median_wall_us_per_vehicle_step": {
            k: round(statistics.median(v), 2) for k, v in wall.items()
        },
        "jsbsim_over_linear_cpu": {
            f"n={n}": round(med[f"jsbsim n={n}"] / med[f"linear n={n}"], 1) for n in (1, 10, 100)
        },
        "old_stepper_over_new_cpu": {
            f"n={n}": round(med[f"jsbsim-old n={n}"] / med[f"jsbsim n={n}"], 2)
            for n in (1, 10, 100)
        },
    }


def _child_host(spec: str, sim_seconds: float) -> int:
    """``KIND:N``: a VehicleHost over N vehicles with the default streams, stepped in 50 ms
    ticks, every frame taken; CPU and wall seconds per simulated second, as JSON."""
    from mavlayer.codec import MavlinkCodec
    from mavlayer.profile import VEHICLE_COMPID
    from sim_vehicle.cli import _airframe_params, _members
    from sim_vehicle.endpoint.host import VehicleHost
    from sim_vehicle.endpoint.param_protocol import params_for_config
    from sim_vehicle.endpoint.vehicle_endpoint import VehicleIdentity

    kind, n_text = spec.split(":")
    n = int(n_text)
    airframe = "linear" if kind == "linear" else UAV
    speed = PAPER_MPS if airframe == "linear" else CRUISE_MPS
    cfg = VehicleConfig(trim_speed_mps=speed)
    fleet = make_fleet(cfg, [InitialState(east_m=60.0 * i) for i in range(n)], airframe)
    params = [params_for_config(cfg, _airframe_params(m)) for m in _members(fleet)]
    host = VehicleHost(
        fleet,
        [VehicleIdentity(i + 1, 47.397742, 8.545594, 488.0) for i in range(n)],
        params=params,
        codecs=[MavlinkCodec(i + 1, VEHICLE_COMPID) for i in range(n)],
        speed_bounds_mps=fleet.speed_range_mps,
    )
    peer = ("127.0.0.1", 14550)
    for ep in host.endpoints:
        ep.add_peer(peer)
    frames = 0

    def tick(t_ms: int) -> None:
        nonlocal frames
        host.step_to_ms(t_ms)
        for ep in host.endpoints:
            frames += len(ep.take_outbox())

    for t_ms in range(50, 1001, 50):  # warm up: 1 s
        tick(t_ms)
    start, cpu0 = wall_s(), _cpu_s()
    end_ms = 1000 + round(sim_seconds * 1000.0)
    for t_ms in range(1050, end_ms + 1, 50):
        tick(t_ms)
    json.dump(
        {
            "n": n,
            "airframe": airframe,
            "wall_s_per_simulated_s": round((wall_s() - start) / sim_seconds, 3),
            "cpu_s_per_simulated_s": round((_cpu_s() - cpu0) / sim_seconds, 3),
            "frames_per_vehicle_per_s": round(frames / n / (sim_seconds + 1.0), 1),
        },
        sys.stdout,
    )
    return 0


def hosts_section(rounds: int, sim_seconds: float) -> dict[str, Any]:
    """The vehicle side of one sim-vehicle (endpoints included) for 250 UAVs, interleaved."""
    load_before = list(os.getloadavg())
    samples: dict[str, list[dict[str, Any]]] = {}
    args = ["--sim-seconds", str(sim_seconds)]
    for _ in range(rounds):
        samples.setdefault("linear, one host of 250", []).append(
            _collect(_spawn(["--child-host", "linear:250", *args]))
        )
        samples.setdefault("jsbsim, one host of 250", []).append(
            _collect(_spawn(["--child-host", "jsbsim:250", *args]))
        )
        pair = [_spawn(["--child-host", "jsbsim:125", *args]) for _ in range(2)]
        halves = [_collect(p) for p in pair]
        samples.setdefault("jsbsim, two hosts of 125 at once", []).append(
            {
                "n": 250,
                "cpu_s_per_simulated_s": max(h["cpu_s_per_simulated_s"] for h in halves),
                "wall_s_per_simulated_s": max(h["wall_s_per_simulated_s"] for h in halves),
                "frames_per_vehicle_per_s": halves[0]["frames_per_vehicle_per_s"],
            }
        )
    medians = {
        k: {
            m: round(statistics.median(r[m] for r in v), 3)
            for m in ("cpu_s_per_simulated_s", "wall_s_per_simulated_s")
        }
        for k, v in samples.items()
    }
    return {
        "load_average_before": load_before,
        "load_average_after": list(os.getloadavg()),
        "rounds": rounds,
        "simulated_s_per_sample": sim_seconds,
        "samples": samples,
        "medians": medians,
        "note": "two hosts: the slower of the pair; real time needs cpu <= 1 per host and core",
    }


# -- faults -------------------------------------------------------------------------------------


def _fault_run(
    airframe: str, adaptive: bool, actuator: int, stuck_deg: float, track: bool, seconds: float
) -> dict[str, Any]:
    fleet = _fleet(airframe, 1, adaptive=adaptive)
    speed = PAPER_MPS if airframe == "linear" else CRUISE_MPS
    if actuator == 0 and airframe != "linear":
        stuck_rad = jm.trim(MODEL, CRUISE_MPS, HOME_M).elevator_rad + math.radians(stuck_deg)
    else:
        stuck_rad = math.radians(stuck_deg)
    n = int(seconds / fleet.dt_s)
    series = {k: np.full(n, np.nan) for k in ("t", "bank", "beta", "rudder", "heading", "east")}
    departed_at = crashed_at = None
    k = 0
    for k in range(n):
        if k == int(1.0 / fleet.dt_s):
            fleet.inject_fault(0, actuator, stuck_rad)
        if track and k % 5 == 0:
            psi_ref = -math.atan(float(fleet.east_m[0]) / 50.0)
            err = math.remainder(psi_ref - float(fleet.heading_rad[0]), 2 * math.pi)
            fleet.command_velocity(0, speed, max(min(0.5 * err, 0.5), -0.5))
        fleet.step()
        series["t"][k] = fleet.time_s
        series["bank"][k] = fleet.bank_rad[0]
        series["beta"][k] = fleet.state[0, 4]
        series["rudder"][k] = fleet.actuator_rad[0, 3]
        series["heading"][k] = fleet.heading_rad[0]
        series["east"][k] = fleet.east_m[0]
        if departed_at is None and fleet.departed[0]:
            departed_at = round(fleet.time_s, 2)
        if fleet.crashed[0]:
            crashed_at = round(fleet.time_s, 2)
            break
    m = k + 1
    bank = series["bank"][:m]
    heading = np.unwrap(series["heading"][:m])
    return {
        "airframe": airframe,
        "mode": "track" if track else "inner",
        "adaptive": adaptive,
        "actuator": ACTUATORS[actuator],
        "stuck_deg": stuck_deg,
        "stuck_meaning": "from trim" if actuator == 0 and airframe != "linear" else "absolute",
        "rms_bank_deg": round(math.degrees(float(np.sqrt(np.mean(bank**2)))), 2),
        "final_bank_deg": round(math.degrees(float(bank[-1])), 2),
        "heading_drift_deg": round(math.degrees(float(heading[-1] - heading[0]))),
        "max_sideslip_deg": round(math.degrees(float(np.nanmax(np.abs(series["beta"][:m])))), 1),
        "max_cross_track_m": round(float(np.nanmax(np.abs(series["east"][:m]))), 1),
        "final_cross_track_m": round(float(series["east"][m - 1]), 1),
        "departed_at_s": departed_at,
        "crashed_at_s": crashed_at,
        "_series": {key: v[:m] for key, v in series.items()},
    }


FAULTS = (
    (2, 5.0),
    (2, 10.0),
    (2, 20.0),
    (2, 30.0),
    (2, 40.0),
    (3, 5.0),
    (3, 13.0),
    (3, 25.0),
    (0, 2.0),
    (0, -2.0),
)


def faults_section(seconds: float) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The survey (without series) and every run (with series, for the figures)."""
    runs = []
    for airframe in ("linear", UAV):
        for track in (False, True):
            for actuator, deg in FAULTS:
                for adaptive in (True, False):
                    runs.append(_fault_run(airframe, adaptive, actuator, deg, track, seconds))
    table = [{k: v for k, v in r.items() if k != "_series"} for r in runs]
    return {"seconds": seconds, "fault_at_s": 1.0, "cases": table}, runs


# -- figures ------------------------------------------------------------------------------------


def figures(runs: list[dict[str, Any]]) -> None:
    """The 20 deg aileron on both airframes, and the survey's RMS bank."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pick = {
        (r["airframe"], r["adaptive"]): r
        for r in runs
        if r["mode"] == "track" and r["actuator"] == "aileron" and r["stuck_deg"] == 20.0
    }
    fig, axes = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    styles = {
        ("linear", True): ("C0", "-", "linear, MRAC"),
        ("linear", False): ("C0", ":", "linear, fixed gain"),
        (UAV, True): ("C3", "-", "small-uav (JSBSim), MRAC"),
        (UAV, False): ("C3", ":", "small-uav (JSBSim), fixed gain"),
    }
    for key, (color, ls, label) in styles.items():
        s = pick[key]["_series"]
        axes[0].plot(s["t"], np.degrees(s["bank"]), color=color, ls=ls, label=label)
        axes[1].plot(s["t"], np.degrees(s["beta"]), color=color, ls=ls)
        axes[2].plot(s["t"], np.degrees(s["rudder"]), color=color, ls=ls)
        axes[3].plot(s["t"], s["east"], color=color, ls=ls)
    axes[0].set_ylabel("bank, deg")
    axes[0].set_ylim(-60, 90)
    axes[0].annotate(
        "linear fixed gain departs at 1.3 s (the linear airframe freezes it)",
        (2.0, 80.0),
        (8.0, 60.0),
        fontsize=8,
        arrowprops={"arrowstyle": "->"},
    )
    axes[1].set_ylabel("sideslip, deg")
    axes[2].set_ylabel("rudder, deg")
    axes[3].set_ylabel("cross-track, m")
    axes[3].set_xlabel("time, s (aileron stuck at 20 deg from 1 s; track hold at 20 Hz)")
    axes[0].legend(loc="upper right", fontsize=8)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle("Aileron stuck at 20 deg: the paper's linear airframe vs JSBSim small-uav")
    fig.tight_layout()
    FIG_AILERON.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(FIG_AILERON, dpi=110)
    plt.close(fig)

    labels = [f"{ACTUATORS[i][:3]} {deg:g}" for i, deg in FAULTS]
    x = np.arange(len(FAULTS))
    fig, axes = plt.subplots(2, 2, figsize=(13, 7), sharex=True)
    panels = (
        (
            "linear",
            "inner",
            "rms_bank_deg",
            "RMS bank, deg",
            "linear (paper), 10 m/s: wings-level hold",
        ),
        ("linear", "track", "max_cross_track_m", "max cross-track, m", "linear: track hold"),
        (
            UAV,
            "inner",
            "rms_bank_deg",
            "RMS bank, deg",
            "small-uav (JSBSim), 25 m/s: wings-level hold",
        ),
        (UAV, "track", "max_cross_track_m", "max cross-track, m", "small-uav: track hold"),
    )
    for ax, (airframe, mode, metric, ylabel, title) in zip(axes.flat, panels, strict=True):
        for off, adaptive, color, name in (
            (-0.2, True, "C2", "MRAC"),
            (0.2, False, "C7", "fixed gain"),
        ):
            vals, lost = [], []
            for actuator, deg in FAULTS:
                r = next(
                    c
                    for c in runs
                    if c["airframe"] == airframe
                    and c["mode"] == mode
                    and c["adaptive"] == adaptive
                    and c["actuator"] == ACTUATORS[actuator]
                    and c["stuck_deg"] == deg
                )
                vals.append(max(r[metric], 0.01))
                lost.append(r["departed_at_s"] is not None)
            bars = ax.bar(x + off, vals, width=0.4, color=color, label=name)
            for bar, gone in zip(bars, lost, strict=True):
                if gone:
                    bar.set_hatch("//")
        ax.set_yscale("log")
        ax.set_ylabel(ylabel)
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3, axis="y")
    axes[0, 0].legend(fontsize=8)
    for ax in axes[1]:
        ax.set_xticks(x, labels, rotation=30)
    fig.suptitle(
        "Stuck-actuator survey, 60 s, fault at 1 s (hatched: departed; on JSBSim all of those "
        "crashed; small-uav elevator in deg from trim)",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(FIG_SURVEY, dpi=110)
    plt.close(fig)


# -- main ---------------------------------------------------------------------------------------


def _print(result: dict[str, Any]) -> None:
    out = sys.stdout
    if "trim" in result:
        t = result["trim"]
        out.write(
            f"small-uav trims at {t['lowest_mps']:g}..{t['highest_mps']:g} m/s ({HOME_M} m)\n"
        )
        out.write("speed  alpha  throttle  elevator\n")
        for r in t["rows"]:
            if r["trimmed"] and r["speed_mps"] % 5 == 0:
                out.write(
                    f"{r['speed_mps']:5.0f} {r['alpha_deg']:6.2f} {r['throttle']:9.3f}"
                    f" {r['elevator_deg']:9.2f}\n"
                )
    if "matrices" in result:
        m = result["matrices"]
        for name in ("paper", MODEL):
            out.write(f"\n{name}: A\n")
            for row in m[name]["A"]:
                out.write("  " + " ".join(f"{v:9.3f}" for v in row) + "\n")
            out.write(f"{name}: B\n")
            for row in m[name]["B"]:
                out.write("  " + " ".join(f"{v:9.3f}" for v in row) + "\n")
        out.write(f"dropped longitudinal-lateral coupling: {m['dropped_coupling']}\n")
    if "isolated" in result:
        c = result["isolated"]
        load = ", ".join(f"{v:.1f}" for v in c["load_average_before"])
        out.write(f"\nisolated: CPU us per vehicle-step (median of {c['rounds']}; load {load})\n")
        for k, v in c["median_cpu_us_per_vehicle_step"].items():
            out.write(f"  {k:<24}{v:>9.2f}\n")
        out.write(f"  JSBSim / linear: {c['jsbsim_over_linear_cpu']}\n")
        out.write(f"  old stepper / new: {c['old_stepper_over_new_cpu']}\n")
    if "hosts" in result:
        h = result["hosts"]
        load = ", ".join(f"{v:.1f}" for v in h["load_average_before"])
        out.write(
            f"\nhosts with endpoints, per simulated s (median of {h['rounds']}; load {load})\n"
        )
        for k, v in h["medians"].items():
            out.write(
                f"  {k:<36} CPU {v['cpu_s_per_simulated_s']:6.3f} s"
                f"  wall {v['wall_s_per_simulated_s']:6.3f} s\n"
            )
    if "cost" in result:
        c = result["cost"]
        load = ", ".join(f"{v:.1f}" for v in c["load_average"])
        out.write(f"\ncost per vehicle-step, us (median of {c['rounds']}; load {load})\n")
        out.write(f"  {'case':<36}{'wall':>9}{'CPU':>9}\n")
        for k, v in c["median_us_per_vehicle_step"].items():
            out.write(f"  {k:<36}{v:>9.2f}{c['median_cpu_us_per_vehicle_step'][k]:>9.2f}\n")
        out.write(f"JSBSim / linear (CPU): {c['jsbsim_over_linear_cpu']}\n")
        out.write(
            "JSBSim run() alone, CPU us by instances stepped: "
            f"{c['per_vehicle_cpu_us_by_fleet_size']}\n"
        )
        out.write(f"two hosts of 125 at once: {c['two_hosts_of_125']}\n")
        out.write(
            f"250 JSBSim vehicles: start-up {c['startup_s_250_vehicles']} s, "
            f"{c['wall_s_per_simulated_s_250']} s wall and {c['cpu_s_per_simulated_s_250']} s CPU "
            "per simulated s\n"
        )
    if "faults" in result:
        out.write(
            "\nairframe          mode   fault          ctrl      rms bank  final  drift  "
            "max beta  max xtrack  departed  crashed\n"
        )
        for r in result["faults"]["cases"]:
            dep = "-" if r["departed_at_s"] is None else f"{r['departed_at_s']:.2f}"
            crash = "-" if r["crashed_at_s"] is None else f"{r['crashed_at_s']:.2f}"
            out.write(
                f"{r['airframe']:<18}{r['mode']:<7}{r['actuator']:<9}{r['stuck_deg']:>5.0f}  "
                f"{'MRAC' if r['adaptive'] else 'fixed':<8}{r['rms_bank_deg']:>9.2f}"
                f"{r['final_bank_deg']:>7.1f}{r['heading_drift_deg']:>7}{r['max_sideslip_deg']:>10.1f}"
                f"{r['max_cross_track_m']:>12.1f}  {dep:<9} {crash}\n"
            )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--only", default="trim,matrices,cost,faults", help="sections")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved cost rounds")
    parser.add_argument("--seconds", type=float, default=1.0, help="wall time per cost sample")
    parser.add_argument("--fault-seconds", type=float, default=60.0, help="length of a fault run")
    parser.add_argument("--no-figures", action="store_true")
    parser.add_argument("--sim-seconds", type=float, default=5.0, help="hosts: simulated s")
    parser.add_argument("--child-fleet", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--child-cost", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--child-host", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child_fleet:
        return _child_fleet(args.child_fleet)
    if args.child_cost:
        return _child_cost(args.child_cost, args.seconds)
    if args.child_host:
        return _child_host(args.child_host, args.sim_seconds)
    only = set(args.only.split(","))
    result: dict[str, Any] = {}
    if RESULTS.exists():
        result = json.loads(RESULTS.read_text())
    if "trim" in only:
        result["trim"] = trim_section()
    if "matrices" in only:
        result["matrices"] = matrices_section()
    if "cost" in only:
        result["cost"] = cost_section(args.rounds, args.seconds)
    if "isolated" in only:
        result["isolated"] = isolated_section(args.rounds, args.seconds)
    if "hosts" in only:
        result["hosts"] = hosts_section(args.rounds, args.sim_seconds)
    if "faults" in only:
        result["faults"], runs = faults_section(args.fault_seconds)
        if not args.no_figures:
            figures(runs)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=1) + "\n")
    _print({k: v for k, v in result.items() if k in only})
    sys.stdout.write(f"\nwrote {RESULTS}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
