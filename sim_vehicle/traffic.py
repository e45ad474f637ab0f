"""Traffic source: the scenario's obstacles flown at constant velocity, sent as ADSB_VEHICLE.

A participant like a vehicle (sysid 254, ``mavlayer.profile.TRAFFIC_SYSID``): it
binds a UDP port, prints one line ``traffic listening on 127.0.0.1:<port>`` and
streams standard ADSB_VEHICLE messages (ICAO address, lat/lon degE7, altitude
mm, heading cdeg, hor_velocity cm/s, validity flags) to whoever talked to it. In lockstep it
advances only on the clock master's ``SYSTEM_TIME(time_unix_usec=0,
time_boot_ms=T)`` and answers "done at T" (docs/lockstep.md), so the manager
sees the same obstacle positions on every rerun. Because the manager takes
obstacles from ADSB_VEHICLE on any link, a real ADS-B receiver works as well.

With ``--signing-key-file F`` everything it sends (ADSB_VEHICLE, HEARTBEAT,
the lockstep "done") is MAVLink 2 signed, with signing timestamps from
simulation time in lockstep (reruns stay byte-identical) and from the wall
clock in real time; unsigned, wrongly signed and replayed input is refused
and counted (only HEARTBEAT may arrive unsigned), so an unsigned or forged
step request never moves its clock.

Run it as ``python -m sim_vehicle.traffic --obstacle N,E,VN,VE ...``; its
command line is built from a :class:`sim_vehicle.launch.TrafficLaunch` by
:func:`sim_vehicle.launch.traffic_argv` and parsed back by :func:`parse_launch`.
The library never prints or exits and reads the wall clock only through the
clocks passed in; :func:`main` turns an error into one line and exit code 2.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mavlink2

from mavlayer.channel import TRAFFIC_LINE
from mavlayer.clock import Clock, MonotonicClock, SystemClock, WallClock, lockstep_target_ok
from mavlayer.codec import MavlinkCodec, signing_timestamp_from_seconds, split_frames
from mavlayer.errors import MavformError
from mavlayer.exiting import exit_now
from mavlayer.geodesy import Home, LocalFrame
from mavlayer.keyfile import KeyFileError, SecretKey, load_key_file
from mavlayer.profile import LOCKSTEP_UNIX_USEC, TRAFFIC_COMPID, TRAFFIC_SYSID
from mavlayer.udp import UdpEndpoint, UdpError, parse_host_port
from sim_vehicle.launch import (
    DEFAULT_HOME,
    DEFAULT_LISTEN,
    DEFAULT_TRAFFIC_IDLE_TIMEOUT_S,
    DEFAULT_TRAFFIC_RATE_HZ,
    TrafficLaunch,
    TrafficTrack,
)

log = logging.getLogger(__name__)

ICAO_BASE = 0xA00000
"""ICAO address of obstacle 0; obstacle k gets ICAO_BASE + k."""
ADSB_VALID_FLAGS = (
    mavlink2.ADSB_FLAGS_VALID_COORDS
    | mavlink2.ADSB_FLAGS_VALID_ALTITUDE
    | mavlink2.ADSB_FLAGS_VALID_HEADING
    | mavlink2.ADSB_FLAGS_VALID_VELOCITY
    | mavlink2.ADSB_FLAGS_VALID_CALLSIGN
)
SIGNING_LOG_INTERVAL_S = 5.0
"""At most one warning about refused signatures per this much wall time."""


def _frame_msgid(frame: bytes | bytearray) -> int:
    if frame[0] == mavlink2.PROTOCOL_MARKER_V1:
        return frame[5]
    return frame[7] | frame[8] << 8 | frame[9] << 16


class TrafficError(MavformError):
    """Bad traffic configuration or command line; the message is the one line printed."""


class Sender(Protocol):
    """Where the source's frames go (a :class:`~mavlayer.udp.UdpEndpoint`: to its peers)."""

    def send_all(self, data: bytes) -> int:
        """Send one frame to everyone it is for; returns to how many."""
        ...


