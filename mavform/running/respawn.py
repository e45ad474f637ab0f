"""Restarting a vehicle whose process died, once the manager has declared it lost.

:class:`Respawner` is polled once per manager tick. The new process listens
on the dead one's port (the manager's connection keeps its socket) and
starts at the vehicle's last state dead-reckoned to the manager's time
(eq 1 arc, :func:`mavform.laws.controller.dead_reckon`); in lockstep it adopts
the manager's next step time as its start. At most ``max_respawns`` per
vehicle: a vehicle that keeps crashing stays lost. docs/architecture.md.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from pathlib import Path

from mavform.laws.controller import dead_reckon
from mavform.running.errors import RunError
from mavform.running.manager import Manager
from mavform.running.processes import Process, RunHandle, start_processes
from mavform.running.vehicles import StartState, speed_range_mps, start_speed_mps
from mavlayer.clock import SYSTEM_CLOCK, MonotonicClock

ArgvFor = Callable[[int, int, StartState | None], list[str]]
"""(sysid, port, start or None for the scenario's) -> the vehicle's command line."""


class Respawner:
    """Restarts a vehicle whose process died, once the manager has declared it lost."""

    def __init__(
        self,
        procs: Mapping[int, Process],
        handle: RunHandle,
        out_dir: Path,
        argv_for: ArgvFor,
        *,
        enabled: bool,
        max_respawns: int = 3,
        startup_timeout_s: float = 20.0,
        clock: MonotonicClock = SYSTEM_CLOCK,
    ) -> None:
        self.procs = dict(procs)
        self.handle = handle
        self.out_dir = out_dir
        self.argv_for = argv_for
        self.enabled = enabled
        self.max_respawns = max_respawns
        self.startup_timeout_s = startup_timeout_s
        self._clock = clock
        self.manager: Manager | None = None
        self.respawns: dict[int, int] = {}
        self._reported_dead: set[int] = set()

    def check(self) -> None:
        """Report dead vehicle processes; restart the lost ones (if enabled)."""
        manager = self.manager
        if manager is None:
            return
        codes: dict[int, int | None] = {}  # a host of many vehicles is polled once
        for sysid, proc in list(self.procs.items()):
            key = id(proc.popen)
            if key not in codes:
                codes[key] = proc.popen.poll()
            code = codes[key]
            if code is None:
                continue
            if sysid not in self._reported_dead:
                self._reported_dead.add(sysid)
                manager.record_event(
                    {"event": "process_exited", "sysid": sysid, "returncode": code}
                )
            session = manager.sessions.get(sysid)
            if (
                not self.enabled
                or session is None
                or session.link_ok
                or sysid not in manager.vehicles_lost
                or self.respawns.get(sysid, 0) >= self.max_respawns
            ):
                continue
            self._respawn(manager, sysid, proc)

    def _respawn(self, manager: Manager, sysid: int, proc: Process) -> None:
        state = manager.sessions[sysid].state
        start = None  # no state ever heard: the scenario's start
        if state is not None:
            s = dead_reckon(state, manager.now_s())
            scenario = manager.scenario
            speed = start_speed_mps(
                s.speed_mps, speed_range_mps(scenario, sysid), scenario.leader.speed_mps
            )
            start = StartState(s.north_m, s.east_m, math.degrees(s.heading_rad), speed)
        n = self.respawns.get(sysid, 0) + 1
        self.respawns[sysid] = n
        name = f"vehicle-{sysid}-respawn{n}"
        try:
            (new,) = start_processes(
                [(name, self.argv_for(sysid, proc.port, start))],
                self.out_dir,
                self.handle,
                self.startup_timeout_s,
                clock=self._clock,
            )
        except RunError as exc:
            manager.record_event({"event": "respawn_failed", "sysid": sysid, "error": str(exc)})
            return
        self.procs[sysid] = new
        self._reported_dead.discard(sysid)
        event: dict[str, object] = {
            "event": "vehicle_respawned",
            "sysid": sysid,
            "pid": new.popen.pid,
            "port": new.port,
        }
        if start is not None:
            event.update(
                north_m=round(start.north_m, 3),
                east_m=round(start.east_m, 3),
                heading_deg=round(start.heading_deg, 3),
            )
        manager.record_event(event)
