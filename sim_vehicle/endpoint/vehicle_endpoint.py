"""One simulated vehicle's MAVLink endpoint state: identity, codec, mode, streams, outbox.

:class:`VehicleEndpoint` is the record every microservice module works on
(commands, parameters, offboard, streams, lockstep, failures): the vehicle's
sysid and home, its codec and parameter table, its flight mode and last
setpoint, its stream schedule, its GCS peers and the frames queued for them,
and what it counted. It is plain state with the outbox operations; the
services hold the rules. Pure: no sockets, no clock.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

from mavlayer.codec import MavlinkCodec, MAVLinkMessage
from mavlayer.geodesy import GeodeticFn
from mavlayer.modes import FlightMode, PlaneMode
from mavlayer.udp import Address
from sim_vehicle.endpoint import telemetry
from sim_vehicle.endpoint.battery_pack import BatteryState
from sim_vehicle.endpoint.mission_items import MissionPlans
from sim_vehicle.endpoint.params import ParamTable

logger = logging.getLogger(__name__)

Message = MAVLinkMessage


@dataclass
class EndpointCounters:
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
    crashes: int = 0
    """1 once the fleet latched this vehicle as crashed into the ground (announced once)."""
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
    """0..3 = elevator, throttle, aileron, rudder (mavlayer.profile.ACTUATOR_NAMES)."""
    stuck_deg: float
    """Stuck value, degrees; NaN = the surface's position at injection."""
    done: bool = False


@dataclass
class GuidedState:
    """What the ArduPlane dialect keeps per vehicle (``sim-vehicle --autopilot ardupilot``)."""

    forced_roll_rad: float = 0.0
    """Roll forced by the last SET_ATTITUDE_TARGET, rad (clamped to ROLL_LIMIT_DEG)."""
    forced_roll_ms: int | None = None
    """When it arrived (ArduPlane holds it for 3 s); None: never."""
    centre_m: tuple[float, float] | None = None
    """(north, east) the GUIDED, LOITER or RTL circle is flown around."""
    target_heading_rad: float | None = None
    """MAV_CMD_GUIDED_CHANGE_HEADING target (None: none)."""
    heading_bank_rad: float = 0.0
    """Bank limit of the heading hold (from the command's lateral acceleration)."""
    last_gcs_heartbeat_ms: int | None = None
    """Last HEARTBEAT from the GCS (sysid 255), simulation time; None: none yet."""
    failsafe_stage: int = 0
    """GCS failsafe: 0 none, 1 short event on, 2 long event on."""


@dataclass
class NavState:
    """Where the autopilot's own navigation (AUTO, RTL) stands, per vehicle."""

    plan_id: int = -1
    """The flight plan's opaque id the cached waypoints are of (-1: read it again)."""
    points_m: list[tuple[float, float] | None] = field(default_factory=list)
    """Each flight-plan item's (north, east) from home, m (None: not positional)."""
    leg_start_m: tuple[float, float] | None = None
    """Where the current leg starts (None: from where the vehicle is when it is flown)."""
    loiter_centre_m: tuple[float, float] | None = None
    """Centre of the circle being flown (a loiter item, the mission's end, home)."""
    loiter_radius_m: float = 0.0
    """Its radius, m (0: NAV_LOITER_RAD)."""
    loiter_direction: int = 1
    """+1 clockwise, -1 counter-clockwise."""
    loiter_until_ms: int | None = None
    """A timed loiter item ends then (None: not timed)."""
    speed_mps: float = math.nan
    """A mission's DO_CHANGE_SPEED (NaN: trim)."""
    next_ms: int = 0
    """When the navigation is next updated (simulation time)."""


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


def join_frames(frames: list[bytes], max_bytes: int) -> list[bytes]:
    """``frames`` concatenated in order into datagrams, each closed before it would exceed
    ``max_bytes`` (a frame longer than that goes alone).

    MAVLink 2 frames are self-delimiting, so a receiver splits them again.
    """
    datagrams: list[bytes] = []
    parts: list[bytes] = []
    size = 0
    for frame in frames:
        if parts and size + len(frame) > max_bytes:
            datagrams.append(b"".join(parts))
            parts, size = [], 0
        parts.append(frame)
        size += len(frame)
    if parts:
        datagrams.append(b"".join(parts))
    return datagrams


@dataclass
class VehicleEndpoint:
    """One vehicle's MAVLink state: codec, params, mode, streams, peers, outbox."""

    index: int
    """The vehicle's index in the fleet."""
    identity: VehicleIdentity
    codec: MavlinkCodec
    params: ParamTable
    to_geodetic: GeodeticFn
    mode: FlightMode | PlaneMode = FlightMode.MANUAL
    """PX4's modes, or ArduPlane's in the ArduPlane dialect."""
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
    counters: EndpointCounters = field(default_factory=EndpointCounters)
    faults: list[TimedFault] = field(default_factory=list)
    lockstep_replies: list[Address] = field(default_factory=list)
    lockstep_target_ms: int | None = None
    """The latest lockstep time this vehicle's GCS requested since its last "done"."""
    lockstep_silent: bool = False
    """Its GCS missed a host step (wall wait passed): not waited for until it asks again."""
    last_reject_text_ms: int = -10_000
    """When the last "Rejected: ..." STATUSTEXT went out (at most one a second)."""
    last_signing_text_ms: int = -(10**9)
    """When the last signing-refusal STATUSTEXT went out."""
    signing_report_due: bool = False
    """Frames were refused by signing since the last STATUSTEXT about it."""
    guided: GuidedState = field(default_factory=GuidedState)
    """ArduPlane-dialect state (unused in PX4's)."""
    mission: MissionPlans = field(default_factory=MissionPlans)
    """The stored flight plan, fence and rally points, the upload in progress."""
    nav: NavState = field(default_factory=NavState)
    """The autopilot's own navigation (AUTO, RTL)."""
    battery: BatteryState = field(default_factory=BatteryState)
    """The simulated battery."""
    next_housekeeping_ms: int = 0
    """When the slow work (upload timeouts, the battery's sample) is next looked at."""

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

    def send_text(self, severity: int, text: str, addr: Address | None = None) -> None:
        """Queue a STATUSTEXT (and log it)."""
        logger.info("vehicle %d: %s", self.sysid, text)
        self.send(telemetry.statustext(severity, text), addr)

    def announce_state(self) -> None:
        """An extra HEARTBEAT right after a mode or arming change, so a GCS sees it at once."""
        self.send_fields(telemetry.heartbeat_fields(self.mode, self.armed))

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
        is at most 280 bytes; :func:`join_frames`). A peer's datagrams come
        together, the peers in the order their first frame was queued.
        """
        by_peer: dict[Address, list[bytes]] = {}
        peers = self.peers
        for frame, addr in self.outbox:
            for dest in peers if addr is None else (addr,):
                by_peer.setdefault(dest, []).append(frame)
        self.outbox.clear()
        return [
            (datagram, dest)
            for dest, frames in by_peer.items()
            for datagram in join_frames(frames, max_bytes)
        ]