class HomeLike(Protocol):
    """A local frame's origin (:class:`mavlayer.geodesy.Home` or any with the same fields)."""

    @property
    def lat_deg(self) -> float:
        """Latitude, degrees."""
        ...

    @property
    def lon_deg(self) -> float:
        """Longitude, degrees."""
        ...

    @property
    def alt_m(self) -> float:
        """Altitude, metres."""
        ...


def parse_track(text: str) -> TrafficTrack:
    """Parse ``N,E,VN,VE[,DOWN[,ICAO[,FROM_S]]]`` (metres, m/s; ICAO as hex or decimal;
    FROM_S: first report time, s)."""
    parts = text.split(",")
    icao: int | None = None
    from_s = 0.0
    try:
        if len(parts) == 7:
            from_s = float(parts.pop())
        if len(parts) == 6:
            icao = int(parts.pop(), 0)
        values = [float(x) for x in parts]
    except ValueError:
        raise TrafficError(f"bad obstacle {text!r}: expected N,E,VN,VE numbers") from None
    if len(values) not in (4, 5) or not all(math.isfinite(v) for v in values):
        raise TrafficError(f"bad obstacle {text!r}: expected 4 to 7 finite numbers")
    if icao is not None and not 0 <= icao <= 0xFFFFFF:
        raise TrafficError(f"bad obstacle {text!r}: ICAO address out of 24 bits")
    if not (math.isfinite(from_s) and from_s >= 0.0):
        raise TrafficError(f"bad obstacle {text!r}: first report time must be >= 0")
    values += [0.0] * (5 - len(values))
    north, east, north_mps, east_mps, down = values
    return TrafficTrack(
        north, east, north_mps, east_mps, down, icao_address=icao, reported_from_s=from_s
    )


def parse_home(text: str) -> Home:
    """Parse ``LAT,LON,ALT``."""
    try:
        lat, lon, alt = (float(x) for x in text.split(","))
    except ValueError:
        raise TrafficError(f"bad home {text!r}: expected LAT,LON,ALT") from None
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and math.isfinite(alt)):
        raise TrafficError(f"home out of range: {text!r}")
    return Home(lat, lon, alt)


def adsb_message(
    codec: MavlinkCodec, frame: LocalFrame, index: int, track: TrafficTrack, t_s: float
) -> mavlink2.MAVLink_adsb_vehicle_message | None:
    """The ADSB_VEHICLE report of obstacle ``index`` at time ``t_s``.

    None when the track has left what ADSB_VEHICLE can carry (a latitude
    outside +/-90 deg or an altitude beyond int32 millimetres).
    """
    north, east = track.position_at(t_s)
    lat_a, lon_a, alt_a = frame.to_geodetic(north, east, track.down_m)
    lat, lon, alt = float(lat_a), float(lon_a), float(alt_a)
    if not (math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90.0):
        return None
    if not (math.isfinite(alt) and abs(alt) < 2.0e6):
        return None
    lon = (lon + 180.0) % 360.0 - 180.0
    speed = math.hypot(track.north_mps, track.east_mps)
    heading_deg = math.degrees(math.atan2(track.east_mps, track.north_mps)) % 360.0
    icao = ICAO_BASE + index if track.icao_address is None else track.icao_address
    return codec.mav.adsb_vehicle_encode(
        icao,
        round(lat * 1e7),
        round(lon * 1e7),
        mavlink2.ADSB_ALTITUDE_TYPE_GEOMETRIC,
        round(alt * 1000.0),
        round(heading_deg * 100.0) % 36000,
        min(65535, round(speed * 100.0)),
        0,
        f"OBST{index:02d}".encode("ascii"),
        mavlink2.ADSB_EMITTER_TYPE_UAV,
        0,
        ADSB_VALID_FLAGS,
        1200,
    )


