"""The ground loop: links -> FormationController -> links, outputs as it goes.

Lockstep (default): the manager is the clock master of docs/CONTRACTS.md
"Lockstep over MAVLink". Per tick (default 20 Hz) it sends SYSTEM_TIME(T) to
every participant (vehicles and traffic source), waits for each one's "done
at T" (bounded wall timeout; a participant that misses it is reported and
then waited for only briefly), runs the outer loop (eq 2-13) on the latest
telemetry, sends setpoints and logs one timeseries row per vehicle. Real
time: the same tick on :class:`mavform.clock.WallClock`.

Scheduled ``[[fault]]`` entries travel the real path: PARAM_SET of
``FTC_STUCK_DEG`` then ``MAV_CMD_INJECT_FAILURE`` at ``at_s``. A ``bus``
(:class:`mavform.bus.FleetBus`; default none) is driven through
:class:`mavform.supervision.Supervisor`: state and formation at
``publish_hz``, events as they happen, operator commands applied at the
start of a tick (a lockstep run without commands is unchanged).
"""

from __future__ import annotations

import logging
import math
import select
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

from mavform.clock import LockstepClock, WallClock, unix_time_s, wall_s
from mavform.controller import ControllerOutput, FormationController
from mavform.link import DatagramFilter, Home, LinkConfig, TrafficReport, VehicleLink
from mavform.outputs import (
    LOCKSTEP_EPOCH_UNIX_S,
    EventLog,
    TimeseriesRow,
    TimeseriesWriter,
    TlogWriter,
)
from mavform.scenario import Scenario
from mavform.supervision import Supervisor
from mavform.types import Obstacle

log = logging.getLogger(__name__)

ACTUATOR_NAMES = ("elevator", "throttle", "aileron", "rudder")
"""MAV_CMD_INJECT_FAILURE instance k + 1 is actuator k (DESIGN.md)."""


class ManagerError(Exception):
    """The ground loop cannot start or continue."""


class Bus(Protocol):
    """What the manager publishes to (mavform.bus.FleetBus, or nothing)."""

    def publish_state(self, sysid: int, payload: dict[str, Any]) -> None: ...
    def publish_formation(self, payload: dict[str, Any]) -> None: ...
    def publish_event(self, payload: dict[str, Any]) -> None: ...


class NoBus:
    """A bus that publishes nothing (the default)."""

    def publish_state(self, sysid: int, payload: dict[str, Any]) -> None:
        """Do nothing."""

    def publish_formation(self, payload: dict[str, Any]) -> None:
        """Do nothing."""

    def publish_event(self, payload: dict[str, Any]) -> None:
        """Do nothing."""


FilterFactory = Callable[[int, Callable[[], float]], tuple[DatagramFilter, DatagramFilter]]
"""(sysid, now_s) -> (tx_filter, rx_filter) for one link (impairment hook)."""


@dataclass(frozen=True)
class ManagerConfig:
    """How the ground loop runs."""

    lockstep: bool = True
    """Clock master of the lockstep protocol (False: wall clock)."""
    tick_hz: float = 20.0
    """Manager tick and setpoint rate, Hz (a multiple of the vehicles' inner step)."""
    profile: Literal["velocity", "attitude"] = "velocity"
    """Setpoint profile of every link."""
    avoidance: bool = True
    """Semi-rigid avoidance on (``--no-avoidance``: off)."""
    ftc: bool = True
    """Vehicles run the MRAC (``--no-ftc``: fixed-gain baseline via FTC_MRAC_EN = 0)."""
    step_timeout_s: float = 2.0
    """Wall time to wait for a participant's "done at T" before reporting it."""
    lagging_timeout_s: float = 0.02
    """Wall time to wait for a participant that already missed a step."""
    publish_hz: float = 10.0
    """Bus publishing rate, Hz."""
    traffic_stale_s: float = 10.0
    """Traffic not heard from for this long (simulation time) is forgotten."""
    duration_s: float | None = None
    """Stop after this much simulated time (None: the scenario's duration)."""
    tlogs: bool = True
    """Write vehicle-<sysid>.tlog files."""


@dataclass
class ManagerResult:
    """What a finished ground loop hands back."""

    ticks: int
    time_s: float
    wall_s: float
    events: list[dict[str, object]]
    vehicles_lost: list[int]
    missed_steps: dict[int, int]
    counters: dict[int, dict[str, int]] = field(default_factory=dict)


