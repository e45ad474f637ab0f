"""The ground loop: links -> FormationController -> links, outputs as it goes.

Lockstep (default): the manager is the clock master (docs/lockstep.md). Per
tick (default 20 Hz) it sends SYSTEM_TIME(T) to every participant (vehicles
and traffic source), waits for each one's "done at T"
(:class:`mavform.running.lockstep.StepBarrier`: bounded wall timeout; a
participant that misses it is reported and then waited for only briefly),
runs the outer loop (eq 2-13) on the latest telemetry, sends setpoints and
logs one timeseries row per vehicle (:class:`mavform.running.recording.TickRecorder`).
Real time: the same tick on :class:`mavlayer.clock.WallClock`.

Scheduled ``[[fault]]`` entries travel the real path: PARAM_SET of
``FTC_STUCK_DEG`` then ``MAV_CMD_INJECT_FAILURE`` at ``at_s``. A ``bus``
(:class:`mavform.supervision.bus.Bus`; default none) is driven through
:class:`mavform.supervision.supervisor.Supervisor`, for which the manager is
the :class:`mavform.supervision.ports.GroundLoop`: state and formation at
``publish_hz``, events as they happen, operator commands applied at the
start of a tick (a lockstep run without commands is unchanged).

Wall time (step timeouts, the real-time pacing, tlog stamps of a real-time
run, the run's wall duration) comes from the ``clock`` passed in.
"""

from __future__ import annotations

import logging
import math
import select
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from pymavlink.dialects.v20 import common as mavlink2

from mavform.laws.controller import ControllerOutput
from mavform.laws.interface import OuterLoop, make_controller
from mavform.laws.signals import Obstacle, VehicleState
from mavform.link.connection import VehicleConnection, open_udp_connection
from mavform.link.local_frame import ScenarioFrame
from mavform.link.messages import TrafficReport
from mavform.link.session import SessionConfig, VehicleSession
from mavform.link.wire import DatagramFilter
from mavform.outputs.files import (
    LOCKSTEP_EPOCH_UNIX_S,
    EventLog,
    TimeseriesWriter,
    TlogWriter,
)
from mavform.running.lockstep import StepBarrier
from mavform.running.recording import TickRecorder
from mavform.scenario.loader import Scenario
from mavform.supervision.bus import Bus
from mavform.supervision.ports import LoopSettings
from mavform.supervision.supervisor import Supervisor
from mavlayer.clock import SYSTEM_CLOCK, HostClock, LockstepClock, WallClock
from mavlayer.codec import (
    MavlinkCodec,
    signing_timestamp_from_seconds,
    signing_timestamp_from_unix,
)
from mavlayer.errors import MavformError
from mavlayer.geodesy import Home
from mavlayer.keyfile import SecretKey
from mavlayer.profile import GCS_COMPID, GCS_SYSID, TRAFFIC_SYSID, actuator_instance

log = logging.getLogger(__name__)