class TrafficSource:
    """Flies the tracks and sends ADSB_VEHICLE to every peer; lockstep or real time."""

    def __init__(
        self,
        tracks: Sequence[TrafficTrack],
        home: HomeLike,
        endpoint: UdpEndpoint,
        *,
        rate_hz: float = DEFAULT_TRAFFIC_RATE_HZ,
        step_ms: int = 10,
        signing_key: SecretKey | None = None,
        lockstep: bool = False,
        wall: MonotonicClock,
        out: Sender | None = None,
    ) -> None:
        """``wall`` rate-limits the signing warnings and times the lockstep idle timeout;
        ``out`` is where every frame goes (default: each of ``endpoint``'s peers)."""
        if rate_hz <= 0.0 or step_ms <= 0:
            raise TrafficError("rate and step must be positive")
        self._wall = wall
        self.tracks = tuple(tracks)
        self.endpoint = endpoint
        self._out: Sender = endpoint if out is None else out
        self._sign_ms = 0
        stamp = signing_timestamp_from_seconds(lambda: self._sign_ms * 1e-3) if lockstep else None
        self.codec = MavlinkCodec(TRAFFIC_SYSID, TRAFFIC_COMPID, timestamp_fn=stamp)
        if signing_key is not None:
            self.codec.setup_signing(
                signing_key.reveal(),
                sign_outgoing=True,
                allow_unsigned_callback=lambda msgid: msgid == mavlink2.MAVLINK_MSG_ID_HEARTBEAT,
            )
            log.info("signing on, key %s", signing_key.fingerprint)
        self.steps_refused = 0
        """SYSTEM_TIME frames (lockstep step requests) refused by signing."""
        self._signing_logged = 0
        self._signing_log_s = -SIGNING_LOG_INTERVAL_S
        self.frame = LocalFrame(home.lat_deg, home.lon_deg, home.alt_m)
        self.period_ms = max(step_ms, round(1000.0 / rate_hz))
        self.step_ms = step_ms
        self.time_ms = 0
        self._next_report_ms = 0
        self._next_heartbeat_ms = 0
        self.sent = 0
        self.rejected = 0

    def _broadcast(self, msg: mavlink2.MAVLink_message) -> None:
        self._out.send_all(self.codec.encode(msg))

    def advance_to_ms(self, t_ms: int) -> None:
        """Move time to ``t_ms``, sending every report that fell due on the way."""
        while True:
            due = min(self._next_report_ms, self._next_heartbeat_ms)
            if due > t_ms:
                break
            self._sign_ms = max(self._sign_ms, due)
            if due == self._next_heartbeat_ms:
                self._broadcast(
                    self.codec.mav.heartbeat_encode(
                        mavlink2.MAV_TYPE_ADSB,
                        mavlink2.MAV_AUTOPILOT_INVALID,
                        0,
                        0,
                        mavlink2.MAV_STATE_ACTIVE,
                    )
                )
                self._next_heartbeat_ms += 1000
            if due == self._next_report_ms:
                for i, track in enumerate(self.tracks):
                    if due * 1e-3 < track.reported_from_s - 1e-9:
                        continue  # not heard yet (the scenario's reported_from_s)
                    msg = adsb_message(self.codec, self.frame, i, track, due * 1e-3)
                    if msg is None:
                        self.rejected += 1
                        continue
                    self._broadcast(msg)
                    self.sent += 1
                self._next_report_ms += self.period_ms
        self.time_ms = max(self.time_ms, t_ms)
        self._sign_ms = max(self._sign_ms, self.time_ms)

    def handle(self, data: bytes) -> int | None:
        """Process one datagram; returns T of a lockstep SYSTEM_TIME(0, T) if it held one."""
        lockstep_t: int | None = None
        for msg in self._decode(data):
            if (
                msg.get_msgId() == mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME
                and msg.time_unix_usec == LOCKSTEP_UNIX_USEC
            ):
                lockstep_t = int(msg.time_boot_ms)
        return lockstep_t

    def _decode(self, data: bytes) -> list[mavlink2.MAVLink_message]:
        """Decode a datagram; with signing, frame by frame to count refused step requests."""
        codec = self.codec
        if not codec.signing_enabled:
            return codec.decode(data)
        frames = split_frames(data)
        if frames is None:  # not clean: the robust parser, refusals counted by the codec
            msgs = codec.decode(data)
        else:
            msgs = []
            for frame in frames:
                refused = codec.stats.signature_rejected
                msgs += codec.decode(bytes(frame))
                if codec.stats.signature_rejected > refused and (
                    _frame_msgid(frame) == mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME
                ):
                    self.steps_refused += 1
        self._log_refusals()
        return msgs

    def _log_refusals(self) -> None:
        """A rate-limited warning when signing refused frames since the last one."""
        stats = self.codec.stats
        if stats.signature_rejected == self._signing_logged:
            return
        now_s = self._wall.monotonic_s()
        if now_s - self._signing_log_s < SIGNING_LOG_INTERVAL_S:
            return
        self._signing_log_s = now_s
        self._signing_logged = stats.signature_rejected
        log.warning(
            "signing refused: unsigned %d bad %d replay %d (step requests %d)",
            stats.unsigned_rejected,
            stats.bad_signature,
            stats.replayed,
            self.steps_refused,
        )

    def run_lockstep(self, idle_timeout_s: float = DEFAULT_TRAFFIC_IDLE_TIMEOUT_S) -> None:
        """Serve the clock master until it goes quiet for ``idle_timeout_s`` (wall)."""
        wall = self._wall
        last_s = wall.monotonic_s()
        while wall.monotonic_s() - last_s < idle_timeout_s:
            for data, _addr in self.endpoint.receive(timeout_s=0.5):
                last_s = wall.monotonic_s()
                t_ms = self.handle(data)
                if t_ms is not None:
                    self.serve_step(t_ms)

    def serve_step(self, t_ms: int) -> bool:
        """Answer a lockstep step request: advance to ``t_ms``, then say "done at T".

        A request further ahead than the lockstep limit is forged or corrupted:
        it is refused and counted, and the clock stays where it is.
        """
        if not lockstep_target_ok(self.time_ms, t_ms):
            self.rejected += 1
            return False
        self.advance_to_ms(t_ms)
        self._broadcast(self.codec.mav.system_time_encode(LOCKSTEP_UNIX_USEC, t_ms))
        return True

    def run_realtime(
        self, clock: Clock, duration_s: float | None = None, idle_timeout_s: float | None = None
    ) -> None:
        """Send at ``clock``'s pace (a WallClock), for ``duration_s`` or forever.

        ``idle_timeout_s``: end once that long (on ``clock``) passed without a
        datagram, counted from the start until the first (None: never). The
        run's manager heartbeats it every second, so a source whose manager was
        killed ends as its orphaned vehicles do (``--orphan-timeout``).
        """
        last_rx_s = clock.now_s()
        while duration_s is None or clock.now_s() < duration_s:
            for data, _addr in self.endpoint.receive(timeout_s=self.step_ms * 1e-3):
                last_rx_s = clock.now_s()
                self.handle(data)
            now_s = clock.now_s()
            if idle_timeout_s is not None and now_s - last_rx_s > idle_timeout_s:
                log.info("no datagram for %.1f s: exiting (idle timeout)", idle_timeout_s)
                return
            self.advance_to_ms(int(now_s * 1000.0))


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> Any:  # one line, no usage dump
        raise TrafficError(message)


