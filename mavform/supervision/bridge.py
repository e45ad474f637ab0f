"""``mavform bridge``: MAVLink over zenoh, like mavlink-router across machines.

Keys, under ``mavform/<fleet>/mavlink/``:

- ``<sysid>/rx``: raw frames the vehicle sent (one zenoh sample per frame);
- ``<sysid>/tx``: raw frames for vehicle ``sysid``; ``0/tx`` is for every
  vehicle (broadcast: target_system 0 or a message without a target).

Vehicle side (:class:`VehicleSideBridge`, ``--vehicle SYSID=HOST:PORT``):
one UDP socket per vehicle; what the vehicle sends goes to ``rx``, what
arrives on ``tx`` (or ``0/tx``) goes to the vehicle. Far side
(:class:`FarSideBridge`, ``--udp HOST:PORT``): one UDP port for every
vehicle of the fleet; frames from any ``rx`` key go to every UDP client that
has talked to the port (and to ``--udp-out`` addresses); frames from a
client go to the ``tx`` key of their target system.

Frames are never re-encoded, so MAVLink 2 signatures pass through intact;
the codec is used only to find frame boundaries and the target system.

Signing (``--signing-key-file``). The vehicle-side bridge with a
key checks every frame that arrives on a ``tx`` key (:class:`FrameVerifier`)
and drops, counts and reports unsigned, wrongly signed and replayed ones
before they reach the vehicle (anyone on the zenoh bus can put on ``tx``);
only HEARTBEAT may pass unsigned, as on the vehicles. The far-side bridge
with a key is a signing proxy (:class:`FrameSigner`): frames from its UDP
clients that arrive unsigned are signed with wall-clock timestamps
(monotonic per link id), already signed ones pass unchanged, and frames to
the clients are never touched. Everything else stays byte for byte.

This module raises (:class:`BridgeError`) and logs, never prints or exits:
``mavform bridge`` (:mod:`mavform.cli.supervision`) opens the zenoh session,
prints where the bridge listens and turns errors into one line.
"""

from __future__ import annotations

import logging
import select
import struct
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import zenoh
from pymavlink.dialects.v20 import common as mavlink2

from mavform.supervision.schema import check_fleet_name
from mavlayer.clock import SYSTEM_CLOCK, HostClock, MonotonicClock
from mavlayer.codec import (
    MAVLINK2_STX,
    CodecStats,
    MavlinkCodec,
    frame_length,
    signing_timestamp_from_unix,
)
from mavlayer.errors import MavformError
from mavlayer.keyfile import SecretKey
from mavlayer.udp import Address, UdpEndpoint, UdpError, is_loopback, parse_host_port

log = logging.getLogger(__name__)

_V2 = MAVLINK2_STX
BROADCAST_SYSID = 0
"""The ``tx`` key chunk meaning "every vehicle"."""


class BridgeError(MavformError, ValueError):
    """A bad bridge configuration (address, sysid)."""


@dataclass
class FrameSplitter:
    """Cuts datagrams into whole MAVLink 1/2 frames without decoding them (pure).

    Bytes before a start marker and truncated frames are skipped and counted.
    """

    skipped_bytes: int = 0
    """Garbage bytes skipped while looking for a start marker."""
    truncated: int = 0
    """Frames cut short by the end of their datagram."""

    def split(self, data: bytes) -> list[bytes]:
        """The complete frames in ``data``, in order, byte for byte."""
        frames: list[bytes] = []
        i, n = 0, len(data)
        while i < n:
            length = frame_length(data, i)
            if length is None:
                self.skipped_bytes += 1
                i += 1
                continue
            if i + length > n:
                self.truncated += 1
                break
            frames.append(bytes(data[i : i + length]))
            i += length
        return frames


def frame_source(frame: bytes) -> tuple[int, int, int]:
    """(sysid, compid, msgid) of a whole frame, from its header."""
    if frame[0] == _V2:
        return frame[5], frame[6], frame[7] | frame[8] << 8 | frame[9] << 16
    return frame[3], frame[4], frame[5]


