"""The ground loop: links -> FormationController -> links, outputs as it goes.

Lockstep (default): the manager is the clock master (docs/lockstep.md). Per
tick (default 20 Hz) it sends SYSTEM_TIME(T) to every participant (vehicles
and traffic source), waits for each one's "done at T"
(:class:`mavform.running.lockstep.StepBarrier`: bounded wall timeout; a
participant that misses it is reported and then waited for only briefly),
runs the outer loop (eq 2-13) on the latest telemetry, sends setpoints and
logs one timeseries row per vehicle (:class:`mavform.running.recording.TickRecorder`).
Vehicles of one host may share its host channel (their transports are
:class:`mavform.link.host_channel.ChannelTransport`): the send loop then keeps
each host's datagrams and sends them as one right after that host's last
step request (docs/lockstep.md, "The host channel").
Real time: the same tick on :class:`mavlayer.clock.WallClock`; a host channel is
waited on once and read whole, and each host's setpoints of a tick go as one
datagram. Vehicle clock
(``vehicle_clock``, for autopilots without external lockstep that may run
faster than real time, ArduPilot SITL with ``--speedup``): the same tick on
the fleet's time, the slowest live vehicle's own clock
(:class:`mavform.running.fleet_clock.FleetClock`); the traffic source is
then a lockstep participant stepped at fleet time without being waited for.
A run whose vehicles outlive it (``hand_back``) leaves each in its dialect's
hold mode at the end (PX4 AUTO.LOITER, ArduPlane LOITER).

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

import contextlib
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
from mavform.link.connection import VehicleConnection, open_connection, open_udp_connection
from mavform.link.dialects import Dialect
from mavform.link.endpoints import LinkEndpoint
from mavform.link.host_channel import ChannelTransport, HostChannel, channel_of
from mavform.link.local_frame import ScenarioFrame
from mavform.link.messages import TrafficReport, resolve_positions
from mavform.link.session import SessionConfig, VehicleSession
from mavform.link.transport import DatagramTransport
from mavform.link.wire import DatagramFilter
from mavform.outputs.files import (
    LOCKSTEP_EPOCH_UNIX_S,
    EventLog,
    TimeseriesWriter,
    TlogWriter,
    timeseries_columns,
)
from mavform.outputs.rows_process import wants_rows_process
from mavform.running.fleet_clock import FleetClock
from mavform.running.gcs_router import GcsRouter, ModeCommand
from mavform.running.lockstep import StepBarrier
from mavform.running.options import TlogChoice, wants_tlog
from mavform.running.readiness import Readiness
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
from mavlayer.heap import frozen_setup
from mavlayer.keyfile import SecretKey
from mavlayer.profile import GCS_COMPID, GCS_SYSID, TRAFFIC_SYSID, actuator_instance
from mavlayer.spin import spin_wait

log = logging.getLogger(__name__)


MAX_CHANNEL_DATAGRAMS_PER_READ = 64
"""Channel datagrams read at one wake-up of the real-time loop at most (a host sends one a
step, 5 a tick at 20 Hz): what is left waits for the next wake-up, which comes at once."""


def newest_due_tick(k: int, now_s: float, tick_ms: int, max_lag_s: float, n_ticks: int) -> int:
    """The tick to run when tick ``k`` is due and the clock reads ``now_s``.

    ``k`` itself unless the loop is more than ``max_lag_s`` behind; then the
    newest tick already due (at most ``n_ticks``): a manager starved of CPU
    skips stale ticks instead of replaying them late, so its setpoints are
    computed from the newest telemetry and the vehicles never time out
    waiting for ticks it could not catch up.
    """
    due_s = k * tick_ms / 1000.0
    if now_s - due_s <= max_lag_s:
        return k
    return max(k, min(n_ticks, math.floor(now_s * 1000.0 / tick_ms)))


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
    tlogs: TlogChoice = True
    """Write vehicle-<sysid>.tlog files: for every vehicle, none, or these sysids."""
    timeseries_rate_hz: float | None = None
    """Rows per second in timeseries.csv (None: every tick); rounded to a whole number of
    ticks between rows."""
    rows_process: bool | None = None
    """Format timeseries.csv's rows in a child process (None: from
    :data:`~mavform.outputs.rows_process.ROWS_PROCESS_MIN_VEHICLES` vehicles)."""
    vehicle_clock: bool = False
    """Pace the ticks by the vehicles' own clocks (with ``lockstep`` False)."""
    clock_rate_hz: float = 20.0
    """Vehicle clock: the SYSTEM_TIME rate asked of every vehicle, Hz."""
    sync_timeout_s: float = 30.0
    """Vehicle clock: wall time to wait for every vehicle's first reported time."""
    max_lag_s: float = 0.5
    """Real time and vehicle clock: a manager this far behind (starved of CPU) skips to the
    newest tick instead of replaying stale ones (a ``ticks_skipped`` event)."""
    hand_back: bool = False
    """At the end, ask every vehicle still flown for its dialect's hold mode (vehicles that
    outlive the run: attached, connected, ArduPilot SITL)."""
    hand_back_wait_s: float = 2.0
    """Wall time to wait for the hand-back ACKs."""
    pipeline: bool = False
    """Lockstep: the law runs while the vehicles step (``--pipeline``). The setpoints
    computed from the state at ``t_j`` go out with the step request to ``t_(j+2)``, so they
    are flown from ``t_(j+1)``: one tick of uplink delay, as a radio link has, instead of
    none (docs/lockstep.md, "Pipelined lockstep"). Deterministic like the default."""
    spin_s: float = 0.0
    """Lockstep: spin up to this long before blocking in the step barrier's ``poll``, while
    the machine has a core free (:mod:`mavlayer.spin`); 0: block at once."""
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
    tick_wall_s: list[float] = field(default_factory=list)
    """Lockstep: each tick's wall duration; real time: each tick's lateness (s)."""
    barrier_wakeups: int = 0
    """Lockstep: the step barrier's wake-ups (poll returns) over the run."""
    phase_wall_s: dict[str, float] = field(default_factory=dict)
    """Lockstep: wall time in each part of the ticks, summed: ``request``, ``records``,
    ``blocked``, ``reading``, ``tick`` (:data:`LOCKSTEP_PHASES`, the wait split in two)."""
    requests_in_flight: int = 1
    """Lockstep: step requests out at once (2: pipelined with :meth:`Manager.two_in_flight`)."""
    rows_process: bool = False
    """timeseries.csv's rows were formatted by a child process."""
    ticks_skipped: int = 0
    """Real time: ticks not flown because the manager fell more than ``max_lag_s`` behind."""
    state_age_s: list[float] = field(default_factory=list)
    """Real time: per tick, the age of the oldest state the law flew on, over the vehicles
    whose link is up (the tick's time minus the state's, s; negative when the tick ran late)."""
    spin: dict[str, int] | None = None
    """Lockstep with ``spin_s``: the barrier's waits, spins, spins that caught the datagram,
    and the guard's looks at the machine (busy ones apart); None: it blocked at once."""