class ManagerError(MavformError):
    """The ground loop cannot start or continue."""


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
    traffic_step_ms: int = 200
    """Lockstep: step the traffic source only at multiples of this (0: every tick).

    200 ms is sim_vehicle.traffic's ADSB_VEHICLE period (5 Hz, reports at multiples of
    it): every report still arrives at the tick it falls due, with the same
    content, while the source sleeps through the ticks in between. A
    non-multiple of the tick is rounded up to one.
    """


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
    """One scenario's ground loop over MAVLink links to its participants.

    About twenty members, one job (the tick): waiting for the participants is
    :class:`~mavform.running.lockstep.StepBarrier`'s, the records
    :class:`~mavform.running.recording.TickRecorder`'s, supervision the
    :class:`~mavform.supervision.supervisor.Supervisor`'s; the public members
    left are the :class:`~mavform.supervision.ports.GroundLoop` interface.
    """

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
        controller: OuterLoop | None = None,
        signing_key: SecretKey | None = None,
        clock: HostClock = SYSTEM_CLOCK,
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
        self.out_dir = out_dir
        self._clock = clock
        # The scenario's [law]: the paper's FormationController, or a user's class.
        self.controller = controller or make_controller(scenario, avoidance=cfg.avoidance)
        self.lockstep_clock = LockstepClock()
        self.wall_clock: WallClock | None = None
        self._now_s = 0.0
        home = Home(scenario.home.lat_deg, scenario.home.lon_deg, scenario.home.alt_m)
        frame = ScenarioFrame(home)
        self.events = EventLog(out_dir / "events.jsonl")
        self.timeseries = TimeseriesWriter(out_dir / "timeseries.csv")
        epoch = LOCKSTEP_EPOCH_UNIX_S if cfg.lockstep else clock.unix_s()
        self.tlogs: dict[int, TlogWriter] = {}
        self.sessions: dict[int, VehicleSession] = {}
        """The MAVLink session with each vehicle, by sysid."""
        connections: dict[int, VehicleConnection] = {}
        self._link_events: list[dict[str, object]] = []
        """Link events since the last tick, logged in sysid order (arrival order varies)."""
        for sysid in scenario.sysids:
            host, port = vehicles[sysid]
            sink = None
            if cfg.tlogs:
                tlog = TlogWriter(out_dir / f"vehicle-{sysid}.tlog", epoch)
                self.tlogs[sysid] = tlog
                sink = tlog.write
            kwargs: dict[str, Any] = {}
            if filter_factory is not None:
                kwargs["tx_filter"], kwargs["rx_filter"] = filter_factory(sysid, self.now_s)
            if signing_key is not None:
                kwargs["codec"] = self._signing_codec(signing_key)
            conn = open_udp_connection(
                SessionConfig(
                    sysid,
                    home,
                    profile=cfg.profile,
                    setpoint_rate_hz=cfg.tick_hz,
                    map_vehicle_clock=not cfg.lockstep,
                ),
                host,
                port,
                frame_sink=sink,
                event_sink=self._link_events.append,
                frame=frame,
                **kwargs,
            )
            connections[sysid] = conn
            self.sessions[sysid] = conn.session
        self.traffic_session: VehicleSession | None = None
        traffic_conn: VehicleConnection | None = None
        if traffic is not None:
            traffic_kwargs: dict[str, Any] = {}
            if signing_key is not None:
                # The traffic source signs too (and refuses unsigned step requests).
                traffic_kwargs["codec"] = self._signing_codec(signing_key)
            traffic_conn = open_udp_connection(
                SessionConfig(TRAFFIC_SYSID, home, fly=False),
                traffic[0],
                traffic[1],
                event_sink=None,
                frame=frame,
                **traffic_kwargs,
            )
            self.traffic_session = traffic_conn.session
        self._traffic: dict[int, TrafficReport] = {}
        self._faults_done: set[int] = set()
        self._clears_done: set[int] = set()
        self.active_faults: dict[int, set[str]] = {}
        """Actuators stuck per vehicle (scheduled and operator faults)."""
        self._was_lost: set[int] = set()
        self._ftc_sent: set[int] = set()
        self._next_publish_s = 0.0
        self.last_output: ControllerOutput | None = None
        self._to_record: tuple[float, ControllerOutput, dict[int, VehicleState]] | None = None
        self._recorder = TickRecorder(
            self.timeseries, self.sessions, self.active_faults, self._event
        )
        self._barrier = StepBarrier(
            cfg.step_timeout_s,
            cfg.lagging_timeout_s,
            clock,
            lambda sid, t_ms: self._event({"event": "missed_step", "sysid": sid, "t_ms": t_ms}),
        )
        self._vehicle_plist: list[tuple[int, VehicleConnection]] = list(connections.items())
        self._plist = list(self._vehicle_plist)
        if traffic_conn is not None:
            self._plist.append((TRAFFIC_SYSID, traffic_conn))
        step = max(0, cfg.traffic_step_ms)
        self._traffic_every_ms = -(-step // self.tick_ms) * self.tick_ms if step else 0
        self._polled = [conn.session for _sid, conn in self._plist if conn.session.delays]
        self.supervisor = Supervisor(
            self,
            bus,
            LoopSettings(
                lockstep=cfg.lockstep,
                tick_hz=cfg.tick_hz,
                publish_hz=cfg.publish_hz,
                profile=cfg.profile,
                avoidance=cfg.avoidance,
                ftc=cfg.ftc,
            ),
            clock=clock,
        )

    # --- signing -----------------------------------------------------------

    def _signing_codec(self, key: SecretKey) -> MavlinkCodec:
        """A GCS codec that signs everything it sends and refuses unsigned input but HEARTBEAT.

        Signing timestamps come from simulation time in lockstep (deterministic
        runs), from the host's Unix time in real time. The traffic source's link
        signs with the same key.
        """
        if self.config.lockstep:
            stamp = signing_timestamp_from_seconds(self.now_s)
        else:
            stamp = signing_timestamp_from_unix(self._clock.unix_s)
        codec = MavlinkCodec(GCS_SYSID, GCS_COMPID, timestamp_fn=stamp)
        codec.setup_signing(
            key.reveal(),
            sign_outgoing=True,
            allow_unsigned_callback=lambda msgid: msgid == mavlink2.MAVLINK_MSG_ID_HEARTBEAT,
        )
        return codec

    # --- the ground loop as supervision sees it ------------------------------

    def now_s(self) -> float:
        """The manager's simulation time, s."""
        return self._now_s

    @property
    def vehicles_lost(self) -> set[int]:
        """Vehicles whose link was lost at some point so far."""
        return self._was_lost

    @property
    def missed_steps(self) -> dict[int, int]:
        """Lockstep steps each participant missed so far, by sysid."""
        return self._barrier.missed_steps

    def record_event(self, event: Mapping[str, object], *, publish: bool = True) -> None:
        """Log one event in events.jsonl (and publish it on the bus unless ``publish`` is False)."""
        self._event(dict(event), publish=publish)

    def send_fault(self, sysid: int, actuator: str, stuck_deg: float | None) -> None:
        """Stick ``actuator`` of vehicle ``sysid`` over MAVLink (eq 5; None: where it is)."""
        link = self.sessions[sysid]
        stuck = math.nan if stuck_deg is None else stuck_deg
        link.send_param_set("FTC_STUCK_DEG", stuck)
        link.inject_failure(actuator_instance(actuator), stuck=True)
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
        self.sessions[sysid].inject_failure(actuator_instance(actuator), stuck=False)
        self.active_faults.get(sysid, set()).discard(actuator)
        self._event({"event": "fault_cleared", "sysid": sysid, "actuator": actuator})

    # --- events ------------------------------------------------------------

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

    def _flush_link_events(self) -> None:
        """Log the links' events in sysid order (stable), so lockstep logs are reproducible."""
        events = self._link_events
        if events:
            batch = sorted(events, key=lambda e: int(e.get("sysid", 0)))  # type: ignore[call-overload]
            events.clear()
            for event in batch:
                self._event(event)

    # --- one tick ----------------------------------------------------------

    def _stepped(self, t_ms: int) -> list[tuple[int, VehicleConnection]]:
        """The participants stepped at ``t_ms``: every vehicle; the traffic source at its rate."""
        every = self._traffic_every_ms
        if self.traffic_session is None or every <= 0 or t_ms % every == 0:
            return self._plist
        return self._vehicle_plist

    def _collect_traffic(self) -> list[Obstacle]:
        for _sid, conn in self._plist:
            traffic = conn.session.traffic
            for report in traffic:
                self._traffic[report.icao] = report
            traffic.clear()
        now = self._now_s
        for icao in [
            i for i, r in self._traffic.items() if now - r.time_s > self.config.traffic_stale_s
        ]:
            del self._traffic[icao]
        return [r.obstacle_at(now) for _i, r in sorted(self._traffic.items())]

    def _inject_faults(self) -> None:
        now = self._now_s
        for k, fault in enumerate(self.scenario.faults):
            if fault.sysid not in self.sessions:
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

    def _tick(self) -> None:
        now = self._now_s
        self._flush_link_events()
        self.supervisor.before_tick()  # operator commands only at tick boundaries
        held = self.supervisor.held
        obstacles = self._collect_traffic()
        states = {sid: s for sid, link in self.sessions.items() if (s := link.state) is not None}
        output = self.controller.step(now, states, obstacles)
        self.last_output = output
        for sid, link in self.sessions.items():
            if not self.config.ftc and sid not in self._ftc_sent and link.link_ok:
                link.send_param_set("FTC_MRAC_EN", 0.0)
                self._ftc_sent.add(sid)
            cmd = output.commands.get(sid)
            link.set_command(cmd if sid in states and not held else None)
            link.update(now)
        self._flush_link_events()
        self._inject_faults()
        self._to_record = (now, output, states)

    def _record(self) -> None:
        """The last tick's avoidance events, timeseries rows and bus publishing.

        In lockstep this runs right after the next SYSTEM_TIME went out, while the
        participants step; nothing it reads changes before the next wait.
        """
        if self._to_record is None:
            return
        now, output, states = self._to_record
        self._to_record = None
        current = self._now_s
        self._now_s = now  # events, rows and payloads carry the tick's own time
        try:
            self._recorder.record(now, output, states)
            if self.supervisor.active and now >= self._next_publish_s - 1e-9:
                self.supervisor.publish(output, states)
                self._next_publish_s = now + 1.0 / self.config.publish_hz
        finally:
            self._now_s = current

    # --- the loop ----------------------------------------------------------

    def run(self, should_stop: Callable[[], bool] = lambda: False) -> ManagerResult:
        """Fly the scenario to its duration (or until ``should_stop()``); close outputs."""
        duration_s = self.config.duration_s or self.scenario.info.duration_s
        n_ticks = round(duration_s * 1000.0 / self.tick_ms)
        start_wall = self._clock.monotonic_s()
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
            wall_s=self._clock.monotonic_s() - start_wall,
            events=self.events.events,
            vehicles_lost=lost,
            missed_steps=dict(self.missed_steps),
            counters={sid: s.counters.as_dict() for sid, s in self.sessions.items()},
        )

    def _run_lockstep(self, n_ticks: int, should_stop: Callable[[], bool]) -> int:
        ticks = 0
        polled = self._polled
        for k in range(n_ticks + 1):
            if should_stop():
                break
            t_ms = k * self.tick_ms
            self.lockstep_clock.advance_to_ms(t_ms)
            now_s = self._now_s = self.lockstep_clock.now_s()
            for link in polled:
                link.poll_filters(now_s)
            stepped = self._stepped(t_ms)
            for _sid, conn in stepped:
                conn.session.send_system_time(t_ms)
            # The last tick's records are written while the participants step.
            self._record()
            self._recorder.write_rows()
            self._barrier.wait(t_ms, stepped, now_s)
            self._tick()
            ticks += 1
        self._record()
        self._recorder.write_rows()
        return ticks

    def _run_realtime(self, n_ticks: int, should_stop: Callable[[], bool]) -> int:
        clock = WallClock(self._clock.monotonic_s)
        self.wall_clock = clock
        ticks = 0
        fds = [conn for _sid, conn in self._plist]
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
                for conn in readable:
                    conn.receive(self._now_s)
            self._now_s = due_s
            for _sid, conn in self._plist:
                conn.session.poll_filters(self._now_s)
            for _sid, conn in self._plist:
                conn.receive(self._now_s)
            if self.traffic_session is not None:
                self.traffic_session.update(self._now_s)
            self._tick()
            for _sid, conn in self._plist:
                conn.session.flush()
            self._record()
            self._recorder.write_rows()
            ticks += 1
        return ticks

    def close(self) -> None:
        """Close links and outputs (idempotent)."""
        self._flush_link_events()
        if not self.timeseries.closed:
            self._record()
            self._recorder.write_rows()
        self.supervisor.close()
        for _sid, conn in self._plist:
            conn.session.flush()
            conn.close()
        self.timeseries.close()
        for tlog in self.tlogs.values():
            tlog.close()
        self.events.close()


__all__ = [
    "Manager",
    "ManagerConfig",
    "ManagerError",
    "ManagerResult",
]
