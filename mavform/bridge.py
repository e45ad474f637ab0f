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
"""

from __future__ import annotations

import argparse
import logging
import select
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import zenoh
from pymavlink.dialects.v20 import common as mavlink2

from mavform.bus import DEFAULT_ENDPOINT, BusConfig, endpoints, open_session
from mavform.bus_schema import check_fleet_name
from mavform.clock import wall_s
from mavform.udp import Address, UdpEndpoint, UdpError, is_loopback, parse_host_port

log = logging.getLogger(__name__)

_V1, _V2 = 0xFE, 0xFD
_SIGNATURE_LEN = 13
BROADCAST_SYSID = 0
"""The ``tx`` key chunk meaning "every vehicle"."""


class BridgeError(ValueError):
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
            magic = data[i]
            if magic == _V2 and i + 10 <= n:
                length = 12 + data[i + 1] + (_SIGNATURE_LEN if data[i + 2] & 0x01 else 0)
            elif magic == _V1 and i + 6 <= n:
                length = 8 + data[i + 1]
            elif magic in (_V1, _V2):
                self.truncated += 1
                break
            else:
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
        msgid = frame_source(frame)[2]
        if msgid not in mavlink2.mavlink_map:
            return BROADCAST_SYSID
        try:
            msg = self._mav.decode(bytearray(frame))
        except (mavlink2.MAVError, IndexError, ValueError) as exc:
            self.rejected += 1
            log.debug("dropped corrupt frame: %s", exc)
            return None
        target = getattr(msg, "target_system", BROADCAST_SYSID)
        return int(target) if isinstance(target, int) else BROADCAST_SYSID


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
        self, session: zenoh.Session, fleet: str, vehicles: Sequence[tuple[int, Address]]
    ) -> None:
        if not vehicles:
            raise BridgeError("the vehicle side needs at least one --vehicle SYSID=HOST:PORT")
        self._prefix = f"mavform/{check_fleet_name(fleet)}/mavlink"
        self.stats = BridgeStats()
        self._splitter = FrameSplitter()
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
        targets = self._vehicles.keys() if sysid == BROADCAST_SYSID else [sysid]
        for s in targets:
            entry = self._vehicles.get(s)
            if entry is not None and entry[1].send_to(data, entry[0]):
                self.stats.udp_out_frames += 1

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
        now_s: Callable[[], float] = wall_s,
    ) -> None:
        self._prefix = f"mavform/{check_fleet_name(fleet)}/mavlink"
        self._session = session
        remote = not is_loopback(udp[0]) or any(not is_loopback(a[0]) for a in udp_out)
        self._udp = UdpEndpoint(udp[0], udp[1], allow_remote=remote)
        self._fixed = list(udp_out)
        self._clients: dict[Address, float] = {}
        self._lock = threading.Lock()
        self._now_s = now_s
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
                target = self._targets.target_system(frame)
                if target is None:
                    self.stats.dropped += 1
                    continue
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


def run_bridge_from_args(args: argparse.Namespace) -> int:
    """``mavform bridge``: runs until Ctrl-C or ``--duration``; returns the exit code."""
    vehicles = [parse_vehicle(v) for v in args.vehicle]
    if bool(vehicles) == bool(args.udp):
        raise BridgeError("give either --vehicle SYSID=HOST:PORT ... or --udp HOST:PORT")
    connect = endpoints(args.connect) or (DEFAULT_ENDPOINT,)
    listen = endpoints(getattr(args, "listen", None)) or ()
    # A client reaches the other bridge through a router (see bus.connecting);
    # with --listen it is a peer that others can reach directly.
    mode = "peer" if listen else "client"
    cfg = BusConfig(mode=mode, listen=listen, connect=connect, config_file=args.zenoh_config)
    session = open_session(cfg)
    bridge: VehicleSideBridge | FarSideBridge
    try:
        try:
            if vehicles:
                bridge = VehicleSideBridge(session, args.fleet, vehicles)
                print(f"mavform bridge {args.fleet}: vehicles {bridge.ports}", flush=True)
            else:
                udp_out = [parse_host_port(a) for a in args.udp_out]
                bridge = FarSideBridge(session, args.fleet, parse_host_port(args.udp), udp_out)
                host, port = bridge.address
                print(f"mavform bridge {args.fleet}: udp on {host}:{port}", flush=True)
        except UdpError as exc:
            raise BridgeError(str(exc)) from exc
        start = wall_s()
        try:
            while args.duration is None or wall_s() - start < args.duration:
                bridge.step(0.1)
        except KeyboardInterrupt:
            pass
        finally:
            bridge.close()
    finally:
        session.close()
    return 0