class Manager:
    """One scenario's ground loop over MAVLink links to its participants."""

    def __init__(
        self,
        scenario: Scenario,
        vehicles: Mapping[int, tuple[str, int]],
        out_dir: Path,
        *,
        traffic: tuple[str, int] | None = None,
        config: ManagerConfig | None = None,
        bus: Bus | None = None,
        filter_factory: FilterFactory | None = None,
        controller: FormationController | None = None,
    ) -> None:
        self.scenario = scenario
        self.config = config or ManagerConfig()
        cfg = self.config
        missing = set(scenario.sysids) - set(vehicles)
        if missing:
            raise ManagerError(f"no endpoint for vehicles {sorted(missing)}")
        self.tick_ms = round(1000.0 / cfg.tick_hz)
        if self.tick_ms <= 0:
            raise ManagerError(f"tick rate too high: {cfg.tick_hz} Hz")
        self.bus: Bus = bus or NoBus()
        self.fleet = getattr(bus, "fleet", None) or scenario.name
        self.out_dir = out_dir
        self.controller = controller or FormationController(scenario, avoidance=cfg.avoidance)
        self.lockstep_clock = LockstepClock()
        self.wall_clock: WallClock | None = None
        self._now_s = 0.0
        home = Home(scenario.home.lat_deg, scenario.home.lon_deg, scenario.home.alt_m)
        self.events = EventLog(out_dir / "events.jsonl")
        self.timeseries = TimeseriesWriter(out_dir / "timeseries.csv")
        epoch = LOCKSTEP_EPOCH_UNIX_S if cfg.lockstep else unix_time_s()
        self.tlogs: dict[int, TlogWriter] = {}
        self.links: dict[int, VehicleLink] = {}
        for sysid in scenario.sysids:
            host, port = vehicles[sysid]
            sink = None
            if cfg.tlogs:
                tlog = TlogWriter(out_dir / f"vehicle-{sysid}.tlog", epoch)
                self.tlogs[sysid] = tlog
                sink = tlog.write
            tx, rx = (None, None)
            if filter_factory is not None:
                tx, rx = filter_factory(sysid, self.now_s)
            kwargs: dict[str, Any] = {}
            if tx is not None:
                kwargs["tx_filter"] = tx
            if rx is not None:
                kwargs["rx_filter"] = rx
            self.links[sysid] = VehicleLink(
                LinkConfig(
                    sysid, host, port, home, profile=cfg.profile, setpoint_rate_hz=cfg.tick_hz
                ),
                frame_sink=sink,
                event_sink=self._event,
                **kwargs,
            )
        self.traffic_link: VehicleLink | None = None
        if traffic is not None:
            self.traffic_link = VehicleLink(
                LinkConfig(254, traffic[0], traffic[1], home, fly=False),
                event_sink=None,
            )
        self._traffic: dict[int, TrafficReport] = {}
        self._faults_done: set[int] = set()
        self._clears_done: set[int] = set()
        self.active_faults: dict[int, set[str]] = {}
        """Actuators stuck per vehicle (scheduled and operator faults)."""
        self._lagging: set[int] = set()
        self.missed_steps: dict[int, int] = {}
        self._was_lost: set[int] = set()
        self._ftc_sent: set[int] = set()
        self._avoiding: dict[int, bool] = {}
        self._next_publish_s = 0.0
        self.last_output: ControllerOutput | None = None
        self.supervisor = Supervisor(self, bus)

    # --- time --------------------------------------------------------------

    def now_s(self) -> float:
        """The manager's simulation time, s."""
        return self._now_s

    # --- events ------------------------------------------------------------

    @property
    def vehicles_lost(self) -> set[int]:
        """Vehicles whose link was lost at some point so far."""
        return self._was_lost

    def record_event(self, event: Mapping[str, object], *, publish: bool = True) -> None:
        """Log one event in events.jsonl (and publish it on the bus unless ``publish`` is False)."""
        self._event(dict(event), publish=publish)

    def _event(self, event: dict[str, object], publish: bool = True) -> None:
        event = dict(event)
        event.setdefault("time_s", round(self._now_s, 3))
        event["time_s"] = round(float(event["time_s"]), 3)  # type: ignore[arg-type]
        if event.get("event") == "link_lost":
            self._was_lost.add(int(event["sysid"]))  # type: ignore[call-overload]
        if event.get("event") == "link_regained":
            sysid = int(event["sysid"])  # type: ignore[call-overload]
            if sysid in self.controller.follower_sysids:
                self.controller.reset_follower(sysid)
        self.events.write(event)
        if publish:
            self.supervisor.publish_event(event)

    # --- participants ------------------------------------------------------

    def _participants(self) -> list[tuple[int, VehicleLink]]:
        out = list(self.links.items())
        if self.traffic_link is not None:
            out.append((254, self.traffic_link))
        return out

    def _wait_done(self, t_ms: int) -> None:
        """Read until every participant said "done at t_ms" (bounded wall wait)."""
        participants = self._participants()
        start = wall_s()
        pending = {sid: link for sid, link in participants}
        while pending:
            done = [s for s, lk in pending.items() if lk.done_ms is not None and lk.done_ms >= t_ms]
            for sid in done:
                del pending[sid]
                self._lagging.discard(sid)
            if not pending:
                break
            limit = (
                self.config.lagging_timeout_s
                if set(pending) <= self._lagging
                else self.config.step_timeout_s
            )
            remaining = limit - (wall_s() - start)
            if remaining <= 0.0:
                for sid in pending:
                    self.missed_steps[sid] = self.missed_steps.get(sid, 0) + 1
                    if sid not in self._lagging:
                        self._lagging.add(sid)
                        self._event({"event": "missed_step", "sysid": sid, "t_ms": t_ms})
                break
            try:
                readable, _, _ = select.select(list(pending.values()), [], [], remaining)
            except InterruptedError:
                continue
            for link in readable:
                link.receive(self._now_s)

    def _receive_all(self) -> None:
        for _sid, link in self._participants():
            link.receive(self._now_s)

    # --- one tick ----------------------------------------------------------

    def _collect_traffic(self) -> list[Obstacle]:
        for _sid, link in self._participants():
            for report in link.traffic:
                self._traffic[report.icao] = report
            link.traffic.clear()
        now = self._now_s
        for icao in [
            i for i, r in self._traffic.items() if now - r.time_s > self.config.traffic_stale_s
        ]:
            del self._traffic[icao]
        return [r.obstacle_at(now) for _i, r in sorted(self._traffic.items())]

    def _inject_faults(self) -> None:
        now = self._now_s
        for k, fault in enumerate(self.scenario.faults):
            link = self.links.get(fault.sysid)
            if link is None:
                continue
            if k not in self._faults_done and now >= fault.at_s - 1e-9:
                self._faults_done.add(k)
                self.send_fault(fault.sysid, fault.actuator, fault.stuck_deg)
            if (
                fault.clear_s is not None
                and k in self._faults_done
                and k not in self._clears_done
                and now >= fault.clear_s - 1e-9
            ):
                self._clears_done.add(k)
                self.send_fault_clear(fault.sysid, fault.actuator)

    def send_fault(self, sysid: int, actuator: str, stuck_deg: float | None) -> None:
        """Stick ``actuator`` of vehicle ``sysid`` over MAVLink (eq 5; None: where it is)."""
        link = self.links[sysid]
        stuck = math.nan if stuck_deg is None else stuck_deg
        link.send_param_set("FTC_STUCK_DEG", stuck)
        link.inject_failure(ACTUATOR_NAMES.index(actuator) + 1, stuck=True)
        self.active_faults.setdefault(sysid, set()).add(actuator)
        self._event(
            {
                "event": "fault_injected",
                "sysid": sysid,
                "actuator": actuator,
                "stuck_deg": stuck_deg,
            }
        )

    def send_fault_clear(self, sysid: int, actuator: str) -> None:
        """Release ``actuator`` of vehicle ``sysid`` over MAVLink."""
        self.links[sysid].inject_failure(ACTUATOR_NAMES.index(actuator) + 1, stuck=False)
        self.active_faults.get(sysid, set()).discard(actuator)
        self._event({"event": "fault_cleared", "sysid": sysid, "actuator": actuator})

    def _tick(self) -> None:
        now = self._now_s
        self.supervisor.before_tick()  # operator commands only at tick boundaries
        held = self.supervisor.held
        obstacles = self._collect_traffic()
        states = {sid: s for sid, link in self.links.items() if (s := link.state) is not None}
        output = self.controller.step(now, states, obstacles)
        self.last_output = output
        for sid, link in self.links.items():
            if not self.config.ftc and sid not in self._ftc_sent and link.link_ok:
                link.send_param_set("FTC_MRAC_EN", 0.0)
                self._ftc_sent.add(sid)
            cmd = output.commands.get(sid)
            link.set_command(cmd if sid in states and not held else None)
            link.update(now)
        self._inject_faults()
        for sid, diag in output.diagnostics.items():
            was = self._avoiding.get(sid, False)
            if diag.avoidance_active != was:
                self._avoiding[sid] = diag.avoidance_active
                self._event(
                    {
                        "event": "avoidance_start" if diag.avoidance_active else "avoidance_end",
                        "sysid": sid,
                        "against": diag.against,
                        "closest_m": round(diag.closest_m, 3)
                        if math.isfinite(diag.closest_m)
                        else None,
                    }
                )
        self._log_rows(output, states)
        if self.supervisor.active and now >= self._next_publish_s - 1e-9:
            self.supervisor.publish(output, states)
            self._next_publish_s = now + 1.0 / self.config.publish_hz

    def _log_rows(self, output: ControllerOutput, states: Mapping[int, Any]) -> None:
        now = self._now_s
        for sid, link in self.links.items():
            state = states.get(sid)
            if state is None:
                continue
            diag = output.diagnostics.get(sid)
            cmd = output.commands.get(sid)
            self.timeseries.write(
                TimeseriesRow(
                    time_s=now,
                    sysid=sid,
                    role="leader" if diag is None else "follower",
                    north_m=state.north_m,
                    east_m=state.east_m,
                    down_m=state.down_m,
                    heading_rad=state.heading_rad,
                    speed_mps=state.speed_mps,
                    bank_rad=state.bank_rad,
                    turn_rate_rps=state.turn_rate_rps,
                    e_f_m=None if diag is None else diag.e_f_m,
                    e_l_m=None if diag is None else diag.e_l_m,
                    v_star_mps=None if diag is None else diag.v_star_mps,
                    omega_star_rps=None if diag is None else diag.omega_star_rps,
                    v_v_mps=None if diag is None else diag.v_v_mps,
                    omega_v_rps=None if diag is None else diag.omega_v_rps,
                    v_cmd_mps=cmd.speed_mps if cmd is not None else math.nan,
                    omega_cmd_rps=cmd.turn_rate_rps if cmd is not None else math.nan,
                    avoiding=int(diag is not None and diag.avoidance_active),
                    fault="+".join(sorted(self.active_faults.get(sid, ()))),
                    mode=link.mode.name if link.mode is not None else "",
                    armed=int(link.armed),
                    link_ok=int(link.link_ok),
                )
            )

    # --- the loop ----------------------------------------------------------

    def run(self, should_stop: Callable[[], bool] = lambda: False) -> ManagerResult:
        """Fly the scenario to its duration (or until ``should_stop()``); close outputs."""
        duration_s = self.config.duration_s or self.scenario.info.duration_s
        n_ticks = round(duration_s * 1000.0 / self.tick_ms)
        start_wall = wall_s()
        ticks = 0
        try:
            self.supervisor.start()
            if self.config.lockstep:
                ticks = self._run_lockstep(n_ticks, should_stop)
            else:
                ticks = self._run_realtime(n_ticks, should_stop)
        finally:
            self.close()
        lost = sorted(self._was_lost)
        return ManagerResult(
            ticks=ticks,
            time_s=self._now_s,
            wall_s=wall_s() - start_wall,
            events=self.events.events,
            vehicles_lost=lost,
            missed_steps=dict(self.missed_steps),
            counters={sid: link.counters.as_dict() for sid, link in self.links.items()},
        )

    def _run_lockstep(self, n_ticks: int, should_stop: Callable[[], bool]) -> int:
        ticks = 0
        for k in range(n_ticks + 1):
            if should_stop():
                break
            t_ms = k * self.tick_ms
            self.lockstep_clock.advance_to_ms(t_ms)
            self._now_s = self.lockstep_clock.now_s()
            for _sid, link in self._participants():
                link.poll_filters(self._now_s)
                link.send_system_time(t_ms)
            self._wait_done(t_ms)
            self._tick()
            ticks += 1
        return ticks

    def _run_realtime(self, n_ticks: int, should_stop: Callable[[], bool]) -> int:
        clock = WallClock()
        self.wall_clock = clock
        ticks = 0
        fds = [link for _sid, link in self._participants()]
        for k in range(n_ticks + 1):
            if should_stop():
                break
            due_s = k * self.tick_ms / 1000.0
            # Read telemetry as it comes until the tick is due (bounded by the tick period).
            while True:
                remaining = due_s - clock.now_s()
                if remaining <= 0.0:
                    break
                try:
                    readable, _, _ = select.select(fds, [], [], remaining)
                except InterruptedError:
                    continue
                self._now_s = clock.now_s()
                for link in readable:
                    link.receive(self._now_s)
            self._now_s = due_s
            for _sid, link in self._participants():
                link.poll_filters(self._now_s)
            self._receive_all()
            if self.traffic_link is not None:
                self.traffic_link.update(self._now_s)
            self._tick()
            for _sid, link in self._participants():
                link.flush()
            ticks += 1
        return ticks

    def close(self) -> None:
        """Close links and outputs (idempotent)."""
        self.supervisor.close()
        for _sid, link in self._participants():
            link.flush()
            link.close()
        self.timeseries.close()
        for tlog in self.tlogs.values():
            tlog.close()
        self.events.close()


__all__ = [
    "ACTUATOR_NAMES",
    "Bus",
    "Manager",
    "ManagerConfig",
    "ManagerError",
    "ManagerResult",
    "NoBus",
]
