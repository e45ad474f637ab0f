"""One MAVLink 2 link per vehicle over UDP: heartbeat, arming, offboard, setpoints, loss.

The manager is a GCS (sysid 255, component 190). A :class:`VehicleLink` owns
one connected UDP socket to one vehicle endpoint and keeps, from the
telemetry it decodes, the vehicle's :class:`mavform.laws.signals.VehicleState` in
the scenario's NED frame around the scenario's home (from
GLOBAL_POSITION_INT, so a real autopilot whose EKF origin differs still fits
the same frame). It drives the vehicle into OFFBOARD with COMMAND_ACK checks
and bounded retries, streams the outer loop's (v, omega) as setpoints
(eq 9's v_i, omega_i; DESIGN.md "MAVLink profile"), declares the link lost
after 3 s of simulation time without HEARTBEAT and re-arms / re-enters
OFFBOARD when it returns. ADSB_VEHICLE on any link is handed up as traffic.

Every outgoing datagram passes through ``tx_filter`` and every incoming one
through ``rx_filter`` (identity by default): the seam for link impairment.
All timing is simulation time handed in by the caller (``now_s``); this
module never reads a clock.
"""

from __future__ import annotations

import enum
import logging
import math
import socket
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from operator import attrgetter, itemgetter
from typing import Any, Literal

from pymavlink.dialects.v20 import common as mavlink2

from mavform.laws.signals import Obstacle, VehicleState, VelocityCommand
from mavlayer.codec import (
    MAVLINK2_STX,
    MavlinkCodec,
    split_frames,
)
from mavlayer.codec import (
    _crc16_mcrf4xx as crc16_mcrf4xx,  # the codec's fast CRC (fastcrc when present)
)
from mavlayer.errors import MavformError
from mavlayer.flight import coordinated_bank_rad_scalar, coordinated_turn_rate_rps_scalar
from mavlayer.modes import FlightMode
from mavlayer.profile import (
    ATTITUDE_MASK_IGNORE_RATES,
    DEPARTED_TEXT_PREFIX,
    GCS_COMPID,
    GCS_SYSID,
    MRAC_DEVIATION_NAME,
    MRAC_ERROR_NAME,
    SIGNING_TEXT_PREFIX,
    VELOCITY_YAWRATE_MASK,
)

log = logging.getLogger(__name__)


DatagramFilter = Callable[[bytes], Iterable[bytes]]
"""Maps one datagram to the datagrams to deliver now (drop: none; duplicate: two)."""


def identity_filter(datagram: bytes) -> tuple[bytes, ...]:
    """The default filter: deliver every datagram unchanged."""
    return (datagram,)


class LinkError(MavformError):
    """A link could not be set up (bad address, socket failure)."""


_HANDLED_FIELDS: dict[int, tuple[str, ...]] = {
    mavlink2.MAVLINK_MSG_ID_HEARTBEAT: ("type", "base_mode", "custom_mode"),
    mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME: ("time_unix_usec", "time_boot_ms"),
    mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: (
        "time_boot_ms",
        "lat",
        "lon",
        "alt",
        "vx",
        "vy",
        "hdg",
    ),
    mavlink2.MAVLINK_MSG_ID_ATTITUDE: (
        "roll",
        "pitch",
        "yaw",
        "rollspeed",
        "pitchspeed",
        "yawspeed",
    ),
    mavlink2.MAVLINK_MSG_ID_COMMAND_ACK: ("command", "result"),
    mavlink2.MAVLINK_MSG_ID_ADSB_VEHICLE: (
        "ICAO_address",
        "lat",
        "lon",
        "altitude",
        "heading",
        "hor_velocity",
        "flags",
    ),
    mavlink2.MAVLINK_MSG_ID_STATUSTEXT: ("severity", "text"),
    mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: ("name", "value"),
}
"""The messages the manager reads, and the fields it reads of each (handler order)."""


@dataclass(frozen=True)
class _FastSpec:
    """How the fast receive path checks and (for handled ids) unpacks one message id."""

    size: int
    """Full payload size; MAVLink 2 trims trailing zeros, so shorter payloads are padded."""
    crc_extra: bytes
    unpack: Callable[[Any], tuple[Any, ...]] | None
    """The message's wire ``struct`` unpack, or None: checked and logged, not decoded."""
    pick: Callable[[tuple[Any, ...]], tuple[Any, ...]] | None
    """Wire-order values -> the handled fields, in :data:`_HANDLED_FIELDS` order."""


