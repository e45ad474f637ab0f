"""The simulated vehicles' MAVLink 2 endpoint: telemetry, commands, params, setpoints.

:class:`VehicleHost` owns a :class:`~sim_vehicle.dynamics.fleet.Fleet` of n >= 1
vehicles and one :class:`VehicleLink` per vehicle (its own sysid, codec,
parameters, mode, streams and counters). It is pure apart from the bytes it
queues: :meth:`VehicleHost.handle_datagram` takes a datagram, and
:meth:`VehicleHost.step_to_ms` advances the physics, with the telemetry that
falls due queued per link in ``outbox`` as ``(frame, address | None)``
(None = every peer). :func:`run_realtime` and :func:`run_lockstep` are the
thin loops that move those bytes over :class:`~mavlayer.udp.UdpEndpoint`.

Behaviour is DESIGN.md "MAVLink profile of a simulated vehicle" and
docs/CONTRACTS.md (PX4 modes, lockstep over SYSTEM_TIME). The vehicle is
airborne from the start; arming gates OFFBOARD only (there is no engine or
ground model). It starts in MANUAL (wings level at trim speed), which keeps
a scenario's start geometry until the manager takes over.
"""

from __future__ import annotations

import logging
import math
import select
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink2

from mavlayer.clock import WallClock, lockstep_target_ok, wall_s
from mavlayer.codec import MavlinkCodec, MAVLinkMessage
from mavlayer.errors import MavformError
from mavlayer.flight import coordinated_turn_rate_rps_scalar
from mavlayer.geodesy import GeodeticFn, LinearisedGeodetic, wgs84_geodetic
from mavlayer.modes import FlightMode
from mavlayer.profile import (
    ACCELERATION_IGNORE,
    ACTUATOR_NAMES,
    BODY_FRAMES,
    DEPARTED_TEXT,
    MRAC_DEVIATION_NAME,
    MRAC_ERROR_NAME,
    POSITION_IGNORE,
    SIGNING_TEXT_PREFIX,
    STREAM_IDS,
    VEHICLE_COMPID,
    VELOCITY_IGNORE,
    YAW_RATE_IGNORE,
)
from mavlayer.udp import Address, UdpEndpoint
from sim_vehicle.dynamics.fleet import VehicleConfig
from sim_vehicle.endpoint import telemetry
from sim_vehicle.endpoint.params import STREAM_PARAMS, ParamError, ParamTable, decode_param_id

logger = logging.getLogger(__name__)

Message = MAVLinkMessage

HEARTBEAT_INTERVAL_MS = 1000
SIGNING_TEXT_INTERVAL_MS = 5000
"""At most one STATUSTEXT about refused signatures per this much simulation time."""
LOCKSTEP_ADOPT_MAX_MS = 2**31
"""Largest first lockstep time a fresh participant adopts as its start (~24.8 days).

Beyond it, ``time_boot_ms`` (uint32) would soon overflow; such a request goes
through the ordinary 10 s jump rule instead (and is refused)."""
LOCKSTEP_WAIT_S = 0.5
"""Wall time a multi-vehicle host waits for every vehicle's step request before stepping
without the silent ones (the manager itself waits 2 s for a "done")."""
MAX_SETPOINT_SPEED_FACTOR = 3.0
"""Setpoint speeds above this times FW_AIRSPD_MAX are refused, not clamped."""
MAX_SETPOINT_TURN_RATE_RPS = math.pi
"""Setpoint turn rates beyond this (180 deg/s) are refused, not clamped."""
THROTTLE_PWM_LIMIT = 0.5
"""Throttle perturbation shown as full PWM swing in SERVO_OUTPUT_RAW."""
STARTUP_ONLY_PARAMS = ("FTC_ADAPT_GAIN", "FW_AIRSPD_TRIM", "FW_SURF_LIM")
"""Parameters baked into the fleet's VehicleConfig: readable, not settable while running."""


HOT_SNAPSHOT_IDS = frozenset(
    (
        mavlink2.MAVLINK_MSG_ID_ATTITUDE,
        mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        mavlink2.MAVLINK_MSG_ID_VFR_HUD,
    )
)
"""Streams built from the per-step :class:`~sim_vehicle.endpoint.telemetry.Snapshot`."""

ONE_OFF_IDS = {
    mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
    mavlink2.MAVLINK_MSG_ID_HEARTBEAT,
}
"""Messages that REQUEST_MESSAGE can produce besides the streams."""

LEGACY_STREAMS: dict[int, tuple[str, ...]] = {
    mavlink2.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS",),
    mavlink2.MAV_DATA_STREAM_RC_CHANNELS: ("SERVO_OUTPUT_RAW",),
    mavlink2.MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),
    mavlink2.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",),
    mavlink2.MAV_DATA_STREAM_EXTRA2: ("VFR_HUD",),
}
"""REQUEST_DATA_STREAM groups (ArduPilot's grouping) -> our streams."""


class EndpointError(MavformError):
    """The host was configured wrongly (sysids, sizes); never raised for bad input."""


class FleetLike(Protocol):
    """What the endpoint uses of :class:`sim_vehicle.dynamics.fleet.Fleet` (docs/CONTRACTS.md)."""

    n: int
    dt_s: float
    north_m: NDArray[np.float64]
    east_m: NDArray[np.float64]
    down_m: NDArray[np.float64]
    heading_rad: NDArray[np.float64]
    airspeed_mps: NDArray[np.float64]
    bank_rad: NDArray[np.float64]
    pitch_rad: NDArray[np.float64]
    roll_rate_rps: NDArray[np.float64]
    pitch_rate_rps: NDArray[np.float64]
    yaw_rate_rps: NDArray[np.float64]
    turn_rate_rps: NDArray[np.float64]
    actuator_rad: NDArray[np.float64]
    fault_mask: NDArray[Any]
    departed: NDArray[np.bool_]
    mrac_gain_norm: NDArray[np.float64]
    mrac_error_norm: NDArray[np.float64]

    def command_velocity(self, i: int, speed_mps: float, turn_rate_rps: float) -> None: ...
    def command_attitude(self, i: int, bank_rad: float, speed_mps: float) -> None: ...
    def step(self) -> None: ...
    def inject_fault(self, i: int, actuator: int, stuck_rad: float | None) -> None: ...
    def clear_fault(self, i: int, actuator: int) -> None: ...
    def set_adaptive(self, i: int, on: bool) -> None: ...


@dataclass
class LinkCounters:
    """What one vehicle's endpoint received and did; read by tests and SYS_STATUS."""

    setpoints_accepted: int = 0
    """Setpoints that became the vehicle's command (in any mode)."""
    setpoints_rejected: int = 0
    """Setpoints with NaN/inf/out-of-range fields or an unsupported mask/frame."""
    commands: int = 0
    """COMMAND_LONG/COMMAND_INT addressed to us (each answered with COMMAND_ACK)."""
    unsupported_commands: int = 0
    """Commands answered MAV_RESULT_UNSUPPORTED."""
    params_rejected: int = 0
    """PARAM_SET refused (unknown name, NaN, out of range)."""
    ignored_messages: int = 0
    """Valid MAVLink messages we do not act on (GCS heartbeats excluded)."""
    not_for_us: int = 0
    """Messages addressed to another system or component."""
    failsafes: int = 0
    """Setpoint-timeout failsafes to LOITER."""
    lockstep_steps: int = 0
    """SYSTEM_TIME lockstep requests answered."""
    departures: int = 0
    """1 once the fleet latched this vehicle as departed (announced once)."""
    lockstep_refused: int = 0
    """Lockstep requests too far ahead (``mavlayer.clock.lockstep_target_ok``): never followed."""
    lockstep_not_waited: int = 0
    """Host steps taken without this vehicle's request (its GCS fell silent past the wait)."""


