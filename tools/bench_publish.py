"""Benchmark of the manager's bus publishing per tick: what building and encoding costs.

:class:`mavform.supervision.supervisor.Supervisor` publishes a generated grid
of N UAVs (every vehicle's ``mavform.state/1`` and the ``mavform.formation/1``
of the controller's diagnostics), with each payload normalised and encoded as
:class:`~mavform.supervision.bus.FleetBus` does before its put (no zenoh: the
put itself costs about 1 ms a period at 250 UAVs). Per publish period it
times the period's first tick (:meth:`Supervisor.publish`) and the next
(:meth:`Supervisor.publish_next`, empty for a fleet published at once), at
the manager's 20 Hz tick and the bus's 10 Hz. The worst of the two is what
one manager tick carries. ``--unwatched``: no key has a subscriber, so the
supervisor builds nothing but the live metrics (what a run with nobody
watching costs). Writes ``tools/results/bench_publish.json`` and prints a
table.

    python tools/bench_publish.py [--sizes 3 40 250] [--periods 40] [--unwatched]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from mavform.laws.controller import FormationController
from mavform.laws.signals import VehicleState
from mavform.link.dialects import PX4, VehicleMode
from mavform.link.wire import LinkCounters
from mavform.scenario.loader import Scenario, parse_scenario
from mavform.scenario.shapes import FormationSpec, scenario_toml
from mavform.supervision.bus import NullBus
from mavform.supervision.ports import LoopSettings
from mavform.supervision.schema import (
    SCHEMA_FORMATION,
    SCHEMA_STATE,
    encode_payload,
    normalise,
)
from mavform.supervision.supervisor import Supervisor

RESULTS = Path(__file__).resolve().parent / "results" / "bench_publish.json"


class _Link:
    """A flying vehicle's link as the supervisor reads it."""

    link_ok = True
    armed = True
    flying = True
    released = False
    mode: VehicleMode | None = PX4.control_mode
    last_heartbeat_s: float | None = 0.95
    mrac_gain_norm: float | None = 0.02

    def __init__(self) -> None:
        self.acks: list[tuple[int, int]] = []
        self.counters = LinkCounters(rx_messages=400)


class _Loop:
    """The ground loop as the supervisor sees it, at t = 1 s."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.sessions = {s: _Link() for s in scenario.sysids}
        self.controller = FormationController(scenario)
        self.vehicles_lost: set[int] = set()
        self.active_faults: dict[int, set[str]] = {}

    def now_s(self) -> float:
        return 1.0


class _EncodingBus(NullBus):
    """Normalises and encodes every payload as FleetBus does before its put.

    ``watched`` False: nobody subscribes to any key (what a run with nobody
    watching builds: no payloads, the live metrics only).
    """

    def __init__(self, watched: bool = True) -> None:
        super().__init__("bench")
        self.messages = 0
        self.watched = watched

    def state_wanted(self, sysid: int) -> bool:
        return self.watched

    def formation_wanted(self) -> bool:
        return self.watched

    def publish_state(self, sysid: int, payload: dict[str, Any]) -> None:
        encode_payload(normalise(payload, SCHEMA_STATE))
        self.messages += 1

    def publish_formation(self, payload: dict[str, Any]) -> None:
        encode_payload(normalise(payload, SCHEMA_FORMATION))
        self.messages += 1


def _states(scenario: Scenario) -> Mapping[int, VehicleState]:
    return {
        sid: VehicleState(
            sid, 1.0, 120.0 * (k // 16), 120.0 * (k % 16), -100.0, 0.1, 15.0, 0.0, 0.0
        )
        for k, sid in enumerate(scenario.sysids)
    }


def bench(n_uavs: int, periods: int, watched: bool = True) -> dict[str, Any]:
    """Median per-tick publishing cost of an N-UAV grid over ``periods`` periods."""
    scenario = parse_scenario(scenario_toml(FormationSpec("grid", n_uavs - 1)))
    loop = _Loop(scenario)
    bus = _EncodingBus(watched)
    sup = Supervisor(loop, bus, LoopSettings(tick_hz=20.0, publish_hz=10.0))  # type: ignore[arg-type]
    states = _states(scenario)
    output = loop.controller.step(1.0, states)
    publish_next = getattr(sup, "publish_next", lambda: None)  # a tree before the spread
    first: list[float] = []
    second: list[float] = []
    on_first = 0
    for _ in range(periods):
        start = bus.messages
        t0 = time.perf_counter()
        sup.publish(output, states)
        t1 = time.perf_counter()
        on_first += bus.messages - start
        publish_next()
        t2 = time.perf_counter()
        first.append(t1 - t0)
        second.append(t2 - t1)
    worst = [max(a, b) for a, b in zip(first, second, strict=True)]
    return {
        "uavs": n_uavs,
        "watched": watched,
        "periods": periods,
        "messages_per_period": bus.messages / periods,
        "messages_first_tick": on_first / periods,
        "first_tick_ms": 1e3 * statistics.median(first),
        "next_tick_ms": 1e3 * statistics.median(second),
        "worst_tick_ms": 1e3 * statistics.median(worst),
        "period_ms": 1e3 * statistics.median(a + b for a, b in zip(first, second, strict=True)),
    }


def main() -> int:
    """Run the benchmark; write JSON and print a table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[3, 40, 250])
    ap.add_argument("--periods", type=int, default=40)
    ap.add_argument("--json", type=Path, default=RESULTS)
    ap.add_argument(
        "--unwatched", action="store_true", help="no subscriber on any key (nothing is built)"
    )
    args = ap.parse_args()
    if args.periods < 1 or args.periods > 10_000 or any(not 2 <= n <= 250 for n in args.sizes):
        ap.error("--periods is 1..10000 and each size 2..250")
    with open("/proc/loadavg") as f:
        load = f.read().split()[0]
    rows = [bench(n, args.periods, watched=not args.unwatched) for n in args.sizes]
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"load": load, "results": rows}, indent=2) + "\n")
    who = "nobody subscribed" if args.unwatched else "every key subscribed"
    print(f"load {load}; medians over {args.periods} periods (20 Hz ticks, 10 Hz bus; {who})")
    head = ("UAVs", "msgs", "1st tick ms", "2nd tick ms", "worst ms", "period ms")
    print(" ".join(f"{h:>{w}}" for h, w in zip(head, (5, 5, 12, 12, 9, 10), strict=True)))
    for r in rows:
        print(
            f"{r['uavs']:>5} {r['messages_per_period']:>5.0f} {r['first_tick_ms']:>12.3f} "
            f"{r['next_tick_ms']:>12.3f} {r['worst_tick_ms']:>9.3f} {r['period_ms']:>10.3f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