def _fast_spec(msg_id: int) -> _FastSpec | None:
    """The fast-path spec of ``msg_id``; None for ids outside the dialect or with arrays."""
    cls = mavlink2.mavlink_map.get(msg_id)
    if cls is None:
        return None
    names = _HANDLED_FIELDS.get(msg_id)
    extra = bytes([cls.crc_extra])
    if names is None:
        return _FastSpec(cls.unpacker.size, extra, None, None)
    wire = list(cls.ordered_fieldnames)
    return _FastSpec(
        cls.unpacker.size, extra, cls.unpacker.unpack, itemgetter(*(wire.index(n) for n in names))
    )


def _text_of(raw: object) -> str:
    """A MAVLink char array as text (pymavlink gives str, the fast path NUL-padded bytes)."""
    if isinstance(raw, bytes | bytearray):
        return raw.split(b"\0", 1)[0].decode("ascii", "replace")
    return str(raw)


# --- WGS-84 local frame -----------------------------------------------------

_WGS84_A_M = 6378137.0
_WGS84_F = 1.0 / 298.257223563
_WGS84_E2 = _WGS84_F * (2.0 - _WGS84_F)


@dataclass(frozen=True)
class Home:
    """The scenario's home: origin of the local NED frame."""

    lat_deg: float
    """Latitude, degrees (WGS-84)."""
    lon_deg: float
    """Longitude, degrees (WGS-84)."""
    alt_m: float
    """Altitude above mean sea level, metres."""


class LocalFrame:
    """Exact WGS-84 geodetic <-> local tangent-plane NED conversion around a home."""

    def __init__(self, home: Home) -> None:
        self.home = home
        lat = math.radians(home.lat_deg)
        lon = math.radians(home.lon_deg)
        self._sl, self._cl = math.sin(lat), math.cos(lat)
        self._so, self._co = math.sin(lon), math.cos(lon)
        self._origin = _to_ecef(lat, lon, home.alt_m)

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """Geodetic position -> (north_m, east_m, down_m) around home."""
        x, y, z = _to_ecef(math.radians(lat_deg), math.radians(lon_deg), alt_m)
        dx, dy, dz = x - self._origin[0], y - self._origin[1], z - self._origin[2]
        east = -self._so * dx + self._co * dy
        north = -self._sl * self._co * dx - self._sl * self._so * dy + self._cl * dz
        up = self._cl * self._co * dx + self._cl * self._so * dy + self._sl * dz
        return north, east, -up

    def to_geodetic(
        self, north_m: float, east_m: float, down_m: float
    ) -> tuple[float, float, float]:
        """Local NED position -> (lat_deg, lon_deg, alt_m)."""
        up = -down_m
        dx = -self._so * east_m - self._sl * self._co * north_m + self._cl * self._co * up
        dy = self._co * east_m - self._sl * self._so * north_m + self._cl * self._so * up
        dz = self._cl * north_m + self._sl * up
        x, y, z = self._origin[0] + dx, self._origin[1] + dy, self._origin[2] + dz
        lon = math.atan2(y, x)
        p = math.hypot(x, y)
        lat = math.atan2(z, p * (1.0 - _WGS84_E2))
        alt = 0.0
        for _ in range(5):  # converges to < 1 mm in 2-3 iterations near the surface
            s = math.sin(lat)
            n = _WGS84_A_M / math.sqrt(1.0 - _WGS84_E2 * s * s)
            alt = p / math.cos(lat) - n
            lat = math.atan2(z, p * (1.0 - _WGS84_E2 * n / (n + alt)))
        return math.degrees(lat), math.degrees(lon), alt


def _to_ecef(lat_rad: float, lon_rad: float, alt_m: float) -> tuple[float, float, float]:
    s = math.sin(lat_rad)
    n = _WGS84_A_M / math.sqrt(1.0 - _WGS84_E2 * s * s)
    c = math.cos(lat_rad)
    return (
        (n + alt_m) * c * math.cos(lon_rad),
        (n + alt_m) * c * math.sin(lon_rad),
        (n * (1.0 - _WGS84_E2) + alt_m) * s,
    )


# --- configuration and counters --------------------------------------------


