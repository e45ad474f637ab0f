"""Benchmark: the receive path per lockstep tick (the manager's or a vehicle host's), this
tree against a baseline tree.

What the manager does with a tick's telemetry at N UAVs, without sockets: each
vehicle's datagram (ATTITUDE, GLOBAL_POSITION_INT and the lockstep "done", as a
host sends them over its channel) through that vehicle's ``VehicleSession``
(``FieldDecoder`` and the session's handlers, a frame sink standing in for the
tlog), then the positions resolved and every state read, as the manager's tick
reads them. ``--side vehicle``: the other way, a vehicle host of N (``VehicleHost``
with its real fleet, every vehicle armed in OFFBOARD) taking each vehicle's datagram
of a tick from the manager (its SET_POSITION_TARGET_LOCAL_NED and the step request
SYSTEM_TIME) through ``handle_datagram``, without stepping. Each configuration
runs as a process of its own (``--baseline DIR``: ``PYTHONPATH=DIR``), interleaved
A B A B, each process timing ``--ticks`` ticks per round over ``--rounds`` rounds
and reporting its median; the figures quoted are the medians of the processes.

Writes tools/results/bench_receive.json (``--out`` names another file) and
prints a table.

Usage: python tools/bench_receive.py [--side manager|vehicle] [--vehicles 250] [--pairs 5]
       [--baseline DIR] [--ticks 10] [--rounds 6] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Any

RESULTS_DIR = Path(__file__).resolve().parent / "results"


def measure(n: int, ticks: int, rounds: int) -> dict[str, Any]:
    """Median ms per tick of receiving ``n`` vehicles' telemetry and reading their states."""
    from pymavlink.dialects.v20 import common as mavlink2

    from mavform.link import messages
    from mavform.link.local_frame import ScenarioFrame
    from mavform.link.session import SessionConfig, VehicleSession
    from mavlayer.clock import wall_s
    from mavlayer.codec import MavlinkCodec
    from mavlayer.geodesy import Home

    home = Home(47.397742, 8.545594, 488.0)
    frame = ScenarioFrame(home)
    logged: list[bytes] = []

    def sink(_t: float, f: bytes) -> None:
        logged.append(f)

    sessions = [
        VehicleSession(SessionConfig(i + 1, home), lambda _d: True, frame_sink=sink, frame=frame)
        for i in range(n)
    ]
    codecs = [MavlinkCodec(i + 1, 1) for i in range(n)]

    def datagram(i: int, k: int) -> bytes:
        c = codecs[i]
        t_ms = k * 50
        att = (t_ms, 0.1, 0.02, 1.3, 0.001, 0.002, 0.05)
        pos = (t_ms, 473977420 + i * 1000 + k, 85455940 + i * 500, 588000, 100000, 1000, 1200)
        return (
            c.encode_fields(mavlink2.MAVLink_attitude_message, att)
            + c.encode_fields(mavlink2.MAVLink_global_position_int_message, (*pos, 0, 8000))
            + c.encode_fields(mavlink2.MAVLink_system_time_message, (0, t_ms))
        )

    data = [[datagram(i, k) for i in range(n)] for k in range(ticks)]
    per_round: list[float] = []
    states = 0
    for _ in range(rounds):
        t0 = wall_s()
        for k in range(ticks):
            for session, d in zip(sessions, data[k], strict=True):
                session.receive_datagram(d, k * 0.05)
            messages.resolve_positions(s.telemetry for s in sessions)
            states = sum(1 for s in sessions if s.state is not None)
        per_round.append((wall_s() - t0) / ticks * 1e3)
        logged.clear()
    return {"ms_per_tick": statistics.median(per_round), "rounds_ms": per_round, "states": states}