LOCKSTEP_PHASES = ("request", "records", "wait", "tick")
"""The parts of a lockstep tick, in the exact loop's order: the step requests out, the
last tick's records, the barrier's wait (blocked in ``poll``, or reading and decoding
what came), the tick (the law, the setpoints). metrics.json ``ticks.phases_ms``."""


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
        vehicles: Mapping[int, tuple[str, int] | LinkEndpoint | DatagramTransport],
        out_dir: Path,
        *,
        traffic: tuple[str, int] | DatagramTransport | None = None,
        config: ManagerConfig | None = None,
        bus: Bus | None = None,
        filter_factory: FilterFactory | None = None,
        controller: OuterLoop | None = None,
        signing_key: SecretKey | None = None,
        clock: HostClock = SYSTEM_CLOCK,
        dialects: Mapping[int, str] | None = None,
        gcs_router: GcsRouter | None = None,
        clock_governor: Callable[[FleetClock, Mapping[int, VehicleSession]], None] | None = None,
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
        # The protected law's look-ahead columns follow the contract's (the paper's law
        # and a user's law write the contract's columns alone).
        law = scenario.avoidance.law if scenario.law.is_paper else "paper"
        rows_process = wants_rows_process(cfg.rows_process, len(scenario.sysids))
        self.timeseries = TimeseriesWriter(
            out_dir / "timeseries.csv", columns=timeseries_columns(law), process=rows_process
        )
        epoch = LOCKSTEP_EPOCH_UNIX_S if cfg.lockstep else clock.unix_s()
        self.tlogs: dict[int, TlogWriter] = {}
        self.sessions: dict[int, VehicleSession] = {}
        """The MAVLink session with each vehicle, by sysid."""
        connections: dict[int, VehicleConnection] = {}
        self._link_events: list[dict[str, object]] = []
        """Link events since the last tick, logged in sysid order (arrival order varies)."""
        for sysid in scenario.sysids:
            where = vehicles[sysid]
            sink = None
            if wants_tlog(cfg.tlogs, sysid):
                tlog = TlogWriter(out_dir / f"vehicle-{sysid}.tlog", epoch)
                self.tlogs[sysid] = tlog
                sink = tlog.write
            kwargs: dict[str, Any] = {}
            if filter_factory is not None:
                kwargs["tx_filter"], kwargs["rx_filter"] = filter_factory(sysid, self.now_s)
            if signing_key is not None:
                kwargs["codec"] = self._signing_codec(signing_key)
            session_config = SessionConfig(
                sysid,
                home,
                profile=cfg.profile,
                setpoint_rate_hz=cfg.tick_hz,
                map_vehicle_clock=not cfg.lockstep and not cfg.vehicle_clock,
                clock_rate_hz=cfg.clock_rate_hz if cfg.vehicle_clock else 0.0,
                dialect=(dialects or {}).get(sysid),
            )
            kwargs.update(frame_sink=sink, event_sink=self._link_events.append, frame=frame)
            if isinstance(where, LinkEndpoint):
                conn = open_connection(session_config, where, clock=clock, **kwargs)
            elif isinstance(where, tuple):
                conn = open_udp_connection(session_config, where[0], where[1], **kwargs)
            else:  # a transport already open (ArduPilot SITL after its pre-flight)
                session = VehicleSession(session_config, where.send, **kwargs)
                conn = VehicleConnection(session, where, stream=getattr(where, "stream", False))
            connections[sysid] = conn
            self.sessions[sysid] = conn.session
        self.traffic_session: VehicleSession | None = None
        traffic_conn: VehicleConnection | None = None
        if traffic is not None:
            traffic_kwargs: dict[str, Any] = {}
            if signing_key is not None:
                # The traffic source signs too (and refuses unsigned step requests).
                traffic_kwargs["codec"] = self._signing_codec(signing_key)
            traffic_config = SessionConfig(TRAFFIC_SYSID, home, fly=False)
            if isinstance(traffic, tuple):
                traffic_conn = open_udp_connection(
                    traffic_config,
                    traffic[0],
                    traffic[1],
                    event_sink=None,
                    frame=frame,
                    **traffic_kwargs,
                )
            else:  # flown by a vehicle host: its host channel's transport for sysid 254
                traffic_session = VehicleSession(
                    traffic_config, traffic.send, event_sink=None, frame=frame, **traffic_kwargs
                )
                traffic_conn = VehicleConnection(traffic_session, traffic)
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
        every = 1
        if cfg.timeseries_rate_hz is not None:
            if not cfg.timeseries_rate_hz > 0.0:
                raise ManagerError(f"timeseries rate must be > 0 Hz: {cfg.timeseries_rate_hz}")
            every = max(1, round(cfg.tick_hz / cfg.timeseries_rate_hz))
        self._recorder = TickRecorder(
            self.timeseries, self.sessions, self.active_faults, self._event, every_ticks=every
        )
        self._barrier = StepBarrier(
            cfg.step_timeout_s,
            cfg.lagging_timeout_s,
            clock,
            lambda sid, t_ms: self._event({"event": "missed_step", "sysid": sid, "t_ms": t_ms}),
            spin=spin_wait(cfg.spin_s if cfg.lockstep else 0.0, clock.monotonic_s),
        )
        self._vehicle_plist: list[tuple[int, VehicleConnection]] = list(connections.items())
        self._plist = list(self._vehicle_plist)
        if traffic_conn is not None:
            self._plist.append((TRAFFIC_SYSID, traffic_conn))
        if cfg.lockstep and filter_factory is None and signing_key is None:
            # Unsigned, unimpaired vehicles on a host channel: one step block per host a tick,
            # not a SYSTEM_TIME pair per vehicle (mavlayer.host_step, docs/lockstep.md).
            for _sid, conn in self._vehicle_plist:
                channel = channel_of(conn.transport)
                if channel is not None:
                    channel.host_step = True
        self._send_plans = {
            id(plist): _send_plan(plist) for plist in (self._plist, self._vehicle_plist)
        }
        """Per list of stepped participants: the host channels it uses, and after which
        participant's step request each channel is flushed (its last vehicle's)."""
        self.gcs_router = gcs_router
        """The fleet's one GCS port (``--gcs-out``), or None."""
        self.clock_governor = clock_governor
        """Vehicle clock: called every tick with the fleet clock and the sessions (keeps
        independent simulators' clocks together, mavform.running.ardupilot_sitl)."""
        self.max_clock_spread_s = 0.0
        """Vehicle clock: the largest lead of one vehicle's clock on the fleet's, s."""
        self.tick_wall_s: list[float] = []
        """Per tick, wall time: in lockstep its duration (step requests out to setpoints
        out), in real time how late it started (tick_stats in metrics.json)."""
        self.ticks_skipped = 0
        """Real time: ticks not flown, the manager more than ``max_lag_s`` behind."""
        self.state_age_s: list[float] = []
        """Real time: per tick, the oldest live state's age (:attr:`ManagerResult.state_age_s`)."""
        self.phase_wall_s = dict.fromkeys(LOCKSTEP_PHASES, 0.0)
        """Lockstep: wall time in each phase of the ticks so far, s (``blocked`` and
        ``reading`` split the barrier's wait)."""
        self._gcs_commands: list[ModeCommand] = []
        if gcs_router is not None:
            self._wire_router(gcs_router)
        step = max(0, cfg.traffic_step_ms)
        self._traffic_every_ms = -(-step // self.tick_ms) * self.tick_ms if step else 0
        self._polled = [conn.session for _sid, conn in self._plist if conn.session.delays]
        self._uplink_delay_s = self.tick_ms / 1000.0 if cfg.lockstep and cfg.pipeline else 0.0
        """What the manager sends is flown this much later than the state it acted on."""
        self._requests_in_flight = 1
        """Lockstep step requests out at once (set by the pipelined loop)."""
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

    # --- the GCS port --------------------------------------------------------

    def _wire_router(self, router: GcsRouter) -> None:
        """Every link's traffic to the GCS; GCS frames to the links; mode commands to us."""
        for sid, conn in self._plist:
            conn.tap = router.tap(sid)
            if sid == TRAFFIC_SYSID:
                continue
            router.add_vehicle(sid, conn.send_raw, _dialect_of(conn.session))
        router.set_commanded(lambda sid: not self.sessions[sid].released)
        router.on_mode_command = self._gcs_commands.append

    def _apply_gcs_commands(self) -> None:
        """A GCS changed a vehicle's mode: report it and obey (stop commanding it until resumed).

        A command back to the dialect's control mode (OFFBOARD, GUIDED) hands the
        vehicle back to the manager at once.
        """
        commands, self._gcs_commands[:] = list(self._gcs_commands), []
        for cmd in commands:
            session = self.sessions.get(cmd.sysid)
            if session is None:
                continue
            event: dict[str, object] = {"sysid": cmd.sysid, "command": cmd.command}
            if cmd.mode is not None:
                event["mode"] = cmd.mode
            if cmd.to_control:
                if session.released:
                    session.resume()
                    if cmd.sysid in self.controller.follower_sysids:
                        self.controller.reset_follower(cmd.sysid)
                    self._event({"event": "gcs_resume", **event})
                continue
            if not session.released:
                session.release()
            self._event({"event": "gcs_mode_change", **event})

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

    def send_fault(
        self, sysid: int, actuator: str, stuck_deg: float | None, time_s: float | None = None
    ) -> None:
        """Stick ``actuator`` of vehicle ``sysid`` over MAVLink (eq 5; None: where it is).

        ``time_s``: when it takes effect, for the event (default: now)."""
        link = self.sessions[sysid]
        stuck = math.nan if stuck_deg is None else stuck_deg
        link.send_param_set("FTC_STUCK_DEG", stuck)
        link.inject_failure(actuator_instance(actuator), stuck=True)
        self.active_faults.setdefault(sysid, set()).add(actuator)
        self.controller.report_fault(sysid, True)
        self._event(
            {
                "event": "fault_injected",
                "sysid": sysid,
                "actuator": actuator,
                "stuck_deg": stuck_deg,
                "time_s": self._now_s if time_s is None else time_s,
            }
        )

    def send_fault_clear(self, sysid: int, actuator: str, time_s: float | None = None) -> None:
        """Release ``actuator`` of vehicle ``sysid`` over MAVLink (``time_s``: as above)."""
        self.sessions[sysid].inject_failure(actuator_instance(actuator), stuck=False)
        self.active_faults.get(sysid, set()).discard(actuator)
        self.controller.report_fault(sysid, bool(self.active_faults.get(sysid)))
        self._event(
            {
                "event": "fault_cleared",
                "sysid": sysid,
                "actuator": actuator,
                "time_s": self._now_s if time_s is None else time_s,
            }
        )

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
        # Due when what this tick sends is flown (one tick on when pipelined), logged then.
        now = self._now_s + self._uplink_delay_s
        for k, fault in enumerate(self.scenario.faults):
            if fault.sysid not in self.sessions:
                continue
            if k not in self._faults_done and now >= fault.at_s - 1e-9:
                self._faults_done.add(k)
                self.send_fault(fault.sysid, fault.actuator, fault.stuck_deg, time_s=now)
            if (
                fault.clear_s is not None
                and k in self._faults_done
                and k not in self._clears_done
                and now >= fault.clear_s - 1e-9
            ):
                self._clears_done.add(k)
                self.send_fault_clear(fault.sysid, fault.actuator, time_s=now)

    def _tick(self) -> None:
        now = self._now_s
        self._flush_link_events()
        if self.gcs_router is not None:
            self.gcs_router.poll()
            self._apply_gcs_commands()
        self.supervisor.before_tick()  # operator commands only at tick boundaries
        held = self.supervisor.held
        obstacles = self._collect_traffic()
        resolve_positions(link.telemetry for link in self.sessions.values())  # one conversion
        states = {sid: s for sid, link in self.sessions.items() if (s := link.state) is not None}
        output = self.controller.step(now, states, obstacles)
        self.last_output = output
        for sid, link in self.sessions.items():
            if not self.config.ftc and sid not in self._ftc_sent and link.link_ok:
                link.send_param_set("FTC_MRAC_EN", 0.0)
                self._ftc_sent.add(sid)
            cmd = output.commands.get(sid)
            link.set_command(cmd if sid in states and not held and not link.released else None)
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
            if self.supervisor.active:
                if now >= self._next_publish_s - 1e-9:
                    self.supervisor.publish(output, states)
                    self._next_publish_s = now + 1.0 / self.config.publish_hz
                else:
                    self.supervisor.publish_next()  # a big fleet's states, spread over the period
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
            with frozen_setup():
                if self.config.lockstep:
                    ticks = self._run_lockstep(n_ticks, should_stop)
                elif self.config.vehicle_clock:
                    ticks = self._run_vehicle_clock(n_ticks, should_stop)
                else:
                    ticks = self._run_realtime(n_ticks, should_stop)
        finally:
            try:
                if self.config.hand_back and not self.config.lockstep:
                    self._hand_back()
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
            tick_wall_s=list(self.tick_wall_s),
            barrier_wakeups=self._barrier.wakeups,
            phase_wall_s=self._phases(),
            requests_in_flight=self._requests_in_flight,
            rows_process=self.timeseries.process is not None,
            ticks_skipped=self.ticks_skipped,
            state_age_s=list(self.state_age_s),
            spin=None if self._barrier.spin is None else self._barrier.spin.report(),
        )

    def _phases(self) -> dict[str, float]:
        """:attr:`phase_wall_s` with the barrier's wait split into blocked and reading."""
        p = self.phase_wall_s
        blocked = self._barrier.blocked_s
        return {
            "request": p["request"],
            "records": p["records"],
            "blocked": blocked,
            "reading": max(0.0, p["wait"] - blocked),
            "tick": p["tick"],
        }

    def _write_records(self) -> None:
        """The last tick's records (:meth:`_record`), and the rows written out."""
        self._record()
        self._recorder.write_rows()

    def _send_step(
        self, k: int, at: int | None = None
    ) -> tuple[list[tuple[int, VehicleConnection]], float]:
        """Step request to tick ``k``'s time, with what the ticks queued, sent at tick ``at``
        (default ``k``: the clock is moved to it first); returns (stepped, the clock's time)."""
        t_ms = k * self.tick_ms
        sent_ms = t_ms if at is None else at * self.tick_ms
        self.lockstep_clock.advance_to_ms(sent_ms)
        now_s = self.lockstep_clock.now_s()
        for link in self._polled:
            link.poll_filters(now_s)
        stepped = self._stepped(t_ms)
        channels, plan = self._send_plans[id(stepped)]
        for channel in channels:
            channel.begin_batch()  # a host's vehicles' datagrams go as one
        for conn, by_host_block, flush_after in plan:
            if by_host_block:
                conn.session.flush()  # the tick's frames; the step is the host's block
            else:
                conn.session.send_system_time(t_ms, sent_ms)
            for channel in flush_after:
                if channel.host_step:
                    channel.queue_step(t_ms)
                channel.flush()
        return stepped, now_s

    def _run_lockstep(self, n_ticks: int, should_stop: Callable[[], bool]) -> int:
        if self.config.pipeline:
            return self._run_pipelined(n_ticks, should_stop)
        ticks = 0
        wall = self._clock.monotonic_s
        tick_wall = self.tick_wall_s
        phases = self.phase_wall_s
        for k in range(n_ticks + 1):
            if should_stop():
                break
            tick_start = wall()
            stepped, now_s = self._send_step(k)
            sent = wall()
            self._now_s = now_s
            self._write_records()  # the last tick's, while the participants step
            recorded = wall()
            self._barrier.wait(k * self.tick_ms, stepped, now_s)
            waited = wall()
            self._tick()
            done = wall()
            phases["request"] += sent - tick_start
            phases["records"] += recorded - sent
            phases["wait"] += waited - recorded
            phases["tick"] += done - waited
            tick_wall.append(done - tick_start)
            ticks += 1
        self._write_records()
        return ticks

    def two_in_flight(self) -> bool:
        """Pipelined lockstep may send the next step request before the last "done".

        Only where a second request cannot be mistaken for part of the first:
        every vehicle on a host channel (a host reads one channel datagram, one
        tick, then steps) or the traffic source (it serves each datagram as it
        comes), and no link delaying datagrams. A host reading its vehicles'
        own sockets drains them before it steps, and would merge two ticks.
        """
        if self._polled:
            return False
        return all(
            sid == TRAFFIC_SYSID or isinstance(conn.transport, ChannelTransport)
            for sid, conn in self._plist
        )

    def _run_pipelined(self, n_ticks: int, should_stop: Callable[[], bool]) -> int:
        """Lockstep with the law beside the vehicles' step (ManagerConfig.pipeline).

        Tick ``j``: wait for "done at t_j", run the law on that state; its
        setpoints leave with the request to ``t_(j+2)``. The request to
        ``t_(j+1)`` (the last tick's setpoints) goes out before the law runs,
        so the vehicles step while it runs; with :meth:`two_in_flight` it goes
        out before the wait, so the law's tick and the vehicles' step overlap
        whole. Either way the same requests carry the same setpoints, so the
        two schedules log the same bytes.
        """
        ticks = 0
        wall = self._clock.monotonic_s
        tick_wall = self.tick_wall_s
        phases = self.phase_wall_s
        early = self.two_in_flight()
        self._requests_in_flight = 2 if early else 1
        stepped_at = {0: self._send_step(0)[0]}
        for j in range(n_ticks + 1):
            if should_stop():
                break
            tick_start = wall()
            # The request to t_(j+1) is sent at t_j: the manager's clock stays the state's.
            if early and j < n_ticks:
                stepped_at[j + 1] = self._send_step(j + 1, at=j)[0]
            sent = wall()
            self.lockstep_clock.advance_to_ms(j * self.tick_ms)
            now_s = self.lockstep_clock.now_s()
            self._barrier.wait(j * self.tick_ms, stepped_at.pop(j), now_s)
            waited = wall()
            if not early and j < n_ticks:
                stepped_at[j + 1] = self._send_step(j + 1, at=j)[0]
            sent_late = wall()
            self._now_s = now_s
            self._write_records()  # the last tick's, while the vehicles step
            recorded = wall()
            self._tick()
            done = wall()
            phases["request"] += (sent - tick_start) + (sent_late - waited)
            phases["wait"] += waited - sent
            phases["records"] += recorded - sent_late
            phases["tick"] += done - recorded
            tick_wall.append(done - tick_start)
            ticks += 1
        self._write_records()
        return ticks

    def _realtime_sources(self) -> tuple[list[Any], dict[int, VehicleConnection]]:
        """What the real-time loop waits on: each connection on a socket of its own, each host
        channel once (its vehicles' connections by sysid beside), the GCS router."""
        sources: list[Any] = []
        on_channels: dict[int, VehicleConnection] = {}
        channels: dict[int, HostChannel] = {}
        for sid, conn in self._plist:
            transport = conn.transport
            if isinstance(transport, ChannelTransport):
                on_channels[sid] = conn
                channels.setdefault(id(transport.channel), transport.channel)
            else:
                sources.append(conn)
        sources += channels.values()
        if self.gcs_router is not None:
            sources.append(self.gcs_router)
        return sources, on_channels

    def _read_channel(
        self, channel: HostChannel, on_channels: Mapping[int, VehicleConnection], now_s: float
    ) -> None:
        """Every channel datagram waiting (bounded), then the blocks of each vehicle they
        carried, in order (the vehicles ``pump`` names, not every vehicle of the host)."""
        got: dict[int, None] = {}
        for _ in range(MAX_CHANNEL_DATAGRAMS_PER_READ):
            sids = channel.pump()
            if sids is None:
                break
            got.update(dict.fromkeys(sids))
        for sid in got:
            conn = on_channels.get(sid)
            if conn is not None:
                conn.receive(now_s, max_datagrams=channel.queued(sid))

    def _receive_from(
        self, source: Any, on_channels: Mapping[int, VehicleConnection], now_s: float
    ) -> None:
        """Read a ready source of the real-time loop: a host channel whole, or a connection."""
        if isinstance(source, HostChannel):
            self._read_channel(source, on_channels, now_s)
        else:
            source.receive(now_s)

    def _run_realtime(self, n_ticks: int, should_stop: Callable[[], bool]) -> int:
        clock = WallClock(self._clock.monotonic_s)
        self.wall_clock = clock
        ticks = 0
        tick_wall = self.tick_wall_s
        sources, on_channels = self._realtime_sources()
        router = self.gcs_router
        ready = Readiness(sources)
        k = 0
        while k <= n_ticks:
            if should_stop():
                break
            due_s = k * self.tick_ms / 1000.0
            newest = newest_due_tick(k, clock.now_s(), self.tick_ms, self.config.max_lag_s, n_ticks)
            if newest > k:
                self._skip_ticks(due_s, k, newest)
                k = newest
                due_s = k * self.tick_ms / 1000.0
            # Read telemetry as it comes until the tick is due (bounded by the tick period).
            ready.sync()
            while True:
                remaining = due_s - clock.now_s()
                if remaining <= 0.0:
                    break
                readable = ready.wait(remaining)
                self._now_s = clock.now_s()
                for source in readable:
                    if source is router:
                        assert router is not None
                        router.poll()  # routed now; mode commands wait for the tick
                    else:
                        self._receive_from(source, on_channels, self._now_s)
            self._now_s = due_s
            tick_wall.append(clock.now_s() - due_s)  # lateness of the tick
            for _sid, conn in self._plist:
                conn.session.poll_filters(self._now_s)
            for source in ready.wait(0.0):  # what came since the last wake-up
                if source is not router:
                    # Stamped when read, not at the tick's due time: a late tick reads
                    # telemetry that came after it was due, and a receive time earlier
                    # than the arrival would pull the vehicle-clock offset (the smallest
                    # receive - vehicle time seen, VehicleTelemetry) below the true one
                    # for the rest of the run: every later state stamped that much early
                    # and dead-reckoned that much too far.
                    self._receive_from(source, on_channels, clock.now_s())
            if self.traffic_session is not None:
                self.traffic_session.update(self._now_s)
            self._tick()
            self._note_state_age(due_s)
            self._flush_sessions()
            self._write_records()
            ticks += 1
            k += 1
        return ticks

    def _note_state_age(self, due_s: float) -> None:
        """The age at ``due_s`` of the oldest state the tick flew on, live links only."""
        if self._to_record is None:
            return
        sessions = self.sessions
        ages = [due_s - s.time_s for sid, s in self._to_record[2].items() if sessions[sid].link_ok]
        if ages:
            self.state_age_s.append(max(ages))

    def _skip_ticks(self, due_s: float, k: int, newest: int) -> None:
        """Count and log the ticks ``k`` (due at ``due_s``) up to ``newest`` (not included),
        skipped: the manager was too far behind."""
        self.ticks_skipped += newest - k
        self._event(
            {
                "event": "ticks_skipped",
                "from_s": round(due_s, 3),
                "to_s": round(newest * self.tick_ms / 1000.0, 3),
            }
        )

    def _run_vehicle_clock(self, n_ticks: int, should_stop: Callable[[], bool]) -> int:
        """Ticks at fleet time, the vehicles' own clock (see :mod:`mavform.running.fleet_clock`)."""
        wall = self._clock
        fleet = FleetClock(self.sessions, wall)
        fds: list[Any] = [conn for _sid, conn in self._plist]
        router = self.gcs_router
        if router is not None:
            fds.append(router)

        def read(timeout_s: float) -> None:
            try:
                readable, _, _ = select.select(fds, [], [], timeout_s)
            except InterruptedError:
                return
            for conn in readable:
                if conn is router:
                    router.poll()
                else:
                    conn.receive(self._now_s)

        # Every vehicle's clock first: fleet time 0 is "now" on each of them.
        deadline = wall.monotonic_s() + self.config.sync_timeout_s
        while fleet.unsynced():
            if wall.monotonic_s() > deadline:
                raise ManagerError(f"no clock from vehicles {fleet.unsynced()}")
            for session in self.sessions.values():
                session.update(0.0)  # heartbeat, stream requests, bring-up
                session.flush()
            read(0.05)
        fleet.sync()
        ticks = 0
        k = 0
        while k <= n_ticks:
            if should_stop():
                break
            due_s = k * self.tick_ms / 1000.0
            fleet_s = fleet.now_s()
            if fleet_s < due_s:
                if fleet.stalled():
                    raise ManagerError("the vehicles' clocks stopped (every link silent)")
                read(0.05)
                continue
            newest = newest_due_tick(k, fleet_s, self.tick_ms, self.config.max_lag_s, n_ticks)
            if newest > k:
                self._skip_ticks(due_s, k, newest)
                k = newest
                due_s = k * self.tick_ms / 1000.0
            self._now_s = due_s
            for _sid, conn in self._plist:
                conn.session.poll_filters(due_s)
                conn.receive(due_s)
            traffic = self.traffic_session
            if traffic is not None:
                traffic.update(due_s)
                t_ms = k * self.tick_ms
                if self._traffic_every_ms <= 0 or t_ms % self._traffic_every_ms == 0:
                    traffic.send_system_time(t_ms)  # it follows the fleet clock, unwaited
            self._tick()
            self.max_clock_spread_s = max(self.max_clock_spread_s, fleet.spread_s())
            if self.clock_governor is not None:
                self.clock_governor(fleet, self.sessions)
            self._flush_sessions()
            self._write_records()
            ticks += 1
            k += 1
        self._event({"event": "fleet_clock", "max_spread_s": round(self.max_clock_spread_s, 3)})
        return ticks

    def _hand_back(self) -> None:
        """Leave every vehicle still flown in its dialect's hold mode; wait (bounded) for ACKs."""
        asked: dict[int, int] = {}
        for sid, link in self.sessions.items():
            if link.link_ok and not link.released and link.dialect is not None:
                asked[sid] = len(link.acks)
                link.release()  # no setpoints, no retaking control: the autopilot has it
                link.request_mode(link.dialect.hand_back_role)
                link.flush()
        if not asked:
            return
        wall = self._clock
        deadline = wall.monotonic_s() + self.config.hand_back_wait_s
        done: set[int] = set()
        set_mode = mavlink2.MAV_CMD_DO_SET_MODE
        conns = [conn for _sid, conn in self._vehicle_plist]
        while len(done) < len(asked) and wall.monotonic_s() < deadline:
            with contextlib.suppress(InterruptedError):
                select.select(conns, [], [], 0.05)
            for sid, conn in self._vehicle_plist:
                conn.receive(self._now_s)
                acks = conn.session.acks[asked.get(sid, 0) :]
                if sid in asked and any(c == set_mode for c, _r in acks):
                    done.add(sid)
        for sid in sorted(asked):
            link = self.sessions[sid]
            result = next((r for c, r in link.acks[asked[sid] :] if c == set_mode), None)
            mode = link.dialect.hand_back_role.value if link.dialect is not None else "hold"
            self._event({"event": "handed_back", "sysid": sid, "to": mode, "result": result})

    def _flush_sessions(self) -> None:
        """Every participant's queued frames out: over a host channel, a host's as one
        datagram (its vehicles' setpoints of a tick); over a socket of its own, each."""
        channels, _plan = self._send_plans[id(self._plist)]
        for channel in channels:
            channel.begin_batch()
        for _sid, conn in self._plist:
            conn.session.flush()
        for channel in channels:
            channel.flush()

    def close(self) -> None:
        """Close links and outputs (idempotent)."""
        self._flush_link_events()
        if not self.timeseries.closed:
            self._write_records()
        self.supervisor.close()
        self._flush_sessions()
        for _sid, conn in self._plist:
            conn.close()
        if self.gcs_router is not None:
            self.gcs_router.close()
        self.timeseries.close()
        for tlog in self.tlogs.values():
            tlog.close()
        self.events.close()