@dataclass(frozen=True)
class LinkConfig:
    """How the manager talks to one vehicle."""

    sysid: int
    """The vehicle's MAVLink system id."""
    host: str
    """The vehicle endpoint's address (127.0.0.1 in tests)."""
    port: int
    """The vehicle endpoint's UDP port."""
    home: Home
    """Origin of the scenario's NED frame."""
    profile: Literal["velocity", "attitude"] = "velocity"
    """Setpoint profile: velocity + yaw rate, or attitude + speed (porting profile)."""
    setpoint_rate_hz: float = 20.0
    """How often setpoints are sent, Hz."""
    heartbeat_period_s: float = 1.0
    """GCS heartbeat period, seconds."""
    link_timeout_s: float = 3.0
    """No HEARTBEAT for this long (simulation time): the link is lost."""
    command_retry_s: float = 0.5
    """Wait this long for a COMMAND_ACK before resending."""
    command_attempts: int = 6
    """Attempts per command before giving up (then the sequence restarts later)."""
    telemetry_rate_hz: float = 20.0
    """Requested rate of GLOBAL_POSITION_INT and ATTITUDE, Hz."""
    quiet_streams: tuple[int, ...] = (
        mavlink2.MAVLINK_MSG_ID_SYS_STATUS,
        mavlink2.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
        mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        mavlink2.MAVLINK_MSG_ID_VFR_HUD,
    )
    """Streams switched off (interval -1) to keep the lockstep path lean."""
    fly: bool = True
    """Arm and enter OFFBOARD (False: only listen, e.g. for the traffic source)."""
    map_vehicle_clock: bool = False
    """Express state times in the manager's clock (real time): ``time_boot_ms`` plus the
    smallest (receive time - vehicle time) seen since the link (re)connected. A vehicle
    started long before this manager (``--attach``) then dead-reckons correctly. False
    (lockstep): the vehicle's time *is* the manager's."""


@dataclass
class LinkCounters:
    """Per-link traffic and health counters."""

    tx_datagrams: int = 0
    tx_filtered_out: int = 0
    rx_datagrams: int = 0
    rx_messages: int = 0
    rx_bad: int = 0
    rx_rejected: int = 0
    rx_foreign: int = 0
    heartbeats: int = 0
    setpoints: int = 0
    commands_sent: int = 0
    commands_acked: int = 0
    commands_refused: int = 0
    commands_timed_out: int = 0
    losses: int = 0
    regains: int = 0
    adsb: int = 0

    def as_dict(self) -> dict[str, int]:
        """The counters as a plain dict (for metrics, the bus and logs)."""
        return dict(self.__dict__)


class Phase(enum.Enum):
    """Where a link's bring-up sequence stands."""

    WAITING = "waiting"
    """No heartbeat seen yet (or the link is lost)."""
    ARMING = "arming"
    OFFBOARD = "offboard"
    """Asking for OFFBOARD."""
    FLYING = "flying"
    """Armed, in OFFBOARD, setpoints flowing."""


@dataclass(frozen=True)
class TrafficReport:
    """One ADSB_VEHICLE report in the local frame."""

    icao: int
    time_s: float
    """Simulation time at which it was received."""
    north_m: float
    east_m: float
    down_m: float
    north_mps: float
    east_mps: float

    def obstacle_at(self, now_s: float) -> Obstacle:
        """The report dead-reckoned to ``now_s`` as an :class:`Obstacle` (eq 10)."""
        dt = max(0.0, now_s - self.time_s)
        return Obstacle(
            ident=f"traffic-{self.icao:06x}",
            kind="traffic",
            north_m=self.north_m + self.north_mps * dt,
            east_m=self.east_m + self.east_mps * dt,
            north_mps=self.north_mps,
            east_mps=self.east_mps,
        )


@dataclass
class _PendingCommand:
    command: int
    params: tuple[float, ...]
    sent_s: float
    attempts: int


EventSink = Callable[[dict[str, object]], None]


@dataclass
class _Telemetry:
    time_s: float = -1.0
    north_m: float = 0.0
    east_m: float = 0.0
    down_m: float = 0.0
    course_rad: float = 0.0
    speed_mps: float = 0.0
    bank_rad: float = 0.0
    yaw_rad: float = 0.0
    pitch_rad: float = 0.0
    have_position: bool = False
    have_attitude: bool = False
    mrac_gain_norm: float | None = None
    """Latest NAMED_VALUE_FLOAT MRAC_DEV (None until one arrives)."""
    mrac_error_norm: float | None = None
    """Latest NAMED_VALUE_FLOAT MRAC_ERR (None until one arrives)."""
    raw: dict[str, float] = field(default_factory=dict)


