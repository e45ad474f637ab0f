"""A synthetic manager for the bus tests: publishes a fleet, serves queries, answers commands.

Run as a separate process::

    python bus_publisher.py --fleet F --vehicles 3 --ticks 50 [--realtime]
        [--key-hex HEX] [--forever]

Listens on ``tcp/127.0.0.1:0``; prints ``ready <endpoint>`` (the port it got)
once its session listens, ``publishing`` once told ``go`` on
stdin (the test's subscriber is then in place), one JSON line
``{"command": ...}`` per command polled, ``done`` after the last tick; then
keeps serving until stdin closes or SIGINT/SIGTERM (``--forever`` publishes
without waiting for ``go`` and without a tick limit).
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading

from bus_support import listen_port0

from mavform.supervision.bus import BusConfig, FleetBus
from mavform.supervision.commands import CommandKind, CommandResult
from mavform.supervision.schema import (
    EventMsg,
    FollowerFormation,
    FormationMsg,
    LinkHealth,
    MracStatus,
    VehicleStateMsg,
)
from mavlayer.clock import wall_s, wall_sleep_s


def state(sysid: int, t_s: float, fault: bool) -> dict:
    psi = 0.01 * t_s
    return VehicleStateMsg(
        sysid=sysid,
        t_s=t_s,
        north_m=10.0 * t_s * math.cos(psi) - 100.0 * (sysid - 1),
        east_m=10.0 * t_s * math.sin(psi),
        down_m=-100.0,
        lat_deg=47.0,
        lon_deg=8.0,
        alt_m=500.0,
        speed_mps=10.0,
        heading_rad=psi,
        bank_rad=0.05,
        mode="OFFBOARD",
        armed=True,
        link=LinkHealth(ok=True, last_rx_age_s=0.01, rx_messages=int(t_s * 50)),
        mrac=MracStatus(enabled=True, gain_norm=0.1),
        role="leader" if sysid == 1 else "follower",
        faults=("aileron",) if fault else (),
    ).to_dict()


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--fleet", required=True)
    ap.add_argument("--vehicles", type=int, default=3)
    ap.add_argument("--ticks", type=int, default=50)
    ap.add_argument("--rate-hz", type=float, default=10.0)
    ap.add_argument("--realtime", action="store_true")
    ap.add_argument("--key-hex", default=None)
    ap.add_argument("--forever", action="store_true")
    args = ap.parse_args()
    key = bytes.fromhex(args.key_hex) if args.key_hex else None
    with listen_port0() as (session, endpoint):
        bus = FleetBus(
            args.fleet, BusConfig(command_key=key, lossless=not args.realtime), session=session
        )
        return _serve(args, bus, endpoint)


def _serve(args: argparse.Namespace, bus: FleetBus, endpoint: str) -> int:
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    slots = {s: (-100.0 * (s - 1), -100.0 * (s - 1)) for s in range(2, args.vehicles + 1)}
    bus.serve_config(lambda: {"scenario": {"name": args.fleet}, "vehicles": args.vehicles})
    t_box = [0.0]
    bus.serve_metrics(lambda: {"t_s": t_box[0], "followers": {str(s): {} for s in slots}})
    print(f"ready {endpoint}", flush=True)
    go = threading.Event()
    if args.forever:
        go.set()

    def read_stdin() -> None:
        for line in sys.stdin:
            if line.strip() == "go":
                go.set()
        stop.set()

    threading.Thread(target=read_stdin, daemon=True).start()
    deadline = wall_s() + 20.0
    while not go.is_set() and wall_s() < deadline and not stop.is_set():
        wall_sleep_s(0.01)
    print("publishing", flush=True)
    dt_s = 1.0 / args.rate_hz
    start = wall_s()
    k = 0
    while not stop.is_set():
        for cmd in bus.poll_commands():
            print(json.dumps({"command": {**cmd.body(), "authenticated": cmd.authenticated}}))
            sys.stdout.flush()
            if cmd.kind is CommandKind.SET_SLOT and cmd.sysid in slots:
                slots[cmd.sysid] = (cmd.forward_m, cmd.lateral_m)
                bus.publish_event(EventMsg(t_box[0], "slot_changed", cmd.sysid).to_dict())
                bus.answer(cmd, CommandResult(cmd.command_id, "done", "slot changed"))
            else:
                bus.answer(cmd, CommandResult(cmd.command_id, "failed", "not supported"))
        if k < args.ticks or args.forever:
            t_s = round(k * dt_s, 6)
            t_box[0] = t_s
            for s in range(1, args.vehicles + 1):
                bus.publish_state(s, state(s, t_s, fault=(s == 3 and t_s >= 1.0)))
            followers = tuple(
                FollowerFormation(
                    s,
                    1,
                    *slots[s],
                    0.5,
                    -0.2,
                    10.0,
                    0.0,
                    10.0,
                    0.0,
                    s == 2 and t_s > 0.5,
                    ("uav-3",) if s == 2 and t_s > 0.5 else (),
                )
                for s in slots
            )
            bus.publish_formation(FormationMsg(t_s, 1, followers).to_dict())
            if k % 20 == 5:  # repeated so that a late watcher sees one too
                bus.publish_event(EventMsg(t_s, "fault_injected", 3, "aileron stuck").to_dict())
            k += 1
            if k == args.ticks and not args.forever:
                print("done", flush=True)
            if args.realtime or args.forever:
                wall_sleep_s(start + k * dt_s - wall_s())
        else:
            wall_sleep_s(0.01)
    bus.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
