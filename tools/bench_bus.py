"""Benchmark of the zenoh bus: cross-process latency and the publisher's CPU cost.

Two processes on loopback: this one publishes a synthetic fleet through
:class:`mavform.bus.FleetBus` at 10 Hz (states of every vehicle + the
formation, as the manager does); a child subscribes and records, for each
sample, the wall time it arrived minus the send time carried in the payload
(both read from ``time.monotonic`` via :mod:`mavform.clock`, same machine).
The publisher's CPU cost is its process CPU time spent inside the publish
calls per second of run. Writes ``tools/results/bench_bus.json`` and prints a
table.

    python tools/bench_bus.py [--seconds 5] [--vehicles 3 100]
"""

from __future__ import annotations

import argparse
import json
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

from mavform.bus import BusConfig, FleetBus, connecting, open_session, query_json
from mavform.bus_schema import (
    FollowerFormation,
    FormationMsg,
    LinkHealth,
    MracStatus,
    VehicleStateMsg,
)
from mavform.clock import wall_s, wall_sleep_s

RESULTS = Path(__file__).resolve().parent / "results" / "bench_bus.json"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def subscriber(port: int, fleet: str, seconds: float) -> None:
    """Child: subscribe, print one JSON line of latencies (seconds) at the end."""
    session = open_session(connecting([f"tcp/127.0.0.1:{port}"]))
    lat: list[float] = []

    def on_sample(sample) -> None:  # type: ignore[no-untyped-def]
        obj = json.loads(sample.payload.to_bytes())
        lat.append(wall_s() - obj["sent_wall_s"])

    sub = session.declare_subscriber(f"mavform/{fleet}/**", on_sample)
    query_json(session, f"mavform/{fleet}/config", timeout_s=10.0)  # declarations are through
    print("ready", flush=True)
    wall_sleep_s(seconds + 2.0)
    sub.undeclare()
    session.close()
    print(json.dumps(lat), flush=True)


def run(n_vehicles: int, seconds: float, rate_hz: float = 10.0) -> dict:
    """One measurement with ``n_vehicles`` at ``rate_hz`` for ``seconds``."""
    port, fleet = _free_port(), f"bench{n_vehicles}"
    bus = FleetBus(fleet, BusConfig(listen=(f"tcp/127.0.0.1:{port}",)))
    bus.serve_config(lambda: {"bench": True})
    child = subprocess.Popen(
        [sys.executable, __file__, "--child", str(port), fleet, str(seconds)],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert child.stdout is not None
        assert child.stdout.readline().strip() == "ready"
        ticks = int(seconds * rate_hz)
        cpu_s = 0.0
        start = wall_s()
        for k in range(ticks):
            t_s = k / rate_hz
            states = [
                VehicleStateMsg(
                    s,
                    t_s,
                    1.0,
                    2.0,
                    -100.0,
                    47.0,
                    8.0,
                    500.0,
                    10.0,
                    0.1,
                    0.0,
                    "OFFBOARD",
                    True,
                    LinkHealth(True, 0.01, k),
                    MracStatus(True, 0.2),
                ).to_dict()
                for s in range(1, n_vehicles + 1)
            ]
            form = FormationMsg(
                t_s,
                1,
                tuple(
                    FollowerFormation(s, 1, -50.0, 50.0, 0.1, 0.1, 10.0, 0.0, 10.0, 0.0)
                    for s in range(2, n_vehicles + 1)
                ),
            ).to_dict()
            c0 = time.process_time()
            now = wall_s()
            for s, st in enumerate(states, start=1):
                st["sent_wall_s"] = now
                bus.publish_state(s, st)
            form["sent_wall_s"] = now
            bus.publish_formation(form)
            cpu_s += time.process_time() - c0
            wall_sleep_s(start + (k + 1) / rate_hz - wall_s())
        elapsed = wall_s() - start
        out, _ = child.communicate(timeout=seconds + 30.0)
        lat = sorted(json.loads(out.strip().splitlines()[-1]))
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        bus.close()
    sent = ticks * (n_vehicles + 1)
    return {
        "vehicles": n_vehicles,
        "rate_hz": rate_hz,
        "messages_sent": sent,
        "messages_received": len(lat),
        "latency_median_ms": 1e3 * statistics.median(lat) if lat else None,
        "latency_p99_ms": 1e3 * lat[min(len(lat) - 1, int(0.99 * len(lat)))] if lat else None,
        "publish_cpu_ms_per_s": 1e3 * cpu_s / elapsed,
        "publish_cpu_percent": 100.0 * cpu_s / elapsed,
        "publish_us_per_message": 1e6 * cpu_s / sent,
    }


def main() -> int:
    """Run the benchmark; write JSON and print a table."""
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        subscriber(int(sys.argv[2]), sys.argv[3], float(sys.argv[4]))
        return 0
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--vehicles", type=int, nargs="+", default=[3, 100])
    args = ap.parse_args()
    rows = [run(n, args.seconds) for n in args.vehicles]
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(
        json.dumps({"bench": "bus", "seconds": args.seconds, "runs": rows}, indent=2)
    )
    print(
        f"{'vehicles':>8} {'sent':>6} {'recv':>6} {'median_ms':>9} {'p99_ms':>7} "
        f"{'cpu_ms/s':>8} {'us/msg':>7}"
    )
    for r in rows:
        print(
            f"{r['vehicles']:>8} {r['messages_sent']:>6} {r['messages_received']:>6} "
            f"{r['latency_median_ms']:>9.3f} {r['latency_p99_ms']:>7.3f} "
            f"{r['publish_cpu_ms_per_s']:>8.2f} {r['publish_us_per_message']:>7.1f}"
        )
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