def build_parser() -> argparse.ArgumentParser:
    """Arguments of the traffic source."""
    parser = _Parser(prog="mavform traffic", description=__doc__.split("\n")[0])
    parser.add_argument(
        "--listen", default=f"{DEFAULT_LISTEN[0]}:{DEFAULT_LISTEN[1]}", help="HOST:PORT to bind"
    )
    parser.add_argument(
        "--home",
        default=f"{DEFAULT_HOME.lat_deg!r},{DEFAULT_HOME.lon_deg!r},{DEFAULT_HOME.alt_m!r}",
        help="LAT,LON,ALT",
    )
    parser.add_argument(
        "--obstacle",
        action="append",
        default=[],
        help="N,E,VN,VE[,DOWN[,ICAO[,FROM_S]]] (repeatable)",
    )
    parser.add_argument(
        "--rate-hz", type=float, default=DEFAULT_TRAFFIC_RATE_HZ, help="ADSB_VEHICLE rate"
    )
    parser.add_argument("--lockstep", action="store_true", help="advance only on SYSTEM_TIME")
    parser.add_argument(
        "--idle-timeout-s",
        type=float,
        default=None,
        metavar="S",
        help=f"end after S s of wall time without a datagram (default: "
        f"{DEFAULT_TRAFFIC_IDLE_TIMEOUT_S:g} in lockstep, never in real time)",
    )
    parser.add_argument("--duration-s", type=float, default=None)
    parser.add_argument(
        "--signing-key-file",
        metavar="FILE",
        help="MAVLink 2 signing key (64 hex, mode 600): sign all output, refuse unsigned input",
    )
    return parser