@dataclass
class Setpoint:
    """The last accepted setpoint: velocity (speed, turn rate) or attitude (bank, speed)."""

    kind: str
    """"velocity" or "attitude"."""
    speed_mps: float
    """Forward speed command, m/s."""
    turn_rate_rps: float = 0.0
    """Turn rate command, rad/s (velocity kind)."""
    bank_rad: float = 0.0
    """Bank command, rad (attitude kind)."""
    time_ms: int = 0
    """Simulation time it arrived."""


@dataclass
class Stream:
    """One periodic telemetry message."""

    interval_ms: int
    """0 = off."""
    next_ms: int = 0
    """Simulation time it falls due next."""


@dataclass
class TimedFault:
    """A fault scheduled by ``--fault`` or a config file (eq 5)."""

    at_ms: int
    """Simulation time of injection."""
    actuator: int
    """0..3 = elevator, throttle, aileron, rudder."""
    stuck_deg: float
    """Stuck value, degrees; NaN = the surface's position at injection."""
    done: bool = False


@dataclass(frozen=True)
class VehicleIdentity:
    """How one vehicle of the fleet presents itself on MAVLink."""

    sysid: int
    """MAVLink system id (component is always 1, the autopilot)."""
    home_lat_deg: float
    """Home latitude, WGS-84 degrees (origin of LOCAL_POSITION_NED)."""
    home_lon_deg: float
    """Home longitude, degrees."""
    home_alt_m: float
    """Home altitude above mean sea level, m."""


@dataclass
class VehicleLink:
    """One vehicle's MAVLink state: codec, params, mode, streams, peers, outbox."""

    index: int
    identity: VehicleIdentity
    codec: MavlinkCodec
    params: ParamTable
    to_geodetic: GeodeticFn
    mode: FlightMode = FlightMode.MANUAL
    armed: bool = False
    target_speed_mps: float = math.nan
    """DO_CHANGE_SPEED target for the attitude (porting) profile; NaN = trim."""
    setpoint: Setpoint | None = None
    streams: dict[str, Stream] = field(default_factory=dict)
    next_heartbeat_ms: int = 0
    next_stream_ms: int = 0
    """The earliest ``Stream.next_ms``; 0 = rescan (set whenever a stream changes)."""
    peers: list[Address] = field(default_factory=list)
    outbox: list[tuple[bytes, Address | None]] = field(default_factory=list)
    counters: LinkCounters = field(default_factory=LinkCounters)
    faults: list[TimedFault] = field(default_factory=list)
    lockstep_replies: list[Address] = field(default_factory=list)
    lockstep_target_ms: int | None = None
    """The latest lockstep time this vehicle's GCS requested since its last "done"."""
    lockstep_silent: bool = False
    """Its GCS missed a host step (wall wait passed): not waited for until it asks again."""
    _last_reject_text_ms: int = -10_000
    _last_signing_text_ms: int = -(10**9)
    signing_report_due: bool = False
    """Frames were refused by signing since the last STATUSTEXT about it."""

    @property
    def sysid(self) -> int:
        """MAVLink system id."""
        return self.identity.sysid

    @property
    def rejected(self) -> int:
        """Datagrams/frames the codec refused, setpoints with bad fields, forged clock jumps."""
        c = self.counters
        return self.codec.stats.rejected + c.setpoints_rejected + c.lockstep_refused

    def send(self, msg: Message, addr: Address | None = None) -> None:
        """Queue one message to ``addr`` (None = every peer)."""
        self.outbox.append((self.codec.encode(msg), addr))

    def send_fields(self, fields: telemetry.Fields, addr: Address | None = None) -> None:
        """Queue one message given as ``(class, values)``: the cheap path for telemetry."""
        self.outbox.append((self.codec.encode_fields(*fields), addr))

    def add_peer(self, addr: Address, max_peers: int = 16) -> None:
        """Stream telemetry to ``addr`` from now on (bounded list)."""
        if addr not in self.peers:
            self.peers.append(addr)
            if len(self.peers) > max_peers:
                self.peers.pop(0)

    def take_outbox(self) -> list[tuple[bytes, Address]]:
        """Drain the outbox, with None expanded to every peer."""
        out: list[tuple[bytes, Address]] = []
        for frame, addr in self.outbox:
            if addr is None:
                out.extend((frame, peer) for peer in self.peers)
            else:
                out.append((frame, addr))
        self.outbox.clear()
        return out

    def take_datagrams(self, max_bytes: int = 1400) -> list[tuple[bytes, Address]]:
        """Drain the outbox as datagrams: each peer's frames concatenated, in order.

        MAVLink 2 frames are self-delimiting, so a receiver (pymavlink,
        MAVSDK, QGroundControl, the manager) splits them again; a lockstep
        step's telemetry and its "done" then travel as one datagram. A
        datagram is closed before it would exceed ``max_bytes`` (one frame
        is at most 280 bytes).
        """
        chunks: dict[Address, list[bytes]] = {}
        sizes: dict[Address, int] = {}
        out: list[tuple[bytes, Address]] = []
        peers = self.peers
        for frame, addr in self.outbox:
            for dest in peers if addr is None else (addr,):
                pending = chunks.get(dest)
                if pending is None:
                    chunks[dest] = [frame]
                    sizes[dest] = len(frame)
                elif sizes[dest] + len(frame) > max_bytes:
                    out.append((b"".join(pending), dest))
                    chunks[dest] = [frame]
                    sizes[dest] = len(frame)
                else:
                    pending.append(frame)
                    sizes[dest] += len(frame)
        self.outbox.clear()
        out.extend((b"".join(frames), dest) for dest, frames in chunks.items())
        return out


def params_for_config(
    config: VehicleConfig, overrides: Mapping[str, float] | None = None
) -> ParamTable:
    """A parameter table whose limits start from the fleet's VehicleConfig, then ``overrides``."""
    trim = config.trim_speed_mps
    base: dict[str, float] = {
        "FW_AIRSPD_TRIM": trim,
        "FW_AIRSPD_MIN": trim * config.min_speed_factor,
        "FW_AIRSPD_MAX": trim * config.max_speed_factor,
        "FW_R_LIM": math.degrees(config.max_bank_rad),
        "FW_SURF_LIM": math.degrees(config.surface_limit_rad),
        "FTC_MRAC_EN": 1.0 if config.adaptive else 0.0,
        "FTC_ADAPT_GAIN": config.mrac_gamma,
    }
    base.update(overrides or {})
    return ParamTable(overrides=base)