SendPlan = tuple[list[HostChannel], list[tuple[VehicleConnection, bool, tuple[HostChannel, ...]]]]
"""The host channels of a tick's participants, and each participant with whether its host
channel's own block steps it (:attr:`HostChannel.host_step`: no SYSTEM_TIME of its own) and
the channels to flush right after its step request."""


def _send_plan(plist: list[tuple[int, VehicleConnection]]) -> SendPlan:
    """Which host channels ``plist`` uses, each flushed after the last of its vehicles."""
    last: dict[int, int] = {}
    channels: list[HostChannel] = []
    for k, (_sid, conn) in enumerate(plist):
        channel = channel_of(conn.transport)
        if channel is not None:
            if id(channel) not in last:
                channels.append(channel)
            last[id(channel)] = k
    after: dict[int, list[HostChannel]] = {}
    for channel in channels:
        after.setdefault(last[id(channel)], []).append(channel)
    plan = [
        (conn, _by_host_block(sid, conn), tuple(after.get(k, ())))
        for k, (sid, conn) in enumerate(plist)
    ]
    return channels, plan


def _by_host_block(sysid: int, conn: VehicleConnection) -> bool:
    """A vehicle (not the traffic) on a host channel that steps its vehicles by its own block."""
    channel = channel_of(conn.transport)
    return sysid != TRAFFIC_SYSID and channel is not None and channel.host_step


def _dialect_of(session: VehicleSession) -> Callable[[], Dialect | None]:
    def dialect() -> Dialect | None:
        return session.dialect

    return dialect


__all__ = [
    "Manager",
    "ManagerConfig",
    "ManagerError",
    "ManagerResult",
]