def parse_launch(argv: Sequence[str] | None = None) -> TrafficLaunch:
    """Parse a traffic-source command line (the inverse of :func:`sim_vehicle.launch.traffic_argv`).

    Raises :class:`TrafficError` (its message is the one line printed).
    """
    args = build_parser().parse_args(argv)
    tracks = tuple(parse_track(t) for t in args.obstacle)
    home = parse_home(args.home)
    try:
        listen = parse_host_port(args.listen)
    except UdpError as exc:
        raise TrafficError(str(exc)) from None
    idle = args.idle_timeout_s
    if idle is not None and not (math.isfinite(idle) and idle > 0.0):
        raise TrafficError(f"--idle-timeout-s must be a positive number of seconds, got {idle}")
    return TrafficLaunch(
        tracks=tracks,
        home=home,
        listen=listen,
        rate_hz=args.rate_hz,
        lockstep=args.lockstep,
        idle_timeout_s=args.idle_timeout_s,
        duration_s=args.duration_s,
        signing_key_file=Path(args.signing_key_file) if args.signing_key_file else None,
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the traffic source process: 0 done, 2 bad usage or failure (one line)."""
    try:
        return _serve(parse_launch(argv))
    except (MavformError, OSError) as exc:
        print(f"mavform traffic: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0


def _serve(launch: TrafficLaunch) -> int:
    """Bind, print the port line, then fly the tracks until the run ends."""
    try:
        key = load_key_file(launch.signing_key_file) if launch.signing_key_file else None
    except KeyFileError as exc:
        raise TrafficError(str(exc)) from None
    try:
        endpoint = UdpEndpoint(*launch.listen)
    except UdpError as exc:
        raise TrafficError(str(exc)) from None
    with endpoint:
        bound_host, bound_port = endpoint.address
        print(f"{TRAFFIC_LINE} {bound_host}:{bound_port}", flush=True)
        source = TrafficSource(
            launch.tracks,
            launch.home,
            endpoint,
            rate_hz=launch.rate_hz,
            signing_key=key,
            lockstep=launch.lockstep,
            wall=SystemClock(),
        )
        if launch.lockstep:
            idle = launch.idle_timeout_s
            source.run_lockstep(DEFAULT_TRAFFIC_IDLE_TIMEOUT_S if idle is None else idle)
        else:
            source.run_realtime(WallClock(), launch.duration_s, launch.idle_timeout_s)
    return 0


def console() -> None:
    """The traffic source program: :func:`main`, then :func:`mavlayer.exiting.exit_now`."""
    exit_now(main())


if __name__ == "__main__":
    console()