class TargetReader:
    """Finds a frame's target system (CRC-checked decode of the common dialect)."""

    def __init__(self) -> None:
        self._mav = mavlink2.MAVLink(None)
        self.rejected = 0
        """Frames of known messages that failed to decode (bad CRC, bad length)."""

    def target_system(self, frame: bytes) -> int | None:
        """``target_system`` of the message; 0 for none; None if the frame is corrupt.

        Messages outside the common dialect cannot be read and count as
        broadcast (0), so unknown traffic still reaches the vehicles.
        """
        return self.read(frame)[0]

    def read(self, frame: bytes) -> tuple[int | None, mavlink2.MAVLink_message | None]:
        """(target system as :meth:`target_system`, the decoded message or None if unknown)."""
        msgid = frame_source(frame)[2]
        if msgid not in mavlink2.mavlink_map:
            return BROADCAST_SYSID, None
        try:
            msg = self._mav.decode(bytearray(frame))
        except (mavlink2.MAVError, IndexError, ValueError, struct.error) as exc:
            self.rejected += 1
            log.debug("dropped corrupt frame: %s", exc)
            return None, None
        target = getattr(msg, "target_system", BROADCAST_SYSID)
        return (int(target) if isinstance(target, int) else BROADCAST_SYSID), msg


def _allow_heartbeat(msgid: int) -> bool:
    return bool(msgid == mavlink2.MAVLINK_MSG_ID_HEARTBEAT)


def frame_is_signed(frame: bytes) -> bool:
    """Whether a whole frame carries a MAVLink 2 signature (incompat_flags bit 0)."""
    return len(frame) > 2 and frame[0] == _V2 and bool(frame[2] & 0x01)


class FrameVerifier:
    """Checks frames against the fleet's signing key, as a signed vehicle would.

    Unsigned frames are refused except HEARTBEAT; signed frames must match
    the key and be newer than the last of their (link id, sysid, compid)
    stream. The check is the codec's (:class:`mavlayer.codec.MavlinkCodec`,
    signature before replay window). Frames of messages outside the common
    dialect cannot be CRC-checked and are refused as ``unverifiable``.

    Choice: the replay window starts at 0, not at the wall clock, so a
    lockstep fleet (signing timestamps from simulation time) passes too; a
    new stream more than a minute behind the newest timestamp seen is still
    refused, and the vehicle applies its own clock-based check behind us.
    """

    def __init__(self, key: SecretKey) -> None:
        self._codec = MavlinkCodec(0, 0, timestamp_fn=lambda: 0)
        self._codec.setup_signing(
            key.reveal(), sign_outgoing=False, allow_unsigned_callback=_allow_heartbeat
        )
        self._lock = threading.Lock()
        self.unverifiable = 0
        """Frames of unknown message ids, refused because they cannot be checked."""

    @property
    def codec_stats(self) -> CodecStats:
        """The codec's counters (``unsigned_rejected``, ``bad_signature``, ``replayed``, ...)."""
        return self._codec.stats

    def accept(self, frame: bytes) -> bool:
        """Whether one whole frame may go on to the vehicle."""
        if frame_source(frame)[2] not in mavlink2.mavlink_map:
            self.unverifiable += 1
            return False
        with self._lock:
            return bool(self._codec.decode(frame))


class FrameSigner:
    """Signs unsigned frames for the fleet (the far side's signing proxy).

    The frame's message is re-packed by the codec with the frame's own
    sysid, compid and sequence number, signed with ``link_id`` and a
    timestamp from ``timestamp_fn`` (default: ``clock``'s Unix time, the
    host's unless a test passes its own); the codec keeps timestamps strictly increasing
    whatever the clock does, so they are monotonic per link id. A MAVLink 1
    frame becomes MAVLink 2 (signing needs it).
    """

    def __init__(
        self,
        key: SecretKey,
        *,
        link_id: int = 0,
        timestamp_fn: Callable[[], int] | None = None,
        clock: HostClock = SYSTEM_CLOCK,
    ) -> None:
        if not 0 <= link_id <= 255:
            raise BridgeError(f"signing link id must be 0..255, got {link_id}")
        stamp = timestamp_fn or signing_timestamp_from_unix(clock.unix_s)
        self._codec = MavlinkCodec(0, 0, timestamp_fn=stamp)
        self._codec.setup_signing(key.reveal(), sign_outgoing=True, link_id=link_id)
        self._lock = threading.Lock()

    def sign(self, frame: bytes, msg: mavlink2.MAVLink_message) -> bytes:
        """The signed frame of ``msg``, decoded from the unsigned ``frame``."""
        sysid, compid, _ = frame_source(frame)
        with self._lock:
            mav = self._codec.mav
            mav.srcSystem, mav.srcComponent = sysid, compid
            mav.seq = frame[4] if frame[0] == _V2 else frame[2]
            return self._codec.encode(msg)


