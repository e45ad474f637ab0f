"""Benchmark of the zenoh bus: cross-process latency and the publisher's CPU cost.

Two processes on loopback: this one publishes a synthetic fleet through
:class:`mavform.supervision.bus.FleetBus` at 10 Hz (states of every vehicle + the
formation, as the manager does); a child subscribes and records, for each
sample, the wall time it arrived minus the send time carried in the payload
(both read from ``time.monotonic`` via :mod:`mavlayer.clock`, same machine).
The publisher's CPU cost is its process CPU time spent inside the publish
calls per second of run.

``--scenario NAME`` also flies that scenario in real time through the real
manager (:func:`mavform.running.runner.run_scenario` with a :class:`FleetBus`): each
payload is stamped just before it is put, and the manager's CPU time inside
:meth:`mavform.supervision.supervisor.Supervisor.publish` and ``publish_next``
(building the payloads and putting them; a big fleet's period is spread over
its ticks) is summed. Writes ``tools/results/bench_bus.json`` and prints a
table.

    python tools/bench_bus.py [--seconds 5] [--vehicles 3 100] [--scenario paper-s1]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from mavform.supervision.bus import (
    BusConfig,
    FleetBus,
    connecting,
    open_listening_session,
    open_session,
    query_json,
)
from mavform.supervision.schema import (
    FollowerFormation,
    FormationMsg,
    LinkHealth,
    MracStatus,
    VehicleStateMsg,
)
from mavlayer.clock import wall_s, wall_sleep_s

RESULTS = Path(__file__).resolve().parent / "results" / "bench_bus.json"
SCENARIO_FLEET = "benchrun"


"""Lets a session read its own admin space, where the port it got for port 0 is."""


def subscriber(endpoint: str, fleet: str, seconds: float) -> None:
    """Child: subscribe, print one JSON line of latencies (seconds) at the end."""
    session = open_session(connecting([endpoint]))
    lat: list[float] = []

    def on_sample(sample) -> None:  # type: ignore[no-untyped-def]
        obj = json.loads(sample.payload.to_bytes())
        if "sent_wall_s" in obj:  # events carry no stamp
            lat.append(wall_s() - obj["sent_wall_s"])

    sub = session.declare_subscriber(f"mavform/{fleet}/**", on_sample)
    query_json(session, f"mavform/{fleet}/config", timeout_s=10.0)  # declarations are through
    print("ready", flush=True)
    wall_sleep_s(seconds + (12.0 if fleet == SCENARIO_FLEET else 2.0))
    sub.undeclare()
    session.close()
    print(json.dumps(lat), flush=True)


def run(n_vehicles: int, seconds: float, rate_hz: float = 10.0) -> dict:
    """One measurement with ``n_vehicles`` at ``rate_hz`` for ``seconds``."""
    fleet = f"bench{n_vehicles}"
    session, endpoint = open_listening_session()
    bus = FleetBus(fleet, BusConfig(), session=session)
    bus.serve_config(lambda: {"bench": True})
    child = subprocess.Popen(
        [sys.executable, __file__, "--child", endpoint, fleet, str(seconds)],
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
        session.close()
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


class _Stamping:
    """A FleetBus that stamps ``sent_wall_s`` into each state/formation just before the put."""

    def __init__(self, bus: FleetBus) -> None:
        self.bus = bus
        self.fleet = bus.fleet

    def publish_state(self, sysid: int, payload: dict[str, Any]) -> None:
        payload["sent_wall_s"] = wall_s()
        self.bus.publish_state(sysid, payload)

    def publish_formation(self, payload: dict[str, Any]) -> None:
        payload["sent_wall_s"] = wall_s()
        self.bus.publish_formation(payload)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.bus, name)


def run_with_scenario(name: str, seconds: float) -> dict:
    """Latency and publishing CPU while the real manager flies ``name`` in real time."""
    from mavform.running.options import RunOptions
    from mavform.running.runner import run_scenario
    from mavform.scenario.loader import load_scenario
    from mavform.supervision import supervisor as supervision

    session, endpoint = open_listening_session()
    inner = FleetBus(SCENARIO_FLEET, BusConfig(), session=session)
    inner.serve_config(lambda: {"bench": True})
    child = subprocess.Popen(
        [sys.executable, __file__, "--child", endpoint, SCENARIO_FLEET, str(seconds)],
        stdout=subprocess.PIPE,
        text=True,
    )
    original = supervision.Supervisor.publish
    original_next = supervision.Supervisor.publish_next
    cpu = {"s": 0.0, "calls": 0}

    def timed(self, output, states) -> None:  # type: ignore[no-untyped-def]
        c0 = time.process_time()
        original(self, output, states)
        cpu["s"] += time.process_time() - c0
        cpu["calls"] += 1

    def timed_next(self) -> None:  # type: ignore[no-untyped-def]
        c0 = time.process_time()
        original_next(self)
        cpu["s"] += time.process_time() - c0

    supervision.Supervisor.publish = timed  # type: ignore[method-assign]
    supervision.Supervisor.publish_next = timed_next  # type: ignore[method-assign]
    try:
        assert child.stdout is not None
        assert child.stdout.readline().strip() == "ready"
        scenario = load_scenario(name)
        with tempfile.TemporaryDirectory() as tmp:
            start = wall_s()
            metrics = run_scenario(
                scenario,
                Path(tmp) / "run",
                RunOptions(lockstep=False, duration_s=seconds, make_plots=False),
                bus=_Stamping(inner),
            )
            elapsed = wall_s() - start
        out, _ = child.communicate(timeout=seconds + 40.0)
        lat = sorted(json.loads(out.strip().splitlines()[-1]))
    finally:
        supervision.Supervisor.publish = original  # type: ignore[method-assign]
        supervision.Supervisor.publish_next = original_next  # type: ignore[method-assign]
        if child.poll() is None:
            child.kill()
            child.wait()
        inner.close()
        session.close()
    n = len(scenario.sysids)
    return {
        "scenario": name,
        "vehicles": n,
        "rate_hz": 10.0,
        "simulated_s": metrics["duration_s"],
        "messages_sent": cpu["calls"] * (n + 1),
        "messages_received": len(lat),
        "latency_median_ms": 1e3 * statistics.median(lat) if lat else None,
        "latency_p99_ms": 1e3 * lat[min(len(lat) - 1, int(0.99 * len(lat)))] if lat else None,
        "publish_cpu_ms_per_s": 1e3 * cpu["s"] / elapsed,
        "publish_us_per_period": 1e6 * cpu["s"] / max(cpu["calls"], 1),
    }


def main() -> int:
    """Run the benchmark; write JSON and print a table."""
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        subscriber(sys.argv[2], sys.argv[3], float(sys.argv[4]))
        return 0
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--vehicles", type=int, nargs="+", default=[3, 100])
    ap.add_argument(
        "--scenario", default="paper-s1", help="scenario flown in real time ('' = none)"
    )
    args = ap.parse_args()
    rows = [run(n, args.seconds) for n in args.vehicles]
    live = [run_with_scenario(args.scenario, args.seconds)] if args.scenario else []
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(
        json.dumps(
            {"bench": "bus", "seconds": args.seconds, "runs": rows, "scenario_runs": live},
            indent=2,
        )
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
    for r in live:
        print(
            f"{r['scenario']} live ({r['vehicles']} vehicles, real time): "
            f"{r['messages_received']}/{r['messages_sent']} received, "
            f"median {r['latency_median_ms']:.3f} ms, p99 {r['latency_p99_ms']:.3f} ms, "
            f"publish {r['publish_cpu_ms_per_s']:.2f} ms CPU/s "
            f"({r['publish_us_per_period']:.0f} us per 10 Hz period)"
        )
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