class VehicleHost:
    """n simulated vehicles (one Fleet) and their MAVLink endpoints.

    ``links[i]`` speaks for ``fleet`` vehicle i. Time is kept as integer
    milliseconds (``time_ms``) so that lockstep is exact; the fleet's inner
    step must be a whole number of milliseconds.
    """

    def __init__(
        self,
        fleet: FleetLike,
        identities: Sequence[VehicleIdentity],
        *,
        params: Sequence[ParamTable] | None = None,
        geodetic: Sequence[GeodeticFn] | None = None,
        codecs: Sequence[MavlinkCodec] | None = None,
        speed_bounds_mps: tuple[float, float] = (0.0, math.inf),
        max_bank_rad: float = math.radians(80.0),
        adopt_first_lockstep: bool = False,
    ) -> None:
        if len(identities) != fleet.n or fleet.n < 1:
            raise EndpointError("one identity per fleet vehicle is needed")
        sysids = [ident.sysid for ident in identities]
        if len(set(sysids)) != len(sysids) or not all(1 <= s <= 250 for s in sysids):
            raise EndpointError(f"sysids must be unique and in 1..250: {sysids}")
        dt_ms = fleet.dt_s * 1000.0
        if dt_ms < 1.0 or abs(dt_ms - round(dt_ms)) > 1e-9:
            raise EndpointError(f"inner step must be a whole number of ms, got {fleet.dt_s} s")
        self.fleet = fleet
        self.dt_ms = round(dt_ms)
        self.speed_bounds_mps = speed_bounds_mps
        """The airframe's speed command range (FW_AIRSPD_MIN/MAX must lie inside)."""
        self.max_bank_rad = max_bank_rad
        """The airframe's bank command limit (FW_R_LIM may only tighten it)."""
        self.time_ms = 0
        self.started = False
        """True once the physics has advanced or a lockstep request was accepted."""
        self.adopt_first_lockstep = adopt_first_lockstep
        """Join a running lockstep simulation: the first request's T becomes our start
        (no physics for the gap); later requests keep the 10 s jump limit. ``sim-vehicle``
        turns it on, so a restarted vehicle process rejoins its run."""
        self._snapshots: dict[int, telemetry.Snapshot] = {}
        self.links: list[VehicleLink] = []
        for i, ident in enumerate(identities):
            table = params[i] if params is not None else ParamTable()
            geo = (
                geodetic[i]
                if geodetic is not None
                else LinearisedGeodetic(
                    wgs84_geodetic(ident.home_lat_deg, ident.home_lon_deg, ident.home_alt_m)
                )
            )
            codec = codecs[i] if codecs is not None else MavlinkCodec(ident.sysid, VEHICLE_COMPID)
            link = VehicleLink(i, ident, codec, table, geo)
            for pname, msg_name in STREAM_PARAMS.items():
                link.streams[msg_name] = Stream(_interval_ms(table.get(pname)))
            self.links.append(link)
            fleet.set_adaptive(i, table.get("FTC_MRAC_EN") >= 0.5)
            self._command_for_mode(link)

    # ----------------------------------------------------------------- time

    def step_to_ms(self, t_ms: int) -> int:
        """Step the physics while the next inner step is not past ``t_ms``; returns steps.

        At every inner step: timed faults, setpoint timeouts, the fleet step,
        then the telemetry that fell due, stamped with that step's time.
        """
        steps = 0
        while self.time_ms + self.dt_ms <= t_ms:
            self._step_once()
            steps += 1
        if steps:
            self.started = True
            self._check_departures()
            for link in self.links:
                if link.signing_report_due:
                    self._report_signing(link)
        return steps

    def _report_signing(self, link: VehicleLink) -> None:
        """A rate-limited STATUSTEXT with the signing refusals so far, by kind."""
        if self.time_ms - link._last_signing_text_ms < SIGNING_TEXT_INTERVAL_MS:
            return  # stays due; sent once the interval has passed
        link._last_signing_text_ms = self.time_ms
        link.signing_report_due = False
        s = link.codec.stats
        counts = f"unsigned {s.unsigned_rejected} bad {s.bad_signature} replay {s.replayed}"
        text = f"{SIGNING_TEXT_PREFIX}: {counts}"
        self._text(link, mavlink2.MAV_SEVERITY_WARNING, text)

    def _check_departures(self) -> None:
        """Announce a newly latched departure: STATUSTEXT CRITICAL, then SYS_STATUS.

        Checked once per :meth:`step_to_ms` (one lockstep tick, one real-time
        loop), not per inner step: the latch keeps it, so nothing is missed.
        """
        departed = self.fleet.departed
        if not departed.any():
            return
        for link in self.links:
            if departed[link.index] and not link.counters.departures:
                link.counters.departures = 1
                self._text(link, mavlink2.MAV_SEVERITY_CRITICAL, DEPARTED_TEXT)
                fields = self._build_fields(link, mavlink2.MAVLINK_MSG_ID_SYS_STATUS)
                if fields is not None:
                    link.send_fields(fields)

    def adopt_start_ms(self, t_ms: int) -> None:
        """Start the clock at ``t_ms`` (floored to the inner step) without computing physics.

        For a lockstep participant that has never been stepped: the state it
        was started with is its state at ``t_ms``. Every schedule kept in
        simulation time (heartbeat, streams, text rate limits, the last
        setpoint's arrival) moves along; timed faults keep their absolute
        times. Raises :class:`EndpointError` once the physics has advanced.
        """
        if self.started:
            raise EndpointError("the start time can only be set before the first step")
        start = t_ms - t_ms % self.dt_ms
        shift = start - self.time_ms
        if shift <= 0:
            return
        self.time_ms = start
        self.started = True
        self._snapshots.clear()
        for link in self.links:
            link.next_heartbeat_ms += shift
            link.next_stream_ms = 0
            for stream in link.streams.values():
                stream.next_ms += shift
            link._last_reject_text_ms += shift
            link._last_signing_text_ms += shift
            if link.setpoint is not None:
                link.setpoint = replace(link.setpoint, time_ms=link.setpoint.time_ms + shift)
        logger.info("lockstep start adopted at %d ms", start)

    def step_to(self, t_s: float) -> int:
        """:meth:`step_to_ms` with a time in seconds (floored to whole ms)."""
        return self.step_to_ms(math.floor(t_s * 1000.0 + 1e-6))

    def _step_once(self) -> None:
        now = self.time_ms
        for link in self.links:
            self._run_timed_faults(link, now)
            self._check_setpoint_timeout(link, now)
        self.fleet.step()
        self.time_ms = now + self.dt_ms
        for link in self.links:
            self._emit_due(link, self.time_ms)

    def emit_initial(self) -> None:
        """Queue a first HEARTBEAT and every stream at time 0 (a GCS sees us at once)."""
        for link in self.links:
            self._emit_due(link, self.time_ms)

    # ------------------------------------------------------------ datagrams

    def handle_datagram(self, data: bytes, addr: Address, vehicle: int = 0) -> None:
        """Decode one datagram for ``links[vehicle]`` and act on every valid message.

        Never raises on bad input: it is counted in the codec's stats or the
        link's counters. A SYSTEM_TIME lockstep request is only noted here;
        :meth:`finish_lockstep` steps and answers it.
        """
        link = self.links[vehicle]
        stats = link.codec.stats
        refused = stats.signature_rejected
        msgs = link.codec.decode(data)
        if stats.signature_rejected != refused:
            link.signing_report_due = True
            self._report_signing(link)
        for msg in msgs:
            try:
                self._handle_message(link, msg, addr)
            except Exception:  # a handler bug must not kill the vehicle
                logger.exception("error handling %s", msg.get_type())
                link.counters.ignored_messages += 1

    def pending_lockstep_ms(self) -> int | None:
        """The latest lockstep time requested (by any vehicle) since its answer, if any."""
        targets = [lk.lockstep_target_ms for lk in self.links if lk.lockstep_target_ms is not None]
        return max(targets) if targets else None

    def discard_lockstep(self) -> None:
        """Forget lockstep requests (a real-time vehicle does not follow them)."""
        for link in self.links:
            link.lockstep_target_ms = None
            link.lockstep_replies.clear()

    def lockstep_ready(self) -> bool:
        """True when :meth:`finish_lockstep` can answer without waiting for anyone.

        That is: some vehicle has a request pending and either every hosted
        vehicle that is not silent has one too (the fleet may step: every
        vehicle's setpoints for the tick are in), or a pending request needs
        no physics (its time is not past the host's next inner step).
        """
        pending = False
        missing = False
        next_ms = self.time_ms + self.dt_ms
        for link in self.links:
            target = link.lockstep_target_ms
            if target is None:
                missing = missing or not link.lockstep_silent
            elif target < next_ms:
                return True
            else:
                pending = True
        return pending and not missing

    def finish_lockstep(self, *, force: bool = True) -> int | None:
        """Step to the earliest requested lockstep time and queue each "done at T"; returns T.

        The batched fleet has one clock, so it steps only once every hosted,
        non-silent vehicle has asked (:meth:`lockstep_ready`): every
        vehicle's setpoints for the tick are applied before the physics
        moves, whichever datagram came first. ``force`` (the run loop's wall
        wait passed) steps without the vehicles that did not ask; they are
        marked silent (counted in ``lockstep_not_waited``) and not waited for
        again until their next request. A vehicle is answered, on its own
        link, once the host's time reaches its request; a later request
        stays pending. With one vehicle this is the plain protocol.
        """
        pending = [lk for lk in self.links if lk.lockstep_target_ms is not None]
        if not pending:
            return None
        missing = [
            lk for lk in self.links if lk.lockstep_target_ms is None and not lk.lockstep_silent
        ]
        if not missing or force:
            for link in missing:
                link.lockstep_silent = True
                link.counters.lockstep_not_waited += 1
                logger.warning("vehicle %d: no lockstep request; stepping without it", link.sysid)
            self.step_to_ms(min(lk.lockstep_target_ms or 0 for lk in pending))
        next_ms = self.time_ms + self.dt_ms
        answered: int | None = None
        for link in pending:
            target = link.lockstep_target_ms
            if target is None or target >= next_ms:
                continue
            done_ms = max(target, self.time_ms)
            link.lockstep_target_ms = None
            for addr in link.lockstep_replies:
                link.send_fields(telemetry.system_time_done_fields(done_ms), addr)
                link.counters.lockstep_steps += 1
            link.lockstep_replies.clear()
            answered = done_ms if answered is None else max(answered, done_ms)
        return answered

    def _handle_message(self, link: VehicleLink, msg: Message, addr: Address) -> None:
        msg_type = msg.get_type()
        if msg_type == "HEARTBEAT":
            link.add_peer(addr)
            return
        target_sys = getattr(msg, "target_system", None)
        if target_sys is not None and target_sys not in (0, link.sysid):
            link.counters.not_for_us += 1
            return
        target_comp = getattr(msg, "target_component", None)
        if target_comp is not None and target_comp not in (0, VEHICLE_COMPID):
            link.counters.not_for_us += 1
            return
        link.add_peer(addr)
        handler = _HANDLERS.get(msg_type)
        if handler is None:
            link.counters.ignored_messages += 1
            return
        handler(self, link, msg, addr)

    # ------------------------------------------------------------- commands

    def _on_command(self, link: VehicleLink, msg: Message, addr: Address) -> None:
        link.counters.commands += 1
        command = int(msg.command)
        params = [float(getattr(msg, f"param{k}")) for k in range(1, 5)]
        if msg.get_type() == "COMMAND_LONG":
            params += [float(msg.param5), float(msg.param6), float(msg.param7)]
        else:
            params += [float(msg.x), float(msg.y), float(msg.z)]
        handler = _COMMANDS.get(command)
        followups: list[Message] = []
        if handler is None:
            result = mavlink2.MAV_RESULT_UNSUPPORTED
        else:
            result = handler(self, link, params, followups)
        if result == mavlink2.MAV_RESULT_UNSUPPORTED:
            link.counters.unsupported_commands += 1
        link.send(
            telemetry.command_ack(command, result, msg.get_srcSystem(), msg.get_srcComponent()),
            addr,
        )
        for extra in followups:
            link.send(extra, addr)

    def _cmd_arm(self, link: VehicleLink, p: list[float], _out: list[Message]) -> int:
        if p[0] == 1.0:
            if not link.armed:
                link.armed = True
                self._text(link, mavlink2.MAV_SEVERITY_INFO, "Armed")
                self._announce_state(link)
            return mavlink2.MAV_RESULT_ACCEPTED
        if p[0] == 0.0:
            if link.armed:
                link.armed = False
                if link.mode is FlightMode.OFFBOARD:
                    self._set_mode(link, FlightMode.MANUAL, "disarmed")
                self._text(link, mavlink2.MAV_SEVERITY_INFO, "Disarmed")
                self._announce_state(link)
            return mavlink2.MAV_RESULT_ACCEPTED
        return mavlink2.MAV_RESULT_DENIED

    def _cmd_set_mode(self, link: VehicleLink, p: list[float], _out: list[Message]) -> int:
        if not all(math.isfinite(v) for v in p[:3]):
            return mavlink2.MAV_RESULT_DENIED
        base_mode = int(p[0])
        if not base_mode & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mavlink2.MAV_RESULT_DENIED
        mode = FlightMode.from_main_sub(int(p[1]), int(p[2]))
        if mode is None:
            return mavlink2.MAV_RESULT_DENIED
        if mode is FlightMode.OFFBOARD:
            fresh = link.setpoint is not None and (
                self.time_ms - link.setpoint.time_ms <= self._timeout_ms(link)
            )
            if not (link.armed and fresh):
                return mavlink2.MAV_RESULT_DENIED
        self._set_mode(link, mode, "commanded")
        if mode is FlightMode.OFFBOARD:
            self._command_for_mode(link)
        return mavlink2.MAV_RESULT_ACCEPTED

    def _cmd_inject_failure(self, link: VehicleLink, p: list[float], _out: list[Message]) -> int:
        unit, ftype, instance = p[0], p[1], p[2]
        if unit != mavlink2.FAILURE_UNIT_SYSTEM_SERVO:
            return mavlink2.MAV_RESULT_UNSUPPORTED
        if ftype == mavlink2.FAILURE_TYPE_OK:
            if instance == 0.0:
                for actuator in range(4):
                    self.fleet.clear_fault(link.index, actuator)
                self._restart_inner_loop(link)
                self._text(link, mavlink2.MAV_SEVERITY_NOTICE, "Fault cleared: all servos")
                return mavlink2.MAV_RESULT_ACCEPTED
            if instance in (1.0, 2.0, 3.0, 4.0):
                actuator = int(instance) - 1
                self.fleet.clear_fault(link.index, actuator)
                self._restart_inner_loop(link)
                name = ACTUATOR_NAMES[actuator]
                self._text(link, mavlink2.MAV_SEVERITY_NOTICE, f"Fault cleared: {name}")
                return mavlink2.MAV_RESULT_ACCEPTED
            return mavlink2.MAV_RESULT_DENIED
        if ftype == mavlink2.FAILURE_TYPE_STUCK:
            if instance not in (1.0, 2.0, 3.0, 4.0):
                return mavlink2.MAV_RESULT_DENIED
            ok = self._inject(link, int(instance) - 1, link.params.get("FTC_STUCK_DEG"))
            return mavlink2.MAV_RESULT_ACCEPTED if ok else mavlink2.MAV_RESULT_DENIED
        return mavlink2.MAV_RESULT_UNSUPPORTED

    def _restart_inner_loop(self, link: VehicleLink) -> None:
        """Restart the MRAC from its nominal gains when a fault clears.

        Gains adapted to a stuck surface are wrong for a free one: kept, they
        drive the freed aileron and rudder into a saturated limit cycle
        (measured: +/-25 deg for 30 s and more); restarted, the aircraft is
        level again within 5 s.
        """
        self.fleet.set_adaptive(link.index, link.params.get("FTC_MRAC_EN") >= 0.5)

    def _cmd_set_interval(self, link: VehicleLink, p: list[float], _out: list[Message]) -> int:
        name = _stream_name(p[0])
        if name is None or not math.isfinite(p[1]):
            return mavlink2.MAV_RESULT_DENIED
        interval_us = p[1]
        stream = link.streams[name]
        if interval_us == -1.0:
            stream.interval_ms = 0
        elif interval_us == 0.0:
            pname = next(k for k, v in STREAM_PARAMS.items() if v == name)
            stream.interval_ms = _interval_ms(link.params.get(pname))
        elif interval_us > 0.0:
            stream.interval_ms = max(self.dt_ms, round(interval_us / 1000.0))
        else:
            return mavlink2.MAV_RESULT_DENIED
        stream.next_ms = self.time_ms + stream.interval_ms
        link.next_stream_ms = 0  # rescan the streams at the next step
        return mavlink2.MAV_RESULT_ACCEPTED

    def _cmd_get_interval(self, link: VehicleLink, p: list[float], out: list[Message]) -> int:
        name = _stream_name(p[0])
        if name is None:
            return mavlink2.MAV_RESULT_DENIED
        interval_ms = link.streams[name].interval_ms
        interval_us = interval_ms * 1000 if interval_ms > 0 else -1
        out.append(mavlink2.MAVLink_message_interval_message(STREAM_IDS[name], interval_us))
        return mavlink2.MAV_RESULT_ACCEPTED

    def _cmd_request_message(self, link: VehicleLink, p: list[float], out: list[Message]) -> int:
        if not math.isfinite(p[0]):
            return mavlink2.MAV_RESULT_DENIED
        msg_id = int(p[0])
        if msg_id == mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT:
            out.extend(telemetry.build(f) for f in self._mrac_fields(link))
            return mavlink2.MAV_RESULT_ACCEPTED
        msg = self._build(link, msg_id)
        if msg is None:
            return mavlink2.MAV_RESULT_DENIED
        out.append(msg)
        return mavlink2.MAV_RESULT_ACCEPTED

    def _cmd_capabilities(self, link: VehicleLink, _p: list[float], out: list[Message]) -> int:
        out.append(telemetry.autopilot_version(link.sysid))
        return mavlink2.MAV_RESULT_ACCEPTED

    def _cmd_change_speed(self, link: VehicleLink, p: list[float], _out: list[Message]) -> int:
        speed = p[1]
        if speed == -1.0:
            return mavlink2.MAV_RESULT_ACCEPTED
        lo, hi = link.params.get("FW_AIRSPD_MIN"), link.params.get("FW_AIRSPD_MAX")
        if not (math.isfinite(speed) and lo <= speed <= hi):
            return mavlink2.MAV_RESULT_DENIED
        link.target_speed_mps = speed
        if link.setpoint is not None and link.setpoint.kind == "attitude":
            link.setpoint.speed_mps = speed
        self._command_for_mode(link)
        return mavlink2.MAV_RESULT_ACCEPTED

    # ------------------------------------------------------------ setpoints

    def _on_position_target(self, link: VehicleLink, msg: Message, _addr: Address) -> None:
        mask = int(msg.type_mask)
        frame = int(msg.coordinate_frame)
        uses_vel_rate = (
            mask & (POSITION_IGNORE | ACCELERATION_IGNORE)
            == (POSITION_IGNORE | ACCELERATION_IGNORE)
            and mask & (VELOCITY_IGNORE | YAW_RATE_IGNORE) == 0
        )
        if not uses_vel_rate or frame not in (*BODY_FRAMES, mavlink2.MAV_FRAME_LOCAL_NED):
            self._reject_setpoint(link, f"unsupported setpoint mask {mask} frame {frame}")
            return
        vx, vy, rate = float(msg.vx), float(msg.vy), float(msg.yaw_rate)
        speed = vx if frame in BODY_FRAMES else math.hypot(vx, vy)
        if not self._setpoint_fields_ok(link, speed, rate):
            return
        link.setpoint = Setpoint("velocity", speed, turn_rate_rps=rate, time_ms=self.time_ms)
        link.counters.setpoints_accepted += 1
        if link.mode is FlightMode.OFFBOARD:
            self._command_for_mode(link)

    def _on_attitude_target(self, link: VehicleLink, msg: Message, _addr: Address) -> None:
        if int(msg.type_mask) & mavlink2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
            self._reject_setpoint(link, "attitude target without attitude")
            return
        w, x, y, z = (float(v) for v in msg.q)
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        if not (math.isfinite(norm) and 0.9 <= norm <= 1.1):
            self._reject_setpoint(link, "attitude target quaternion not unit")
            return
        w, x, y, z = w / norm, x / norm, y / norm, z / norm
        bank = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        limit = math.radians(link.params.get("FW_R_LIM"))
        bank = min(max(bank, -limit), limit)
        speed = link.target_speed_mps
        if not math.isfinite(speed):
            speed = link.params.get("FW_AIRSPD_TRIM")
        link.setpoint = Setpoint("attitude", speed, bank_rad=bank, time_ms=self.time_ms)
        link.counters.setpoints_accepted += 1
        if link.mode is FlightMode.OFFBOARD:
            self._command_for_mode(link)

    def _setpoint_fields_ok(self, link: VehicleLink, speed: float, rate: float) -> bool:
        max_speed = MAX_SETPOINT_SPEED_FACTOR * link.params.get("FW_AIRSPD_MAX")
        if not (math.isfinite(speed) and 0.0 <= speed <= max_speed):
            self._reject_setpoint(link, f"setpoint speed {speed:g} m/s refused")
            return False
        if not (math.isfinite(rate) and abs(rate) <= MAX_SETPOINT_TURN_RATE_RPS):
            self._reject_setpoint(link, f"setpoint turn rate {rate:g} rad/s refused")
            return False
        return True

    def _reject_setpoint(self, link: VehicleLink, reason: str) -> None:
        link.counters.setpoints_rejected += 1
        logger.debug("vehicle %d: %s", link.sysid, reason)
        if self.time_ms - link._last_reject_text_ms >= 1000:  # at most one text a second
            link._last_reject_text_ms = self.time_ms
            self._text(link, mavlink2.MAV_SEVERITY_WARNING, f"Rejected: {reason}")

    # --------------------------------------------------------------- params

    def _on_param_request_list(self, link: VehicleLink, _msg: Message, addr: Address) -> None:
        count = len(link.params)
        for idx, name in enumerate(link.params.names):
            link.send(telemetry.param_value(name, link.params.get(name), count, idx), addr)

    def _on_param_request_read(self, link: VehicleLink, msg: Message, addr: Address) -> None:
        try:
            index = int(msg.param_index)
            name = link.params.name_at(index) if index >= 0 else decode_param_id(msg.param_id)
            idx = link.params.index(name)
        except ParamError:
            link.counters.ignored_messages += 1
            return
        count = len(link.params)
        link.send(telemetry.param_value(name, link.params.get(name), count, idx), addr)

    def _on_param_set(self, link: VehicleLink, msg: Message, addr: Address) -> None:
        name = decode_param_id(msg.param_id)
        value = float(msg.param_value)
        try:
            self._check_runtime_param(link, name, value)
            link.params.set(name, value)
        except ParamError as exc:
            link.counters.params_rejected += 1
            self._text(link, mavlink2.MAV_SEVERITY_WARNING, f"Param rejected: {exc}", addr)
            if name not in link.params:
                return
        else:
            self._apply_param(link, name)
            self._command_for_mode(link)  # limits, loiter radius
        count = len(link.params)
        idx = link.params.index(name)
        link.send(telemetry.param_value(name, link.params.get(name), count, idx), addr)

    def _check_runtime_param(self, link: VehicleLink, name: str, value: float) -> None:
        """Refuse changes the running fleet cannot apply (its config is fixed at start)."""
        if name in STARTUP_ONLY_PARAMS and name in link.params:
            current = link.params.get(name)
            if value != current and not (math.isnan(value) and math.isnan(current)):
                raise ParamError(f"{name} is fixed at start (use --config)")
        if name in ("FW_AIRSPD_MIN", "FW_AIRSPD_MAX") and math.isfinite(value):
            lo, hi = self.speed_bounds_mps
            if not lo - 1e-6 <= value <= hi + 1e-6:
                raise ParamError(f"{name}: outside the airframe's {lo:g}..{hi:g} m/s")
        too_steep = math.isfinite(value) and math.radians(value) > self.max_bank_rad + 1e-9
        if name == "FW_R_LIM" and too_steep:
            limit_deg = math.degrees(self.max_bank_rad)
            raise ParamError(f"FW_R_LIM: above the airframe's {limit_deg:g} deg")

    def _apply_param(self, link: VehicleLink, name: str) -> None:
        value = link.params.get(name)
        if name == "FTC_MRAC_EN":
            self.fleet.set_adaptive(link.index, value >= 0.5)
        elif name in STREAM_PARAMS:
            stream = link.streams[STREAM_PARAMS[name]]
            stream.interval_ms = _interval_ms(value)
            stream.next_ms = self.time_ms + stream.interval_ms
            link.next_stream_ms = 0  # rescan the streams at the next step

    # ------------------------------------------------------ lockstep / misc

    def _on_system_time(self, link: VehicleLink, msg: Message, addr: Address) -> None:
        if int(msg.time_unix_usec) != 0:
            link.counters.ignored_messages += 1  # an ordinary GCS time message
            return
        target = int(msg.time_boot_ms)
        if (
            self.adopt_first_lockstep
            and not self.started
            and self.time_ms < target <= LOCKSTEP_ADOPT_MAX_MS
        ):
            # A participant started into a running simulation (a restarted vehicle):
            # its first step request is where it joins, not a gap to fly through.
            self.adopt_start_ms(target)
        elif not lockstep_target_ok(self.time_ms, target):
            # Forged or corrupt: following it would compute hours of physics.
            link.counters.lockstep_refused += 1
            logger.debug("vehicle %d: lockstep request to %d ms refused", link.sysid, target)
            return
        self.started = True
        link.lockstep_silent = False
        if link.lockstep_target_ms is None or target > link.lockstep_target_ms:
            link.lockstep_target_ms = target
        if addr not in link.lockstep_replies:
            link.lockstep_replies.append(addr)

    def _on_request_data_stream(self, link: VehicleLink, msg: Message, _addr: Address) -> None:
        stream_id = int(msg.req_stream_id)
        rate_hz = float(msg.req_message_rate)
        names: tuple[str, ...]
        if stream_id == mavlink2.MAV_DATA_STREAM_ALL:
            names = tuple(link.streams)
        else:
            names = LEGACY_STREAMS.get(stream_id, ())
        if not names:
            link.counters.ignored_messages += 1
            return
        for name in names:
            stream = link.streams[name]
            on = int(msg.start_stop) != 0 and rate_hz > 0
            stream.interval_ms = max(self.dt_ms, round(1000.0 / rate_hz)) if on else 0
            stream.next_ms = self.time_ms + stream.interval_ms
            link.next_stream_ms = 0  # rescan the streams at the next step

    # ------------------------------------------------------------ internals

    def _timeout_ms(self, link: VehicleLink) -> int:
        return round(link.params.get("COM_OF_LOSS_T") * 1000.0)

    def _set_mode(self, link: VehicleLink, mode: FlightMode, why: str) -> None:
        if mode is link.mode:
            return
        link.mode = mode
        self._text(link, mavlink2.MAV_SEVERITY_INFO, f"Mode {mode.name} ({why})")
        self._announce_state(link)
        self._command_for_mode(link)

    def _check_setpoint_timeout(self, link: VehicleLink, now_ms: int) -> None:
        if link.mode is not FlightMode.OFFBOARD:
            return
        last = link.setpoint.time_ms if link.setpoint is not None else -(10**12)
        if now_ms - last > self._timeout_ms(link):
            link.counters.failsafes += 1
            link.mode = FlightMode.LOITER
            self._text(link, mavlink2.MAV_SEVERITY_WARNING, "Failsafe: offboard lost, LOITER")
            self._announce_state(link)
            self._command_for_mode(link)

    def _command_for_mode(self, link: VehicleLink) -> None:
        trim = link.params.get("FW_AIRSPD_TRIM")
        i = link.index
        if link.mode is FlightMode.OFFBOARD and link.setpoint is not None:
            sp = link.setpoint
            lo, hi = link.params.get("FW_AIRSPD_MIN"), link.params.get("FW_AIRSPD_MAX")
            speed = min(max(sp.speed_mps, lo), hi)
            if sp.kind == "attitude":
                self.fleet.command_attitude(i, sp.bank_rad, speed)
                return
            max_bank = math.radians(link.params.get("FW_R_LIM"))
            max_rate = coordinated_turn_rate_rps_scalar(speed, max_bank)
            self.fleet.command_velocity(i, speed, min(max(sp.turn_rate_rps, -max_rate), max_rate))
        elif link.mode is FlightMode.LOITER:
            # A right-hand circle of NAV_LOITER_RAD at trim speed, from where it is.
            self.fleet.command_velocity(i, trim, trim / link.params.get("NAV_LOITER_RAD"))
        else:
            self.fleet.command_velocity(i, trim, 0.0)

    def _inject(self, link: VehicleLink, actuator: int, stuck_deg: float) -> bool:
        stuck_rad = None if math.isnan(stuck_deg) else math.radians(stuck_deg)
        name = ACTUATOR_NAMES[actuator]
        try:
            self.fleet.inject_fault(link.index, actuator, stuck_rad)
        except ValueError as exc:
            self._text(link, mavlink2.MAV_SEVERITY_WARNING, f"Fault refused: {name}: {exc}")
            return False
        at = "current" if stuck_rad is None else f"{stuck_deg:g} deg"
        self._text(link, mavlink2.MAV_SEVERITY_CRITICAL, f"Fault: {name} stuck {at}")
        return True

    def schedule_fault(self, vehicle: int, actuator: int, stuck_deg: float, at_s: float) -> None:
        """Inject an eq 5 stuck fault at simulation time ``at_s`` (``--fault``)."""
        if not 0 <= actuator < 4:
            raise EndpointError(f"actuator index out of range: {actuator}")
        if not (math.isfinite(at_s) and at_s >= 0.0):
            raise EndpointError(f"fault time must be >= 0: {at_s}")
        at_ms = round(at_s * 1000.0)
        self.links[vehicle].faults.append(TimedFault(at_ms, actuator, stuck_deg))

    def _run_timed_faults(self, link: VehicleLink, now_ms: int) -> None:
        for fault in link.faults:
            if not fault.done and now_ms >= fault.at_ms:
                fault.done = True
                self._inject(link, fault.actuator, fault.stuck_deg)

    def _announce_state(self, link: VehicleLink) -> None:
        """An extra HEARTBEAT right after a mode or arming change, so a GCS sees it at once."""
        link.send_fields(telemetry.heartbeat_fields(link.mode, link.armed))

    def _text(
        self, link: VehicleLink, severity: int, text: str, addr: Address | None = None
    ) -> None:
        logger.info("vehicle %d: %s", link.sysid, text)
        link.send(telemetry.statustext(severity, text), addr)

    def snapshot(self, i: int) -> telemetry.Snapshot:
        """Vehicle i's telemetry state now (built once per vehicle and inner step)."""
        cached = self._snapshots.get(i)
        if cached is not None and cached.time_boot_ms == self.time_ms:
            return cached
        snap = self._make_snapshot(i)
        self._snapshots[i] = snap
        return snap

    def _make_snapshot(self, i: int) -> telemetry.Snapshot:
        f = self.fleet
        link = self.links[i]
        north, east, down = float(f.north_m[i]), float(f.east_m[i]), float(f.down_m[i])
        lat, lon, alt = link.to_geodetic(north, east, down)
        return telemetry.Snapshot(
            time_boot_ms=self.time_ms,
            north_m=north,
            east_m=east,
            down_m=down,
            lat_deg=lat,
            lon_deg=lon,
            alt_amsl_m=alt,
            heading_rad=float(f.heading_rad[i]),
            airspeed_mps=float(f.airspeed_mps[i]),
            bank_rad=float(f.bank_rad[i]),
            pitch_rad=float(f.pitch_rad[i]),
            roll_rate_rps=float(f.roll_rate_rps[i]),
            pitch_rate_rps=float(f.pitch_rate_rps[i]),
            yaw_rate_rps=float(f.yaw_rate_rps[i]),
            turn_rate_rps=float(f.turn_rate_rps[i]),
        )

    def _build(self, link: VehicleLink, msg_id: int) -> Message | None:
        """Build message ``msg_id`` for ``link`` now; None if we cannot produce it."""
        ident = link.identity
        if msg_id == mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return telemetry.autopilot_version(link.sysid)
        if msg_id == mavlink2.MAVLINK_MSG_ID_HOME_POSITION:
            return telemetry.home_position(
                ident.home_lat_deg, ident.home_lon_deg, ident.home_alt_m, self.time_ms
            )
        fields = self._build_fields(link, msg_id)
        if fields is None:
            return None
        return telemetry.build(fields)

    def _build_fields(self, link: VehicleLink, msg_id: int) -> telemetry.Fields | None:
        """The hot messages as ``(class, values)``; None for the others."""
        i = link.index
        if msg_id == mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
            return telemetry.heartbeat_fields(link.mode, link.armed)
        if msg_id == mavlink2.MAVLINK_MSG_ID_SYS_STATUS:
            faulted = bool(self.fleet.fault_mask[i].any())
            departed = bool(link.counters.departures)
            return telemetry.sys_status_fields(
                rejected=link.rejected, faulted=faulted, departed=departed
            )
        if msg_id == mavlink2.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW:
            e, t, a, r = self.fleet.actuator_rad[i].tolist()
            limit = math.radians(link.params.get("FW_SURF_LIM"))
            return telemetry.servo_output_raw_fields(
                self.time_ms, (e, t, a, r), limit, THROTTLE_PWM_LIMIT
            )
        if msg_id not in HOT_SNAPSHOT_IDS:
            return None
        snap = self.snapshot(i)
        if msg_id == mavlink2.MAVLINK_MSG_ID_ATTITUDE:
            return telemetry.attitude_fields(snap)
        if msg_id == mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            return telemetry.global_position_int_fields(snap, link.identity.home_alt_m)
        if msg_id == mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return telemetry.local_position_ned_fields(snap)
        throttle = 0.5 + 0.5 * float(self.fleet.actuator_rad[i][1]) / THROTTLE_PWM_LIMIT
        return telemetry.vfr_hud_fields(snap, min(max(throttle, 0.0), 1.0))

    def _mrac_fields(self, link: VehicleLink) -> tuple[telemetry.Fields, telemetry.Fields]:
        """The MRAC status pair: MRAC_DEV (gains from nominal) and MRAC_ERR (eq 14 error)."""
        i = link.index
        return (
            telemetry.named_value_float_fields(
                self.time_ms, MRAC_DEVIATION_NAME, float(self.fleet.mrac_gain_norm[i])
            ),
            telemetry.named_value_float_fields(
                self.time_ms, MRAC_ERROR_NAME, float(self.fleet.mrac_error_norm[i])
            ),
        )

    def _emit_due(self, link: VehicleLink, now_ms: int) -> None:
        if now_ms >= link.next_heartbeat_ms:
            link.send_fields(telemetry.heartbeat_fields(link.mode, link.armed))
            link.next_heartbeat_ms = now_ms + HEARTBEAT_INTERVAL_MS
        if now_ms < link.next_stream_ms:
            return  # nothing due: most inner steps end here
        next_ms = now_ms + 10**9
        for name, stream in link.streams.items():
            if stream.interval_ms <= 0:
                continue
            if now_ms >= stream.next_ms:
                msg_id = STREAM_IDS[name]
                if msg_id == mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT:
                    for pair in self._mrac_fields(link):
                        link.send_fields(pair)
                elif (fields := self._build_fields(link, msg_id)) is not None:
                    link.send_fields(fields)
                elif (msg := self._build(link, msg_id)) is not None:
                    link.send(msg)
                # Keep the phase; if we fell far behind, restart from now.
                stream.next_ms += stream.interval_ms
                if stream.next_ms <= now_ms:
                    stream.next_ms = now_ms + stream.interval_ms
            next_ms = min(next_ms, stream.next_ms)
        link.next_stream_ms = next_ms