@dataclass
class BridgeStats:
    """Counters of one bridge."""

    udp_in_frames: int = 0
    """Frames received on UDP."""
    udp_out_frames: int = 0
    """Frames sent on UDP."""
    zenoh_out: int = 0
    """Samples put on zenoh."""
    zenoh_in: int = 0
    """Samples received from zenoh."""
    dropped: int = 0
    """Frames dropped (corrupt, or no route)."""
    by_key: dict[str, int] = field(default_factory=dict)
    """Samples put per key."""
    signed: int = 0
    """Far side with a key: unsigned client frames signed before they went on."""
    unsignable: int = 0
    """Far side with a key: unsigned client frames of unknown messages, dropped."""
    unsigned_rejected: int = 0
    """Vehicle side with a key: unsigned ``tx`` frames (not HEARTBEAT) dropped."""
    bad_signature: int = 0
    """Vehicle side with a key: ``tx`` frames signed with another key (or corrupt) dropped."""
    replayed: int = 0
    """Vehicle side with a key: correctly signed but replayed ``tx`` frames dropped."""
    unverifiable: int = 0
    """Vehicle side with a key: ``tx`` frames of unknown messages dropped."""

    @property
    def signature_refused(self) -> int:
        """Every ``tx`` frame refused by signing (vehicle side)."""
        return self.unsigned_rejected + self.bad_signature + self.replayed + self.unverifiable

    def summary(self) -> str:
        """One line of counters for the periodic stats log (no secrets in it)."""
        line = (
            f"udp_in={self.udp_in_frames} udp_out={self.udp_out_frames} "
            f"zenoh_in={self.zenoh_in} zenoh_out={self.zenoh_out} dropped={self.dropped}"
        )
        if self.signed or self.unsignable:
            line += f" signed={self.signed} unsignable={self.unsignable}"
        if self.signature_refused:
            line += (
                f" refused: unsigned={self.unsigned_rejected} bad={self.bad_signature}"
                f" replay={self.replayed} unverifiable={self.unverifiable}"
            )
        return line


def parse_vehicle(spec: str) -> tuple[int, Address]:
    """Parse ``SYSID=HOST:PORT``."""
    sysid_text, sep, addr_text = spec.partition("=")
    if not sep:
        raise BridgeError(f"--vehicle wants SYSID=HOST:PORT, got {spec!r}")
    try:
        sysid = int(sysid_text)
    except ValueError:
        raise BridgeError(f"bad sysid in {spec!r}") from None
    if not 1 <= sysid <= 255:
        raise BridgeError(f"sysid must be 1..255 in {spec!r}")
    try:
        return sysid, parse_host_port(addr_text)
    except UdpError as exc:
        raise BridgeError(str(exc)) from exc


def _express_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    # Express: no batching delay on a frame; DROP: a slow far side never
    # blocks the vehicle's link.
    return session.declare_publisher(
        key, express=True, congestion_control=zenoh.CongestionControl.DROP
    )


