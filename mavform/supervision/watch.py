"""``mavform watch``'s view of a fleet: latest states, formation and events, as tables.

:class:`FleetView` keeps the latest state of every vehicle, the latest
formation and the last events (fed from zenoh's thread, read from the
display loop, so it is locked); :func:`render` turns it into ``rich`` tables;
:func:`run_watch` wires a subscriber to a ``rich.live.Live`` display.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from dataclasses import dataclass
from typing import Any

import zenoh
from rich.console import Group
from rich.table import Table
from rich.text import Text

from mavform.supervision.schema import BusSchemaError, decode_payload

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class WatchOptions:
    """How ``mavform watch`` runs."""

    fleet: str = "*"
    """Fleet to watch; ``*`` watches every fleet on the bus."""
    refresh_hz: float = 10.0
    """Screen refreshes per second (at least 5)."""
    duration_s: float | None = None
    """Stop after this many seconds (None: until Ctrl-C)."""
    once: bool = False
    """Wait for the first vehicle state (bounded by ``wait_s``), print one frame, exit."""
    wait_s: float = 10.0
    """With ``once``: how long to wait for data."""
    events_shown: int = 8
    """How many of the last events to show."""


class FleetView:
    """What the watcher knows: latest states, formation and events, per fleet."""

    def __init__(self, events_shown: int = 8) -> None:
        self._lock = threading.Lock()
        self.states: dict[tuple[str, int], dict[str, Any]] = {}
        """Latest state payload per (fleet, sysid)."""
        self.formations: dict[str, dict[str, Any]] = {}
        """Latest formation payload per fleet."""
        self.events: deque[tuple[str, dict[str, Any]]] = deque(maxlen=events_shown)
        """Last events, oldest first, with their fleet."""
        self.rejected = 0
        """Samples that were not valid payloads (counted and ignored)."""
        self.received = 0
        """Valid samples received."""

    def ingest(self, key: str, data: bytes) -> None:
        """Take one sample from ``key``; malformed ones are counted and dropped."""
        parts = key.split("/")
        try:
            obj = decode_payload(data)
        except BusSchemaError as exc:
            log.debug("ignored sample on %s: %s", key, exc)
            with self._lock:
                self.rejected += 1
            return
        if len(parts) < 3 or parts[0] != "mavform":
            return
        fleet = parts[1]
        with self._lock:
            self.received += 1
            if len(parts) == 5 and parts[2] == "vehicle" and parts[4] == "state":
                self.states[(fleet, int(obj["sysid"]))] = obj
            elif parts[2] == "formation":
                self.formations[fleet] = obj
            elif parts[2] == "events":
                self.events.append((fleet, obj))

    def snapshot(self) -> tuple[dict, dict, list]:
        """Copies of states, formations and events, for rendering without the lock."""
        with self._lock:
            return dict(self.states), dict(self.formations), list(self.events)


def _num(value: Any, fmt: str = "{:.1f}", scale: float = 1.0) -> str:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return "-"
    return fmt.format(value * scale)


def render(view: FleetView, title: str = "mavform watch") -> Group:
    """The screen: vehicles table, followers table, last events."""
    states, formations, events = view.snapshot()
    fleets = sorted({f for f, _ in states} | set(formations))
    vt = Table(title=f"{title} - vehicles", expand=False)
    for col in ("fleet", "sysid", "role", "mode", "armed", "link", "fault", "t_s"):
        vt.add_column(col)
    for col in ("north_m", "east_m", "alt_m", "v_mps", "hdg_deg", "bank_deg", "mrac"):
        vt.add_column(col, justify="right")
    for (fleet, sysid), s in sorted(states.items()):
        link = s.get("link") or {}
        mrac = s.get("mrac") or {}
        faults = s.get("faults") or []
        link_txt = Text("ok", style="green") if link.get("ok") else Text("LOST", style="bold red")
        fault_txt = Text(",".join(faults), style="bold red") if faults else Text("none")
        mrac_txt = (
            "off" if not mrac.get("enabled") else "on " + _num(mrac.get("gain_norm"), "{:.2f}")
        )
        alt = s.get("alt_m")
        if alt is None and isinstance(s.get("down_m"), int | float):
            alt = -s["down_m"]
        vt.add_row(
            fleet,
            str(sysid),
            str(s.get("role", "")),
            str(s.get("mode", "?")),
            "yes" if s.get("armed") else "no",
            link_txt,
            fault_txt,
            _num(s.get("t_s")),
            _num(s.get("north_m")),
            _num(s.get("east_m")),
            _num(alt),
            _num(s.get("speed_mps")),
            _num(s.get("heading_rad"), scale=180.0 / math.pi),
            _num(s.get("bank_rad"), scale=180.0 / math.pi),
            mrac_txt,
        )
    ft = Table(title="followers (eq 2, 8, 11)", expand=False)
    ft.add_column("fleet")
    ft.add_column("sysid")
    ft.add_column("leader")
    for col in ("slot_f_m", "slot_l_m", "e_f_m", "e_l_m", "v*_mps", "w*_dps", "v_v_mps", "w_v_dps"):
        ft.add_column(col, justify="right")
    ft.add_column("avoidance")
    for fleet in fleets:
        form = formations.get(fleet)
        if form is None:
            continue
        for f in form.get("followers") or []:
            if not isinstance(f, dict):
                continue
            against = f.get("avoidance_against") or []
            avoid = (
                Text("AVOID " + ",".join(map(str, against)), style="bold yellow")
                if f.get("avoidance_active")
                else Text("-")
            )
            ft.add_row(
                fleet,
                str(f.get("sysid", "?")),
                str(f.get("leader", "?")),
                _num(f.get("slot_forward_m")),
                _num(f.get("slot_lateral_m")),
                _num(f.get("e_f_m"), "{:.2f}"),
                _num(f.get("e_l_m"), "{:.2f}"),
                _num(f.get("v_star_mps"), "{:.2f}"),
                _num(f.get("omega_star_rps"), "{:.2f}", 180.0 / math.pi),
                _num(f.get("v_v_mps"), "{:.2f}"),
                _num(f.get("omega_v_rps"), "{:.2f}", 180.0 / math.pi),
                avoid,
            )
    et = Table(title="last events", expand=False)
    for col in ("fleet", "t_s", "kind", "sysid", "detail"):
        et.add_column(col)
    for fleet, e in events:
        sysid = e.get("sysid")
        et.add_row(
            fleet,
            _num(e.get("t_s")),
            str(e.get("kind")),
            "-" if sysid is None else str(sysid),
            str(e.get("detail", ""))[:60],
        )
    holds = [f for f in fleets if (formations.get(f) or {}).get("hold")]
    footer = Text(
        f"{len(states)} vehicles, {view.received} samples, {view.rejected} rejected"
        + (f"  HOLD: {', '.join(holds)}" if holds else ""),
        style="dim",
    )
    return Group(vt, ft, et, footer)


def subscribe(session: zenoh.Session, fleet: str, view: FleetView) -> list[zenoh.Subscriber[None]]:
    """Feed ``view`` from ``fleet``'s state, formation and event keys (``*``: every fleet)."""
    return [
        session.declare_subscriber(
            f"mavform/{fleet}/{suffix}",
            lambda s: view.ingest(str(s.key_expr), s.payload.to_bytes()),
        )
        for suffix in ("vehicle/*/state", "formation", "events")
    ]