_HANDLERS: dict[str, Callable[[VehicleHost, VehicleLink, Message, Address], None]] = {
    "COMMAND_LONG": VehicleHost._on_command,
    "COMMAND_INT": VehicleHost._on_command,
    "SET_POSITION_TARGET_LOCAL_NED": VehicleHost._on_position_target,
    "SET_ATTITUDE_TARGET": VehicleHost._on_attitude_target,
    "PARAM_REQUEST_LIST": VehicleHost._on_param_request_list,
    "PARAM_REQUEST_READ": VehicleHost._on_param_request_read,
    "PARAM_SET": VehicleHost._on_param_set,
    "SYSTEM_TIME": VehicleHost._on_system_time,
    "REQUEST_DATA_STREAM": VehicleHost._on_request_data_stream,
}
_COMMANDS: dict[int, Callable[[VehicleHost, VehicleLink, list[float], list[Message]], int]] = {
    mavlink2.MAV_CMD_COMPONENT_ARM_DISARM: VehicleHost._cmd_arm,
    mavlink2.MAV_CMD_DO_SET_MODE: VehicleHost._cmd_set_mode,
    mavlink2.MAV_CMD_INJECT_FAILURE: VehicleHost._cmd_inject_failure,
    mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL: VehicleHost._cmd_set_interval,
    mavlink2.MAV_CMD_GET_MESSAGE_INTERVAL: VehicleHost._cmd_get_interval,
    mavlink2.MAV_CMD_REQUEST_MESSAGE: VehicleHost._cmd_request_message,
    mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: VehicleHost._cmd_capabilities,
    mavlink2.MAV_CMD_DO_CHANGE_SPEED: VehicleHost._cmd_change_speed,
}