class VehicleSideBridge:
    """UDP to each vehicle <-> ``mavlink/<sysid>/rx|tx`` on zenoh."""

    def __init__(
        self,
        session: zenoh.Session,
        fleet: str,
        vehicles: Sequence[tuple[int, Address]],
        signing_key: SecretKey | None = None,
    ) -> None:
        if not vehicles:
            raise BridgeError("the vehicle side needs at least one --vehicle SYSID=HOST:PORT")
        self._prefix = f"mavform/{check_fleet_name(fleet)}/mavlink"
        self.stats = BridgeStats()
        self._splitter = FrameSplitter()
        self._tx_splitter = FrameSplitter()
        self._verifier = FrameVerifier(signing_key) if signing_key is not None else None
        self._vehicles: dict[int, tuple[Address, UdpEndpoint, zenoh.Publisher]] = {}
        for sysid, addr in vehicles:
            if sysid in self._vehicles:
                raise BridgeError(f"sysid {sysid} given twice")
            remote = not is_loopback(addr[0])
            udp = UdpEndpoint("0.0.0.0" if remote else "127.0.0.1", 0, allow_remote=remote)
            pub = _express_publisher(session, f"{self._prefix}/{sysid}/rx")
            self._vehicles[sysid] = (addr, udp, pub)
        self._sub = session.declare_subscriber(f"{self._prefix}/*/tx", self._on_tx)

    def _on_tx(self, sample: zenoh.Sample) -> None:
        self.stats.zenoh_in += 1
        chunk = str(sample.key_expr).rsplit("/", 2)[-2]
        try:
            sysid = int(chunk)
        except ValueError:
            self.stats.dropped += 1
            return
        data = sample.payload.to_bytes()
        if self._verifier is not None:
            data = self._verified(data)
            if not data:
                return
        targets = self._vehicles.keys() if sysid == BROADCAST_SYSID else [sysid]
        for s in targets:
            entry = self._vehicles.get(s)
            if entry is not None and entry[1].send_to(data, entry[0]):
                self.stats.udp_out_frames += 1

    def _verified(self, data: bytes) -> bytes:
        """The frames of one ``tx`` sample that pass the key check, concatenated."""
        verifier = self._verifier
        assert verifier is not None
        kept = []
        frames = self._tx_splitter.split(data)
        if not frames:
            self.stats.dropped += 1
        for frame in frames:
            if verifier.accept(frame):
                kept.append(frame)
            else:
                self.stats.dropped += 1
        cs = verifier.codec_stats
        st = self.stats
        st.unsigned_rejected, st.bad_signature = cs.unsigned_rejected, cs.bad_signature
        st.replayed, st.unverifiable = cs.replayed, verifier.unverifiable
        return b"".join(kept)

    def step(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for vehicle datagrams and publish their frames."""
        socks = {entry[1].fileno(): entry for entry in self._vehicles.values()}
        readable, _, _ = select.select(list(socks), [], [], timeout_s)
        for fd in readable:
            vehicle, udp, pub = socks[fd]
            for data, addr in udp.receive(0.0):
                if addr != vehicle:  # only the vehicle itself may speak on its rx key
                    self.stats.dropped += 1
                    continue
                for frame in self._splitter.split(data):
                    self.stats.udp_in_frames += 1
                    pub.put(frame)
                    self.stats.zenoh_out += 1

    @property
    def ports(self) -> dict[int, Address]:
        """The local UDP address used for each vehicle."""
        return {sysid: udp.address for sysid, (_, udp, _) in self._vehicles.items()}

    def close(self) -> None:
        """Undeclare and close the sockets."""
        self._sub.undeclare()
        for _, udp, pub in self._vehicles.values():
            pub.undeclare()
            udp.close()


class FarSideBridge:
    """One local UDP port <-> every vehicle's ``rx``/``tx`` keys of the fleet."""

    def __init__(
        self,
        session: zenoh.Session,
        fleet: str,
        udp: Address,
        udp_out: Sequence[Address] = (),
        client_timeout_s: float = 10.0,
        signing_key: SecretKey | None = None,
        signing_link_id: int = 0,
        clock: HostClock = SYSTEM_CLOCK,
    ) -> None:
        self._signer = (
            FrameSigner(signing_key, link_id=signing_link_id, clock=clock)
            if signing_key is not None
            else None
        )
        self._prefix = f"mavform/{check_fleet_name(fleet)}/mavlink"
        self._session = session
        remote = not is_loopback(udp[0]) or any(not is_loopback(a[0]) for a in udp_out)
        self._udp = UdpEndpoint(udp[0], udp[1], allow_remote=remote)
        self._fixed = list(udp_out)
        self._clients: dict[Address, float] = {}
        self._lock = threading.Lock()
        self._now_s = clock.monotonic_s
        self._client_timeout_s = client_timeout_s
        self._splitter = FrameSplitter()
        self._targets = TargetReader()
        self._pubs: dict[int, zenoh.Publisher] = {}
        self.stats = BridgeStats()
        self.vehicles: set[int] = set()
        """System ids seen on ``rx`` keys."""
        self._sub = session.declare_subscriber(f"{self._prefix}/*/rx", self._on_rx)

    @property
    def address(self) -> Address:
        """The bound local UDP address (real port when 0 was asked for)."""
        return self._udp.address

    def _destinations(self) -> list[Address]:
        now = self._now_s()
        with self._lock:
            stale = [a for a, t in self._clients.items() if now - t > self._client_timeout_s]
            for a in stale:
                del self._clients[a]
            return self._fixed + [a for a in self._clients if a not in self._fixed]

    def _on_rx(self, sample: zenoh.Sample) -> None:
        self.stats.zenoh_in += 1
        chunk = str(sample.key_expr).rsplit("/", 2)[-2]
        if chunk.isdigit():
            self.vehicles.add(int(chunk))
        self.stats.udp_out_frames += self._udp.send_all(
            sample.payload.to_bytes(), self._destinations()
        )

    def _pub(self, sysid: int) -> zenoh.Publisher:
        pub = self._pubs.get(sysid)
        if pub is None:
            pub = _express_publisher(self._session, f"{self._prefix}/{sysid}/tx")
            self._pubs[sysid] = pub
        return pub

    def step(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for client datagrams and route their frames."""
        for data, addr in self._udp.receive(timeout_s):
            with self._lock:
                self._clients[addr] = self._now_s()
            for frame in self._splitter.split(data):
                self.stats.udp_in_frames += 1
                target, msg = self._targets.read(frame)
                if target is None:
                    self.stats.dropped += 1
                    continue
                if self._signer is not None and not frame_is_signed(frame):
                    if msg is None:
                        self.stats.unsignable += 1
                        self.stats.dropped += 1
                        continue
                    frame = self._signer.sign(frame, msg)
                    self.stats.signed += 1
                self._pub(target).put(frame)
                self.stats.zenoh_out += 1
                key = str(target)
                self.stats.by_key[key] = self.stats.by_key.get(key, 0) + 1

    def close(self) -> None:
        """Undeclare and close the socket."""
        self._sub.undeclare()
        for pub in self._pubs.values():
            pub.undeclare()
        self._udp.close()


class StatsReporter:
    """The bridge's periodic stats line: INFO, WARNING when frames were refused since the last."""

    def __init__(
        self, stats: BridgeStats, interval_s: float, *, clock: MonotonicClock = SYSTEM_CLOCK
    ) -> None:
        if not interval_s > 0.0:
            raise BridgeError(f"--stats-interval-s must be positive, got {interval_s}")
        self._stats = stats
        self._interval_s = interval_s
        self._next_s = clock.monotonic_s() + interval_s
        self._refused = 0
        self.lines = 0
        """Lines logged so far."""

    def poll(self, now_s: float) -> None:
        """Log the line if the interval has passed (``now_s``: the same clock's time)."""
        if now_s >= self._next_s:
            self._next_s = now_s + self._interval_s
            self.report()

    def report(self) -> None:
        """Log the counters now."""
        refused = self._stats.signature_refused
        level = logging.WARNING if refused > self._refused else logging.INFO
        self._refused = refused
        log.log(level, "bridge stats: %s", self._stats.summary())
        self.lines += 1


Bridge = VehicleSideBridge | FarSideBridge
"""Either side of the bridge (both have ``stats``, ``step(timeout_s)`` and ``close()``)."""


def open_bridge(
    session: zenoh.Session,
    fleet: str,
    *,
    vehicles: Sequence[tuple[int, Address]] = (),
    udp: str | None = None,
    udp_out: Sequence[str] = (),
    signing_key: SecretKey | None = None,
    signing_link_id: int = 0,
    clock: HostClock = SYSTEM_CLOCK,
) -> Bridge:
    """The vehicle side (``vehicles``) or the far side (``udp`` HOST:PORT) on ``session``.

    Exactly one of the two must be given; a bad address or a bind that fails
    raises :class:`BridgeError`.
    """
    if bool(vehicles) == bool(udp):
        raise BridgeError("give either --vehicle SYSID=HOST:PORT ... or --udp HOST:PORT")
    try:
        if vehicles:
            return VehicleSideBridge(session, fleet, vehicles, signing_key=signing_key)
        assert udp is not None
        return FarSideBridge(
            session,
            fleet,
            parse_host_port(udp),
            [parse_host_port(a) for a in udp_out],
            signing_key=signing_key,
            signing_link_id=signing_link_id,
            clock=clock,
        )
    except UdpError as exc:
        raise BridgeError(str(exc)) from exc


def run_bridge(
    bridge: Bridge,
    reporter: StatsReporter,
    duration_s: float | None,
    *,
    clock: MonotonicClock = SYSTEM_CLOCK,
) -> None:
    """Forward frames until ``duration_s`` of wall time passed (None: until interrupted).

    Logs the stats line every interval and once at the end; closes the bridge
    (not its session) on the way out, KeyboardInterrupt included.
    """
    start = clock.monotonic_s()
    try:
        while duration_s is None or clock.monotonic_s() - start < duration_s:
            bridge.step(0.1)
            reporter.poll(clock.monotonic_s())
    finally:
        reporter.report()
        bridge.close()