class VehicleLink:
    """The manager's MAVLink link to one vehicle over one connected UDP socket."""

    def __init__(
        self,
        config: LinkConfig,
        *,
        tx_filter: DatagramFilter = identity_filter,
        rx_filter: DatagramFilter = identity_filter,
        frame_sink: Callable[[float, bytes], None] | None = None,
        event_sink: EventSink | None = None,
        codec: MavlinkCodec | None = None,
    ) -> None:
        self.config = config
        self.counters = LinkCounters()
        self._tx_filter = tx_filter
        self._rx_filter = rx_filter
        self._rx_identity = rx_filter is identity_filter
        # With no impairment filter, frames of one tick share one datagram (MAVLink
        # allows several frames per datagram): half the sends and wake-ups in lockstep.
        # A filter sees one frame per datagram, so it can judge each (e.g. SYSTEM_TIME).
        self.batching = tx_filter is identity_filter
        self._batch: list[bytes] = []
        self._frame_sink = frame_sink
        self._event_sink = event_sink
        self._frame = LocalFrame(config.home)
        self.codec = codec or MavlinkCodec(GCS_SYSID, GCS_COMPID)
        self._mav = self.codec.mav
        try:
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._sock.bind(("127.0.0.1" if config.host.startswith("127.") else "", 0))
            self._sock.connect((config.host, config.port))
            self._sock.setblocking(False)
        except OSError as exc:
            raise LinkError(f"cannot open link to {config.host}:{config.port}: {exc}") from exc
        self._telemetry = _Telemetry()
        self._clock_offset_s: float | None = None
        """Manager time minus vehicle time (``map_vehicle_clock``), smallest seen."""
        self._state: VehicleState | None = None
        self._specs: dict[int, _FastSpec | None] = {}
        self._handlers: dict[int, Callable[..., None]] = {
            mavlink2.MAVLINK_MSG_ID_HEARTBEAT: self._on_heartbeat,
            mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME: self._on_system_time,
            mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._on_position,
            mavlink2.MAVLINK_MSG_ID_ATTITUDE: self._on_attitude,
            mavlink2.MAVLINK_MSG_ID_COMMAND_ACK: self._on_ack,
            mavlink2.MAVLINK_MSG_ID_STATUSTEXT: self._on_statustext,
            mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: self._on_named_value,
        }
        self.phase = Phase.WAITING
        self.link_ok = False
        self.ever_connected = False
        self.armed = False
        self.mode: FlightMode | None = None
        self.last_heartbeat_s: float | None = None
        self.done_ms: int | None = None
        """Time of the last lockstep "done at T" (SYSTEM_TIME with time_unix_usec 0)."""
        self._last_heartbeat_tx_s: float | None = None
        self._last_setpoint_s: float | None = None
        self._pending: _PendingCommand | None = None
        self._streams_requested = False
        self._stream_queue: list[tuple[int, float]] = []
        self._command: VelocityCommand | None = None
        self._now_s = 0.0
        self.acks: list[tuple[int, int]] = []
        """(command, result) of every COMMAND_ACK received, in order."""
        self.traffic: list[TrafficReport] = []
        """ADSB_VEHICLE reports received since the caller last cleared this list."""

    # --- transport ----------------------------------------------------------

    def fileno(self) -> int:
        """The socket's descriptor (for select)."""
        return self._sock.fileno()

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()

    def _send(self, msg: mavlink2.MAVLink_message) -> None:
        self._send_frame(self.codec.encode(msg))

    def _send_fields(self, msg_class: type[Any], *fields: Any) -> None:
        """Send ``msg_class(*fields)`` packed by the codec's struct path (same bytes)."""
        self._send_frame(self.codec.encode_fields(msg_class, fields))

    def _send_frame(self, frame: bytes) -> None:
        if self._frame_sink is not None:
            self._frame_sink(self._now_s, frame)
        if self.batching:
            self._batch.append(frame)
            return
        delivered = 0
        for datagram in self._tx_filter(frame):
            # A refused send (nothing listens yet: ICMP on loopback) is not fatal.
            delivered += self._raw_send(datagram)
        if delivered == 0:
            self.counters.tx_filtered_out += 1

    def receive(self, now_s: float, max_datagrams: int = 1000) -> int:
        """Read and decode up to ``max_datagrams`` waiting datagrams; returns how many were read.

        ``max_datagrams = 1`` after a ``select`` said readable costs one system call
        (no extra ``recv`` to learn that the queue is empty).
        """
        self._now_s = now_s
        count = 0
        recv = self._sock.recv
        while count < max_datagrams:
            try:
                data = recv(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                # ECONNREFUSED from an earlier send to a port nobody holds.
                continue
            count += 1
            if self._rx_identity:
                self.counters.rx_datagrams += 1
                self._decode(data, now_s)
                continue
            for datagram in self._rx_filter(data):
                self.counters.rx_datagrams += 1
                self._decode(datagram, now_s)
        return count

    def flush(self) -> None:
        """Send the frames batched since the last flush as one datagram."""
        if self._batch:
            self._raw_send(b"".join(self._batch))
            self._batch.clear()

    def poll_filters(self, now_s: float) -> None:
        """Release what delaying filters hold (filters with a ``poll()`` method)."""
        self._now_s = now_s
        tx_poll = getattr(self._tx_filter, "poll", None)
        if tx_poll is not None:
            for datagram in tx_poll():
                self._raw_send(datagram)
        rx_poll = getattr(self._rx_filter, "poll", None)
        if rx_poll is not None:
            for datagram in rx_poll():
                self.counters.rx_datagrams += 1
                self._decode(datagram, now_s)

    def _raw_send(self, datagram: bytes) -> bool:
        try:
            self._sock.send(datagram)
        except OSError:
            return False
        self.counters.tx_datagrams += 1
        return True

    def _decode(self, datagram: bytes, now_s: float) -> None:
        self._now_s = now_s
        stats = self.codec.stats
        bad_before = stats.rejected
        frames = None if self.codec.signing_enabled else split_frames(datagram)
        if frames is None:
            # Signed frames, garbage or a truncated tail: pymavlink's checked parser.
            self._decode_slow(datagram, now_s)
        else:
            stats.datagrams += 1
            for frame in frames:
                self._decode_frame(frame, now_s)
        self.counters.rx_bad += stats.rejected - bad_before

    def _decode_slow(self, data: bytes, now_s: float) -> None:
        for msg in self.codec.decode(data):
            self.counters.rx_messages += 1
            try:
                self.handle_message(msg, now_s)
            except (ValueError, OverflowError, AttributeError, TypeError):
                self.counters.rx_rejected += 1

    def _decode_frame(self, frame: bytearray, now_s: float) -> None:
        """Fast path for one unsigned MAVLink 2 frame: CRC, then unpack only what is read.

        The checks are pymavlink's (CRC with the message's CRC extra, payloads
        trimmed of trailing zeros padded back, longer ones cut); frames this path
        does not cover (MAVLink 1, incompatibility flags, unknown ids) take it.
        """
        if frame[0] != MAVLINK2_STX or frame[2]:
            self._decode_slow(bytes(frame), now_s)
            return
        msg_id = frame[7] | frame[8] << 8 | frame[9] << 16
        specs = self._specs
        if msg_id in specs:
            spec = specs[msg_id]
        else:
            spec = specs[msg_id] = _fast_spec(msg_id)
        if spec is None:
            self._decode_slow(bytes(frame), now_s)
            return
        end = 10 + frame[1]
        stats = self.codec.stats
        if crc16_mcrf4xx(frame[1:end] + spec.crc_extra) != frame[end] | frame[end + 1] << 8:
            stats.bad_crc += 1
            return
        stats.messages += 1
        self.counters.rx_messages += 1
        args: tuple[Any, ...] | None = None
        try:
            if spec.unpack is not None and spec.pick is not None:
                payload = frame[10:end]
                missing = spec.size - len(payload)
                if missing > 0:
                    payload += bytes(missing)
                elif missing < 0:
                    del payload[spec.size :]
                args = spec.pick(spec.unpack(payload))
            self._dispatch(msg_id, frame[5], frame[6], args, frame, now_s)
        except (ValueError, OverflowError, AttributeError, TypeError):
            self.counters.rx_rejected += 1

    # --- decoding -----------------------------------------------------------

    def handle_message(self, msg: mavlink2.MAVLink_message, now_s: float) -> None:
        """Apply one decoded (pymavlink) message to the link's view of the vehicle."""
        msg_id = msg.get_msgId()
        names = _HANDLED_FIELDS.get(msg_id)
        args = attrgetter(*names)(msg) if names is not None else None
        self._dispatch(
            msg_id, msg.get_srcSystem(), msg.get_srcComponent(), args, msg.get_msgbuf(), now_s
        )

    def _dispatch(
        self,
        msg_id: int,
        src_system: int,
        src_component: int,
        args: tuple[Any, ...] | None,
        frame: bytes | bytearray,
        now_s: float,
    ) -> None:
        """One checked message: traffic from anyone, the rest only from our vehicle."""
        if msg_id == mavlink2.MAVLINK_MSG_ID_ADSB_VEHICLE:
            if args is not None:
                self._on_adsb(now_s, *args)
            return
        if src_system != self.config.sysid:
            self.counters.rx_foreign += 1
            return
        if self._frame_sink is not None:
            self._frame_sink(now_s, bytes(frame))
        if not self.ever_connected and src_component == 1:
            # First contact on any frame of the autopilot; loss is judged on HEARTBEAT.
            self.last_heartbeat_s = now_s
            self._connect()
        if args is not None:
            handler = self._handlers.get(msg_id)
            if handler is not None:
                handler(now_s, src_component, *args)

    def _on_system_time(
        self, _now_s: float, _component: int, time_unix_usec: int, time_boot_ms: int
    ) -> None:
        if time_unix_usec == 0:
            self.done_ms = int(time_boot_ms)

    def _on_position(
        self,
        now_s: float,
        _component: int,
        time_boot_ms: int,
        lat_e7: int,
        lon_e7: int,
        alt_mm: int,
        vx_cmps: int,
        vy_cmps: int,
        hdg_cdeg: int,
    ) -> None:
        north, east, down = self._frame.to_ned(lat_e7 * 1e-7, lon_e7 * 1e-7, alt_mm * 1e-3)
        vn, ve = vx_cmps * 0.01, vy_cmps * 0.01
        speed = math.hypot(vn, ve)
        if not math.isfinite(north + east + down):
            raise ValueError("non-finite position")
        t = self._telemetry
        t.time_s = time_boot_ms * 1e-3
        if self.config.map_vehicle_clock:
            sample = now_s - t.time_s
            offset = self._clock_offset_s
            if offset is None or sample < offset or sample > offset + self.config.link_timeout_s:
                offset = self._clock_offset_s = sample  # first, faster, or a restarted clock
            t.time_s += offset
        t.north_m, t.east_m, t.down_m, t.speed_mps = north, east, down, speed
        if speed > 0.5:
            t.course_rad = math.atan2(ve, vn)
        elif hdg_cdeg != 65535:
            t.course_rad = math.radians(hdg_cdeg * 0.01)
        else:
            t.course_rad = t.yaw_rad
        t.have_position = True
        self._state = None

    def _on_attitude(
        self,
        _now_s: float,
        _component: int,
        roll: float,
        pitch: float,
        yaw: float,
        p: float,
        q: float,
        r: float,
    ) -> None:
        if not math.isfinite(roll + pitch + yaw + p + q + r):
            raise ValueError("non-finite attitude")
        t = self._telemetry
        t.bank_rad = float(roll)
        t.yaw_rad = float(yaw)
        # Body rates are perturbations of the inner-loop model and need not match the
        # kinematics; the turn rate is taken from the coordinated turn instead (eq 1:
        # psi' = g tan(phi) / v), which holds for the sim and for a coordinated real turn.
        t.pitch_rad = float(pitch)
        t.have_attitude = True
        self._state = None

    def _on_heartbeat(
        self, now_s: float, component: int, mav_type: int, base_mode: int, custom_mode: int
    ) -> None:
        if component != 1 and mav_type == mavlink2.MAV_TYPE_GCS:
            return  # another GCS component of the vehicle's system, not its autopilot
        self.counters.heartbeats += 1
        self.last_heartbeat_s = now_s
        self.armed = bool(base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
        self.mode = FlightMode.from_custom_mode(int(custom_mode))
        if not self.link_ok:
            self._connect()
        if self.phase is Phase.FLYING and not (self.armed and self.mode is FlightMode.OFFBOARD):
            # Failsafe (loiter) or a disarm: bring it back.
            self._event("left_offboard", mode=self.mode.name if self.mode else "unknown")
            self.phase = Phase.ARMING if not self.armed else Phase.OFFBOARD
            self._pending = None

    def _on_statustext(self, _now_s: float, _component: int, severity: int, raw: object) -> None:
        """Forward the vehicle's signing-refusal and departure texts as events."""
        text = _text_of(raw)
        if text.startswith(SIGNING_TEXT_PREFIX):
            self._event("signing_refused", text=text, severity=int(severity))
        elif text.startswith(DEPARTED_TEXT_PREFIX):
            self._event("departed", text=text, severity=int(severity))

    def _on_named_value(self, _now_s: float, _component: int, raw: object, value: float) -> None:
        """MRAC status (NAMED_VALUE_FLOAT MRAC_DEV, MRAC_ERR); non-finite values are rejected."""
        name = _text_of(raw)
        if name not in (MRAC_DEVIATION_NAME, MRAC_ERROR_NAME):
            return
        value = float(value)
        if not math.isfinite(value) or value < 0.0:
            raise ValueError(f"bad {name} {value!r}")
        if name == MRAC_DEVIATION_NAME:
            self._telemetry.mrac_gain_norm = value
        else:
            self._telemetry.mrac_error_norm = value

    def _connect(self) -> None:
        self.link_ok = True
        self._clock_offset_s = None  # the vehicle may have restarted its clock
        if self.ever_connected:
            self.counters.regains += 1
            self._event("link_regained")
        self.ever_connected = True
        self._streams_requested = False

    def _on_ack(self, _now_s: float, _component: int, command: int, result: int) -> None:
        self.acks.append((int(command), int(result)))
        pending = self._pending
        if pending is None or int(command) != pending.command:
            return
        self._pending = None
        if result == mavlink2.MAV_RESULT_ACCEPTED:
            self.counters.commands_acked += 1
            if pending.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
                self.armed = True
                self.phase = Phase.OFFBOARD
            elif pending.command == mavlink2.MAV_CMD_DO_SET_MODE:
                self.mode = FlightMode.OFFBOARD
                self.phase = Phase.FLYING
                self._event("offboard")
        elif result != mavlink2.MAV_RESULT_IN_PROGRESS:
            self.counters.commands_refused += 1

    def _on_adsb(
        self,
        now_s: float,
        icao: int,
        lat_e7: int,
        lon_e7: int,
        altitude_mm: int,
        heading_cdeg: int,
        hor_velocity_cmps: int,
        flags: int,
    ) -> None:
        if not flags & mavlink2.ADSB_FLAGS_VALID_COORDS:
            return
        north, east, down = self._frame.to_ned(lat_e7 * 1e-7, lon_e7 * 1e-7, altitude_mm * 1e-3)
        vn = ve = 0.0
        if flags & mavlink2.ADSB_FLAGS_VALID_VELOCITY and flags & mavlink2.ADSB_FLAGS_VALID_HEADING:
            speed = hor_velocity_cmps * 0.01
            heading = math.radians(heading_cdeg * 0.01)
            vn, ve = speed * math.cos(heading), speed * math.sin(heading)
        values = (north, east, down, vn, ve)
        if not all(math.isfinite(v) for v in values):
            raise ValueError("non-finite traffic")
        self.counters.adsb += 1
        self.traffic.append(TrafficReport(int(icao), now_s, *values))

    # --- the vehicle as the manager sees it ---------------------------------

    @property
    def state(self) -> VehicleState | None:
        """The latest decoded state, or None before position and attitude arrived."""
        if self._state is not None:
            return self._state
        t = self._telemetry
        if not (t.have_position and t.have_attitude):
            return None
        self._state = VehicleState(
            sysid=self.config.sysid,
            time_s=t.time_s,
            north_m=t.north_m,
            east_m=t.east_m,
            down_m=t.down_m,
            heading_rad=t.course_rad,
            speed_mps=t.speed_mps,
            turn_rate_rps=coordinated_turn_rate_rps_scalar(
                t.speed_mps, t.bank_rad, min_speed_mps=1.0
            ),
            bank_rad=t.bank_rad,
        )
        return self._state

    @property
    def mrac_gain_norm(self) -> float | None:
        """The vehicle's latest MRAC_DEV (adaptive gains' distance from nominal), or None."""
        return self._telemetry.mrac_gain_norm

    @property
    def mrac_error_norm(self) -> float | None:
        """The vehicle's latest MRAC_ERR (reference-model tracking error, eq 14), or None."""
        return self._telemetry.mrac_error_norm

    @property
    def flying(self) -> bool:
        """Armed, in OFFBOARD, link up."""
        return self.link_ok and self.phase is Phase.FLYING

    # --- sending ------------------------------------------------------------

    def set_command(self, command: VelocityCommand | None) -> None:
        """The setpoint to stream from now on (None: stop streaming)."""
        if command is not None and not (
            math.isfinite(command.speed_mps) and math.isfinite(command.turn_rate_rps)
        ):
            raise ValueError(f"non-finite command for sysid {command.sysid}")
        self._command = command

    def send_system_time(self, t_ms: int) -> None:
        """Lockstep clock master: ask the vehicle to step to ``t_ms`` (time_unix_usec 0).

        Sent last, after every frame batched this tick, then flushed; logged at T.
        """
        self._now_s = t_ms / 1000.0
        self._send_fields(mavlink2.MAVLink_system_time_message, 0, int(t_ms))
        self.flush()

    def send_heartbeat(self) -> None:
        """One GCS HEARTBEAT."""
        self._send_fields(
            mavlink2.MAVLink_heartbeat_message,
            mavlink2.MAV_TYPE_GCS,
            mavlink2.MAV_AUTOPILOT_INVALID,
            0,
            0,
            mavlink2.MAV_STATE_ACTIVE,
            3,  # mavlink_version, as pymavlink's heartbeat_encode
        )

    def send_param_set(self, name: str, value: float) -> None:
        """PARAM_SET of a REAL32 parameter on the vehicle's autopilot component."""
        self._send(
            self._mav.param_set_encode(
                self.config.sysid,
                1,
                name.encode("ascii"),
                float(value),
                mavlink2.MAV_PARAM_TYPE_REAL32,
            )
        )

    def send_command_long(self, command: int, *params: float) -> None:
        """A fire-and-forget COMMAND_LONG (its ACK lands in :attr:`acks`)."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.counters.commands_sent += 1
        self._send(self._mav.command_long_encode(self.config.sysid, 1, command, 0, *p[:7]))

    def inject_failure(self, instance: int, stuck: bool) -> None:
        """Servo MAV_CMD_INJECT_FAILURE; instance 1..4 = elevator, throttle, aileron, rudder."""

        failure_type = mavlink2.FAILURE_TYPE_STUCK if stuck else mavlink2.FAILURE_TYPE_OK
        self.send_command_long(
            mavlink2.MAV_CMD_INJECT_FAILURE,
            mavlink2.FAILURE_UNIT_SYSTEM_SERVO,
            failure_type,
            instance,
        )

    def _start_command(self, command: int, *params: float) -> None:
        self._pending = _PendingCommand(command, params, self._now_s, 1)
        self.send_command_long(command, *params)

    def _send_setpoint(self, now_s: float) -> None:
        cmd = self._command
        if cmd is None:
            return
        t_ms = round(now_s * 1000.0)
        if self.config.profile == "velocity":
            self._send_fields(
                mavlink2.MAVLink_set_position_target_local_ned_message,
                t_ms,
                self.config.sysid,
                1,
                mavlink2.MAV_FRAME_BODY_NED,
                VELOCITY_YAWRATE_MASK,
                0.0,
                0.0,
                0.0,
                cmd.speed_mps,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                cmd.turn_rate_rps,
            )
        else:
            bank = coordinated_bank_rad_scalar(cmd.speed_mps, cmd.turn_rate_rps)
            q = _quaternion_from_euler(bank, 0.0, 0.0)
            # Speed first (DO_CHANGE_SPEED airspeed), then the attitude target.
            self._send(
                self._mav.command_long_encode(
                    self.config.sysid,
                    1,
                    mavlink2.MAV_CMD_DO_CHANGE_SPEED,
                    0,
                    0.0,
                    cmd.speed_mps,
                    -1.0,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                )
            )
            self._send(
                self._mav.set_attitude_target_encode(
                    t_ms, self.config.sysid, 1, ATTITUDE_MASK_IGNORE_RATES, q, 0.0, 0.0, 0.0, 0.5
                )
            )
        self.counters.setpoints += 1

    def _request_streams(self) -> None:
        interval_us = 1e6 / self.config.telemetry_rate_hz
        wanted = (mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink2.MAVLINK_MSG_ID_ATTITUDE)
        for msg_id in wanted:
            self.send_command_long(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)
        for msg_id in self.config.quiet_streams:
            self.send_command_long(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, -1.0)
        self._streams_requested = True

    # --- the per-tick state machine ----------------------------------------

    def update(self, now_s: float) -> None:
        """Heartbeat, loss detection, bring-up sequence and setpoints at ``now_s``."""
        self._now_s = now_s
        cfg = self.config
        if (
            self._last_heartbeat_tx_s is None
            or now_s - self._last_heartbeat_tx_s >= cfg.heartbeat_period_s - 1e-9
        ):
            self.send_heartbeat()
            self._last_heartbeat_tx_s = now_s
        if (
            self.link_ok
            and self.last_heartbeat_s is not None
            and now_s - self.last_heartbeat_s > cfg.link_timeout_s
        ):
            self.link_ok = False
            self.counters.losses += 1
            self.phase = Phase.WAITING
            self._pending = None
            self._event("link_lost")
        if not self.link_ok:
            return
        if not self._streams_requested:
            self._request_streams()
        if not cfg.fly:
            return
        if self.phase is Phase.WAITING:
            self.phase = Phase.OFFBOARD if self.armed else Phase.ARMING
        # Setpoints flow before OFFBOARD is asked for (PX4 needs them first).
        period = 1.0 / cfg.setpoint_rate_hz
        if self._last_setpoint_s is None or now_s - self._last_setpoint_s >= period - 1e-9:
            self._send_setpoint(now_s)
            self._last_setpoint_s = now_s
        self._advance_bring_up(now_s)

    def _advance_bring_up(self, now_s: float) -> None:
        pending = self._pending
        if pending is not None:
            if now_s - pending.sent_s < self.config.command_retry_s - 1e-9:
                return
            if pending.attempts >= self.config.command_attempts:
                self.counters.commands_timed_out += 1
                self._event("command_failed", command=pending.command)
                self._pending = None
                return
            pending.attempts += 1
            pending.sent_s = now_s
            self.send_command_long(pending.command, *pending.params)
            return
        if self._command is None:
            return
        if self.phase is Phase.ARMING:
            self._start_command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        elif self.phase is Phase.OFFBOARD:
            main, sub = FlightMode.OFFBOARD.value
            self._start_command(
                mavlink2.MAV_CMD_DO_SET_MODE,
                float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                float(main),
                float(sub),
            )

    def _event(self, kind: str, **fields: object) -> None:
        log.info("vehicle %d: %s %s", self.config.sysid, kind, fields or "")
        if self._event_sink is not None:
            self._event_sink(
                {"time_s": self._now_s, "sysid": self.config.sysid, "event": kind, **fields}
            )


def _quaternion_from_euler(roll: float, pitch: float, yaw: float) -> list[float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]