def _interval_ms(rate_hz: float) -> int:
    if not (math.isfinite(rate_hz) and rate_hz > 0.0):
        return 0
    return max(1, round(1000.0 / rate_hz))


def _stream_name(msg_id: float) -> str | None:
    if not math.isfinite(msg_id):
        return None
    for name, mid in STREAM_IDS.items():
        if mid == int(msg_id):
            return name
    return None


# ------------------------------------------------------------------ run loops


def flush(host: VehicleHost, sockets: Sequence[UdpEndpoint]) -> int:
    """Send every link's queued frames, each peer's batched into datagrams; returns datagrams.

    A step's telemetry (and in lockstep its "done at T", queued last) goes
    to a peer as one datagram of concatenated MAVLink 2 frames, in queue
    order (:meth:`VehicleLink.take_datagrams`).
    """
    sent = 0
    for link, sock in zip(host.links, sockets, strict=True):
        if link.outbox:
            for datagram, addr in link.take_datagrams():
                sent += int(sock.send_to(datagram, addr))
    return sent


def _drain(host: VehicleHost, sockets: Sequence[UdpEndpoint]) -> int:
    """Handle every datagram already queued on any socket (no waiting, one pass)."""
    handled = 0
    for i, sock in enumerate(sockets):
        for data, addr in sock.receive_ready():
            host.handle_datagram(data, addr, vehicle=i)
            handled += 1
    return handled


