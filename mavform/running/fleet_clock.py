"""The fleet's clock from the vehicles' own: how a manager paces itself without lockstep.

ArduPilot SITL has no external lockstep, but runs faster than the wall clock
with ``--speedup``; a manager that paced its ticks by the wall clock would be
wrong at any speedup but 1. :class:`FleetClock` reads the time each vehicle
reports (``time_boot_ms`` of SYSTEM_TIME and GLOBAL_POSITION_INT,
:attr:`mavform.link.messages.VehicleTelemetry.vehicle_ms`) and gives:

- at :meth:`sync`, each vehicle's offset (its newest time then), so that
  fleet time 0 is "now" on every vehicle and its state times are fleet times
  (:meth:`~mavform.link.messages.VehicleTelemetry.set_fleet_offset`); the
  offsets agree to within one period of the vehicles' SYSTEM_TIME stream
  (50 ms at the 20 Hz asked for) plus the link's latency times the speedup;
- :meth:`now_s`: the fleet time, the *slowest* live vehicle's (the manager
  never commands ahead of a vehicle that has not lived that long); a vehicle
  whose clock did not move for ``stale_wall_s`` (3 s) of wall time (dead, its
  link cut) no longer holds the others back, so its loss is still judged on
  fleet time;
- :meth:`stalled`: True when no live vehicle's clock moved for
  ``stall_wall_s`` of wall time (every vehicle gone: the run cannot go on).

Pure apart from the wall clock passed in (for liveness only).
"""

from __future__ import annotations

from collections.abc import Mapping

from mavform.link.session import VehicleSession
from mavlayer.clock import MonotonicClock


class FleetClock:
    """Fleet time from the vehicles' reported clocks (see the module docstring)."""

    def __init__(
        self,
        sessions: Mapping[int, VehicleSession],
        wall: MonotonicClock,
        *,
        stale_wall_s: float = 3.0,
        stall_wall_s: float = 10.0,
    ) -> None:
        self._sessions = dict(sessions)
        self._wall = wall
        self.stale_wall_s = stale_wall_s
        self.stall_wall_s = stall_wall_s
        self.offsets_s: dict[int, float] = {}
        """Each vehicle's time at fleet time 0, s."""
        self._last_ms: dict[int, int | None] = dict.fromkeys(self._sessions)
        self._last_change_wall: dict[int, float] = {}
        self._progress_wall = wall.monotonic_s()
        self._last_now_s = 0.0

    def unsynced(self) -> list[int]:
        """Vehicles that have not reported a time yet."""
        return [s for s, sess in self._sessions.items() if sess.telemetry.vehicle_ms is None]

    def sync(self) -> None:
        """Fleet time 0 = every vehicle's newest time now (all must have reported one)."""
        now = self._wall.monotonic_s()
        for sid, session in self._sessions.items():
            ms = session.telemetry.vehicle_ms
            if ms is None:
                raise ValueError(f"vehicle {sid} has reported no time yet")
            self.offsets_s[sid] = ms / 1000.0
            session.telemetry.set_fleet_offset(ms / 1000.0)
            self._last_ms[sid] = ms
            self._last_change_wall[sid] = now
        self._progress_wall = now

    def vehicle_fleet_s(self, sysid: int) -> float | None:
        """Vehicle ``sysid``'s own time as fleet time (None before it reported one)."""
        ms = self._sessions[sysid].telemetry.vehicle_ms
        if ms is None or sysid not in self.offsets_s:
            return None
        return ms / 1000.0 - self.offsets_s[sysid]

    def now_s(self) -> float:
        """The slowest live vehicle's time, as fleet time (never decreasing)."""
        wall = self._wall.monotonic_s()
        live: list[float] = []
        for sid in self._sessions:
            ms = self._sessions[sid].telemetry.vehicle_ms
            if ms != self._last_ms[sid]:
                self._last_ms[sid] = ms
                self._last_change_wall[sid] = wall
            t = self.vehicle_fleet_s(sid)
            if t is not None and wall - self._last_change_wall.get(sid, -1e9) <= self.stale_wall_s:
                live.append(t)
        now = min(live) if live else self._last_now_s
        if now > self._last_now_s:
            self._last_now_s = now
            self._progress_wall = wall
        return self._last_now_s

    def ahead_s(self, sysid: int) -> float:
        """How far vehicle ``sysid``'s clock is ahead of the fleet's (0 for the slowest)."""
        t = self.vehicle_fleet_s(sysid)
        return 0.0 if t is None else max(0.0, t - self._last_now_s)

    def spread_s(self) -> float:
        """The fastest vehicle's lead on the fleet's time, s (independent SITL clocks drift)."""
        return max((self.ahead_s(s) for s in self._sessions), default=0.0)

    def stalled(self) -> bool:
        """No live vehicle's clock moved for ``stall_wall_s`` of wall time."""
        return self._wall.monotonic_s() - self._progress_wall > self.stall_wall_s