def measure_vehicle(n: int, ticks: int, rounds: int) -> dict[str, Any]:
    """Median ms per tick of a host of ``n`` vehicles taking the manager's datagrams."""
    from pymavlink.dialects.v20 import common as mavlink2

    from mavlayer.clock import wall_s
    from mavlayer.codec import MavlinkCodec
    from mavlayer.profile import VELOCITY_YAWRATE_MASK
    from sim_vehicle.dynamics.fleet import Fleet, InitialState, VehicleConfig
    from sim_vehicle.endpoint.host import VehicleHost
    from sim_vehicle.endpoint.param_protocol import params_for_config
    from sim_vehicle.endpoint.vehicle_endpoint import FlightMode, VehicleIdentity

    config = VehicleConfig()
    fleet = Fleet(config, [InitialState(east_m=100.0 * i) for i in range(n)])
    idents = [VehicleIdentity(i + 1, 47.0, 8.0, 400.0) for i in range(n)]
    host = VehicleHost(fleet, idents, params=[params_for_config(config) for _ in range(n)])
    for ep in host.endpoints:
        ep.mode, ep.armed = FlightMode.OFFBOARD, True
    gcs = [MavlinkCodec(255, 190) for _ in range(n)]
    body = mavlink2.MAV_FRAME_BODY_NED

    def datagram(i: int, k: int) -> bytes:
        c, t_ms = gcs[i], k * 50
        place: tuple[Any, ...] = (t_ms, i + 1, 1, body, VELOCITY_YAWRATE_MASK, 0.0, 0.0, 0.0)
        setpoint = (*place, 12.0 + 0.01 * k, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.002 * i)
        return c.encode_fields(
            mavlink2.MAVLink_set_position_target_local_ned_message, setpoint
        ) + c.encode_fields(mavlink2.MAVLink_system_time_message, (0, t_ms + 50))

    data = [[datagram(i, k) for i in range(n)] for k in range(ticks)]
    addr = ("127.0.0.1", 14550)
    per_round: list[float] = []
    for _ in range(rounds):
        t0 = wall_s()
        for k in range(ticks):
            for i, d in enumerate(data[k]):
                host.handle_datagram(d, addr, i)
        per_round.append((wall_s() - t0) / ticks * 1e3)
    accepted = sum(ep.counters.setpoints_accepted for ep in host.endpoints)
    return {"ms_per_tick": statistics.median(per_round), "rounds_ms": per_round, "states": accepted}


def _child(args: argparse.Namespace) -> int:
    measure_side = measure_vehicle if args.side == "vehicle" else measure
    print(json.dumps(measure_side(args.vehicles, args.ticks, args.rounds)))
    return 0


def _run(tree: Path | None, args: argparse.Namespace) -> dict[str, Any]:
    env = dict(os.environ)
    env["PYTHONPATH"] = (
        str(tree) if tree is not None else str(Path(__file__).resolve().parent.parent)
    )
    argv = [sys.executable, str(Path(__file__).resolve()), "--child"]
    argv += ["--vehicles", str(args.vehicles), "--ticks", str(args.ticks)]
    argv += ["--rounds", str(args.rounds), "--side", args.side]
    out = subprocess.run(argv, env=env, capture_output=True, text=True, check=True, timeout=300)
    result: dict[str, Any] = json.loads(out.stdout)
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--side", choices=("manager", "vehicle"), default="manager")
    parser.add_argument("--vehicles", type=int, default=250)
    parser.add_argument("--pairs", type=int, default=5)
    parser.add_argument("--ticks", type=int, default=10)
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--baseline", type=Path, default=None)
    parser.add_argument("--out", type=Path, default=RESULTS_DIR / "bench_receive.json")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if not 1 <= args.vehicles <= 250 or args.pairs < 1 or args.ticks < 1 or args.rounds < 1:
        parser.error("--vehicles 1..250, --pairs, --ticks and --rounds at least 1")
    if args.child:
        return _child(args)
    configs: dict[str, Path | None] = {"this": None}
    if args.baseline is not None:
        configs["baseline"] = args.baseline
    load = [os.getloadavg()[0]]
    runs: dict[str, list[dict[str, Any]]] = {label: [] for label in configs}
    for _ in range(args.pairs):
        for label, tree in configs.items():
            runs[label].append(_run(tree, args))
    load.append(os.getloadavg()[0])
    summary = {
        label: {
            "ms_per_tick": statistics.median(r["ms_per_tick"] for r in rs),
            "processes_ms": [r["ms_per_tick"] for r in rs],
        }
        for label, rs in runs.items()
    }
    report = {
        "tool": "tools/bench_receive.py",
        "side": args.side,
        "vehicles": args.vehicles,
        "pairs": args.pairs,
        "ticks": args.ticks,
        "rounds": args.rounds,
        "baseline": str(args.baseline) if args.baseline is not None else None,
        "load_avg_1min_before_after": load,
        "summary": summary,
        "runs": runs,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    head = f"{args.side} side, {args.vehicles} UAVs, {args.pairs} interleaved processes each"
    print(f"{head}, load {load[0]:.1f} -> {load[1]:.1f}")
    print(f"{'config':<10} {'median ms/tick':>14}  each process's ms/tick")
    for label, s in summary.items():
        spread = " ".join(f"{x:.2f}" for x in s["processes_ms"])
        print(f"{label:<10} {s['ms_per_tick']:>14.2f}  {spread}")
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