def _receive_all(host: VehicleHost, sockets: Sequence[UdpEndpoint], timeout_s: float) -> int:
    """Wait up to ``timeout_s`` for any socket, then drain and handle all of them."""
    try:
        readable, _, _ = select.select(sockets, [], [], max(0.0, timeout_s))
    except InterruptedError:
        return 0
    if not readable:
        return 0
    return _drain(host, sockets)


def run_realtime(
    host: VehicleHost,
    sockets: Sequence[UdpEndpoint],
    *,
    should_stop: Callable[[], bool],
    duration_s: float | None = None,
    clock: WallClock | None = None,
    max_catch_up_steps: int = 200,
    idle_timeout_s: float | None = None,
) -> None:
    """Step ``host`` on the wall clock at its inner rate, answering datagrams between steps.

    Waiting happens only inside ``select`` (bounded by the next step time),
    so a datagram is handled within one inner step of its arrival.
    ``idle_timeout_s`` ends the loop after that long (wall time) without any
    datagram received, None = never (``sim-vehicle --orphan-timeout``).
    """
    clock = clock or WallClock()
    host.emit_initial()
    flush(host, sockets)
    end_ms = None if duration_s is None else round(duration_s * 1000.0)
    last_rx_s = wall_s()
    while not should_stop():
        if idle_timeout_s is not None and wall_s() - last_rx_s > idle_timeout_s:
            break
        now_ms = math.floor(clock.now_s() * 1000.0)
        target_ms = now_ms if end_ms is None else min(now_ms, end_ms)
        # Bounded catch-up: after a stall we skip ahead rather than spin forever.
        if target_ms - host.time_ms > max_catch_up_steps * host.dt_ms:
            host.step_to_ms(host.time_ms + max_catch_up_steps * host.dt_ms)
        else:
            host.step_to_ms(target_ms)
        host.discard_lockstep()
        flush(host, sockets)
        if end_ms is not None and host.time_ms + host.dt_ms > end_ms:
            break
        wait_s = (host.time_ms + host.dt_ms) / 1000.0 - clock.now_s()
        if _receive_all(host, sockets, min(max(wait_s, 0.0), 0.1)):
            last_rx_s = wall_s()
        flush(host, sockets)


def run_lockstep(
    host: VehicleHost,
    sockets: Sequence[UdpEndpoint],
    *,
    should_stop: Callable[[], bool],
    idle_timeout_s: float | None = None,
    poll_s: float = 0.1,
    wait_s: float = LOCKSTEP_WAIT_S,
) -> None:
    """Advance only on SYSTEM_TIME(time_unix_usec = 0) requests (docs/CONTRACTS.md).

    Everything that arrived before the request is applied first (every
    socket is drained until empty). The host steps to T once every hosted
    vehicle asked for T (:meth:`VehicleHost.lockstep_ready`), so each
    vehicle's setpoints for the tick are in, or once ``wait_s`` of wall
    time passed since a request first needed a step (a vehicle whose GCS
    fell silent is then stepped without and not waited for again until it
    asks). It queues the telemetry of each inner step and each vehicle's
    "done at T", and sends them to each peer, per vehicle socket, as one
    datagram. ``idle_timeout_s`` ends the loop after that long without any
    datagram (wall time), None = never.
    """
    host.emit_initial()
    flush(host, sockets)
    last_rx_s = wall_s()
    waiting_since: float | None = None
    while not should_stop():
        timeout = poll_s
        if waiting_since is not None:
            timeout = min(poll_s, max(0.0, waiting_since + wait_s - wall_s()))
        got = _receive_all(host, sockets, timeout)
        if got:
            last_rx_s = wall_s()
        if host.lockstep_ready():
            host.finish_lockstep(force=False)
            waiting_since = None
        elif host.pending_lockstep_ms() is not None:
            now = wall_s()
            if waiting_since is None:
                waiting_since = now
            elif now - waiting_since >= wait_s:
                host.finish_lockstep(force=True)
                waiting_since = None
        flush(host, sockets)
        if idle_timeout_s is not None and wall_s() - last_rx_s > idle_timeout_s:
            break
