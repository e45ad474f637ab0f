"""Transports beyond the connected UDP socket: UDP in, TCP out and in, serial, and their framing.

Each is a :class:`mavform.link.transport.DatagramTransport`: ``receive()``
returns one whole MAVLink frame (or datagram) already waiting, never blocks;
``send()`` never blocks either (a stream that cannot take the bytes now drops
them and says so, as a full radio buffer would). The stream transports (TCP,
serial) cut their byte stream into frames with :class:`StreamFramer` and
**reconnect** on their own: a dropped TCP connection is re-dialled (or
re-accepted), an unplugged serial port re-opened, every ``retry_s`` of wall
time on the ``clock`` passed in, while the session's link-loss handling (no
HEARTBEAT for 3 s: lost; heartbeats again: regained, bring-up again) does the
rest. :func:`open_transport` opens one from a
:class:`mavform.link.endpoints.LinkEndpoint`. docs/porting.md.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import select
import socket
from collections import deque
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.generator.mavcrc import x25crc

from mavform.link.endpoints import LinkEndpoint
from mavform.link.transport import DatagramTransport, TransportError, UdpTransport
from mavlayer.clock import SYSTEM_CLOCK, MonotonicClock
from mavlayer.codec import MAVLINK1_STX, MAVLINK2_STX, frame_length
from mavlayer.udp import MAX_DATAGRAM_BYTES, Address

log = logging.getLogger(__name__)

RECONNECT_S = 0.5
"""Wall time between attempts to re-dial, re-accept or re-open a stream."""
READ_CHUNK_BYTES = 4096
"""Bytes read from a stream at a time."""
MAX_BUFFER_BYTES = 1 << 16
"""A stream's unparsed bytes are cut back to this (garbage that never frames)."""


@dataclass
class StreamCounters:
    """What a stream transport saw: frames, garbage, reconnects."""

    frames: int = 0
    """Whole frames cut from the stream."""
    dropped_bytes: int = 0
    """Bytes skipped to find the next frame (noise, a bad CRC, a cut frame)."""
    connects: int = 0
    """Connections made (1 at the first; each reconnect adds one)."""
    disconnects: int = 0
    """Connections lost (EOF, reset, an unplugged port)."""
    send_dropped: int = 0
    """Datagrams not sent: no connection, or the stream could not take them now."""


def _crc_ok(frame: bytes) -> bool | None:
    """Whether the frame's CRC matches its message (None: a message id we do not know)."""
    if frame[0] == MAVLINK2_STX:
        msg_id = frame[7] | frame[8] << 8 | frame[9] << 16
        end = 10 + frame[1]
    else:
        msg_id = frame[5]
        end = 6 + frame[1]
    cls = apm.mavlink_map.get(msg_id)
    if cls is None:
        return None
    crc = x25crc(frame[1:end])
    crc.accumulate(bytes([cls.crc_extra]))
    return bool(crc.crc == (frame[end] | frame[end + 1] << 8))


class StreamFramer:
    """Cuts a MAVLink byte stream into frames, resynchronising on noise (pure).

    A frame starts at a MAVLink 1 or 2 marker; its length comes from its
    header (:func:`mavlayer.codec.frame_length`). A frame of a message the
    ArduPilot dialect knows must pass its CRC (else one byte is skipped and the
    search goes on); one it does not know is taken when the next byte starts
    another frame or the buffer ends there. The CRC is checked again, with the
    signature, by the session's codec.
    """

    def __init__(self, counters: StreamCounters | None = None) -> None:
        self.counters = counters if counters is not None else StreamCounters()
        self._buf = bytearray()

    def clear(self) -> None:
        """Forget partial bytes (the connection was lost: the next one starts clean)."""
        self._buf.clear()

    def feed(self, data: bytes) -> list[bytes]:
        """Add ``data``; return every whole frame now complete, in order."""
        buf = self._buf
        buf += data
        out: list[bytes] = []
        pos = 0
        n = len(buf)
        while pos < n:
            if buf[pos] not in (MAVLINK1_STX, MAVLINK2_STX):
                nxt = _next_marker(buf, pos + 1)
                self.counters.dropped_bytes += nxt - pos
                pos = nxt
                continue
            length = frame_length(bytes(buf[pos : pos + 3]), 0)
            assert length is not None
            if pos + length > n:
                break  # wait for the rest
            frame = bytes(buf[pos : pos + length])
            ok = _crc_ok(frame)
            if ok is None and pos + length < n:
                ok = buf[pos + length] in (MAVLINK1_STX, MAVLINK2_STX)
            if ok is False:
                self.counters.dropped_bytes += 1
                pos += 1
                continue
            out.append(frame)
            self.counters.frames += 1
            pos += length
        del buf[:pos]
        if len(buf) > MAX_BUFFER_BYTES:
            self.counters.dropped_bytes += len(buf) - MAX_BUFFER_BYTES
            del buf[: len(buf) - MAX_BUFFER_BYTES]
        return out


def _next_marker(buf: bytearray, start: int) -> int:
    hits = [i for i in (buf.find(MAVLINK2_STX, start), buf.find(MAVLINK1_STX, start)) if i >= 0]
    return min(hits) if hits else len(buf)


class _Idle:
    """A descriptor that is never readable: what ``fileno`` gives while a stream is down."""

    def __init__(self) -> None:
        self._pair = socket.socketpair()

    def fileno(self) -> int:
        return self._pair[0].fileno()

    def close(self) -> None:
        for s in self._pair:
            s.close()


class _StreamTransport:
    """What TCP and serial share: framing, a frame queue, reconnect timing, counters."""

    stream = True
    """``receive`` returns frames cut from a byte stream."""

    def __init__(self, clock: MonotonicClock, retry_s: float) -> None:
        self.counters = StreamCounters()
        self._framer = StreamFramer(self.counters)
        self._frames: deque[bytes] = deque()
        self._clock = clock
        self._retry_s = retry_s
        self._next_try_s = 0.0
        self._idle = _Idle()
        self._closed = False

    @property
    def connected(self) -> bool:
        """Whether the stream is up now."""
        raise NotImplementedError

    def _try_connect(self) -> None:
        raise NotImplementedError

    def _read(self) -> bytes | None:
        """Bytes waiting (b"" = none now); None: the stream is gone."""
        raise NotImplementedError

    def _write(self, data: bytes) -> bool:
        raise NotImplementedError

    def _drop(self) -> None:
        raise NotImplementedError

    def _fd(self) -> int:
        raise NotImplementedError

    def _maybe_connect(self) -> None:
        if self._closed or self.connected:
            return
        now = self._clock.monotonic_s()
        if now < self._next_try_s:
            return
        self._next_try_s = now + self._retry_s
        self._try_connect()

    def _lost(self, why: str) -> None:
        log.info("%s: connection lost (%s); reconnecting", self, why)
        self.counters.disconnects += 1
        self._drop()
        self._framer.clear()
        self._next_try_s = self._clock.monotonic_s() + self._retry_s

    def send(self, datagram: bytes) -> bool:
        """Write the frames; False when down or the stream would block (dropped, counted)."""
        self._maybe_connect()
        if not self.connected or not self._write(datagram):
            self.counters.send_dropped += 1
            return False
        return True

    def receive(self) -> bytes | None:
        """The next whole frame waiting, or None."""
        if self._frames:
            return self._frames.popleft()
        self._maybe_connect()
        if not self.connected:
            return None
        data = self._read()
        if data is None:
            self._lost("closed by the other end")
            return None
        if data:
            self._frames.extend(self._framer.feed(data))
        return self._frames.popleft() if self._frames else None

    def fileno(self) -> int:
        """The stream's descriptor; while down, one that is never readable."""
        self._maybe_connect()
        return self._fd() if self.connected else self._idle.fileno()

    def close(self) -> None:
        """Close the stream; no reconnect after this (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self.connected:
            self._drop()
        self._idle.close()


class TcpOutTransport(_StreamTransport):
    """A TCP connection to a vehicle serving MAVLink (ArduPilot SITL), re-dialled when lost."""

    def __init__(
        self,
        host: str,
        port: int,
        *,
        clock: MonotonicClock = SYSTEM_CLOCK,
        retry_s: float = RECONNECT_S,
    ) -> None:
        super().__init__(clock, retry_s)
        self.address: Address = (host, port)
        self._sock: socket.socket | None = None
        self._connecting = False
        self._maybe_connect()

    def __str__(self) -> str:
        return f"tcpout://{self.address[0]}:{self.address[1]}"

    @property
    def connected(self) -> bool:
        if self._sock is None:
            return False
        if self._connecting:
            self._finish_connect()
        return self._sock is not None and not self._connecting

    def _try_connect(self) -> None:
        try:
            sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        except OSError as exc:
            raise TransportError(f"{self}: cannot open a TCP socket: {exc}") from exc
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        code = sock.connect_ex(self.address)
        if code not in (0, errno.EINPROGRESS, errno.EWOULDBLOCK):
            sock.close()
            return
        self._sock = sock
        self._connecting = code != 0
        if not self._connecting:
            self._up()

    def _finish_connect(self) -> None:
        assert self._sock is not None
        _r, writable, _x = select.select([], [self._sock], [], 0)
        if not writable:
            return
        if self._sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR) != 0:
            self._sock.close()
            self._sock = None
            self._connecting = False
            return
        self._connecting = False
        self._up()

    def _up(self) -> None:
        self.counters.connects += 1
        log.info("%s: connected", self)

    def _read(self) -> bytes | None:
        assert self._sock is not None
        try:
            data = self._sock.recv(READ_CHUNK_BYTES)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            return None
        return data if data else None

    def _write(self, data: bytes) -> bool:
        assert self._sock is not None
        try:
            sent = self._sock.send(data)
        except (BlockingIOError, InterruptedError):
            return False
        except OSError:
            self._lost("send failed")
            return False
        if sent < len(data):
            # A partial write would cut a frame: send the rest blocking briefly (rare).
            try:
                self._sock.settimeout(0.05)
                self._sock.sendall(data[sent:])
            except OSError:
                self._lost("send failed")
                return False
            finally:
                if self._sock is not None:
                    self._sock.setblocking(False)
        return True

    def _drop(self) -> None:
        if self._sock is not None:
            self._sock.close()
        self._sock = None
        self._connecting = False

    def _fd(self) -> int:
        assert self._sock is not None
        return self._sock.fileno()


class TcpInTransport(_StreamTransport):
    """A listening TCP socket; one vehicle (or bridge) at a time, re-accepted when it drops."""

    def __init__(
        self,
        host: str,
        port: int,
        *,
        clock: MonotonicClock = SYSTEM_CLOCK,
        retry_s: float = RECONNECT_S,
    ) -> None:
        super().__init__(clock, 0.0)
        try:
            self._server = socket.create_server((host, port))
        except OSError as exc:
            raise TransportError(f"tcpin://{host}:{port}: cannot listen: {exc}") from exc
        self._server.setblocking(False)
        self.address: Address = (
            str(self._server.getsockname()[0]),
            int(self._server.getsockname()[1]),
        )
        self._client: socket.socket | None = None
        del retry_s  # accepting needs no back-off: the listener is always there

    def __str__(self) -> str:
        return f"tcpin://{self.address[0]}:{self.address[1]}"

    @property
    def connected(self) -> bool:
        return self._client is not None

    def _try_connect(self) -> None:
        try:
            client, _peer = self._server.accept()
        except (BlockingIOError, InterruptedError):
            return
        client.setblocking(False)
        client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._client = client
        self.counters.connects += 1

    def fileno(self) -> int:
        """The client's descriptor; the listener's while nobody is connected."""
        self._maybe_connect()
        return self._client.fileno() if self._client is not None else self._server.fileno()

    def _read(self) -> bytes | None:
        assert self._client is not None
        try:
            data = self._client.recv(READ_CHUNK_BYTES)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            return None
        return data if data else None

    def _write(self, data: bytes) -> bool:
        assert self._client is not None
        try:
            self._client.sendall(data)
        except (BlockingIOError, InterruptedError):
            return False
        except OSError:
            self._lost("send failed")
            return False
        return True

    def _drop(self) -> None:
        if self._client is not None:
            self._client.close()
        self._client = None

    def _fd(self) -> int:
        assert self._client is not None
        return self._client.fileno()

    def close(self) -> None:
        """Close the connection and the listener."""
        super().close()
        self._server.close()


class SerialTransport(_StreamTransport):
    """A serial port (a telemetry radio) through pyserial, re-opened when unplugged."""

    def __init__(
        self,
        device: str,
        baud: int,
        *,
        clock: MonotonicClock = SYSTEM_CLOCK,
        retry_s: float = RECONNECT_S,
    ) -> None:
        super().__init__(clock, retry_s)
        try:
            import serial  # pyserial: only this transport needs it
        except ImportError as exc:  # pragma: no cover - a declared dependency
            raise TransportError("serial links need pyserial (pip install pyserial)") from exc
        self._serial_mod: Any = serial
        self.device, self.baud = device, baud
        self._port: Any = None
        self._maybe_connect()
        if self._port is None:
            raise TransportError(f"serial://{device}:{baud}: cannot open the port")

    def __str__(self) -> str:
        return f"serial://{self.device}:{self.baud}"

    @property
    def connected(self) -> bool:
        return self._port is not None

    def _try_connect(self) -> None:
        try:
            port = self._serial_mod.Serial(
                self.device, self.baud, timeout=0, write_timeout=0, exclusive=True
            )
        except (OSError, self._serial_mod.SerialException) as exc:
            log.debug("%s: %s", self, exc)
            return
        self._port = port
        self.counters.connects += 1

    def _read(self) -> bytes | None:
        try:
            waiting = self._port.in_waiting
            data: bytes = self._port.read(waiting or 1)
        except (OSError, self._serial_mod.SerialException):
            return None
        return data

    def _write(self, data: bytes) -> bool:
        try:
            self._port.write(data)
        except self._serial_mod.SerialTimeoutException:
            return False  # the port's buffer is full: this datagram is dropped
        except (OSError, self._serial_mod.SerialException):
            self._lost("write failed")
            return False
        return True

    def _drop(self) -> None:
        if self._port is not None:
            with contextlib.suppress(OSError, self._serial_mod.SerialException):
                self._port.close()
        self._port = None

    def _fd(self) -> int:
        return int(self._port.fileno())


class UdpInTransport:
    """A bound UDP socket a vehicle sends to (``udpin://``); replies go to the last sender."""

    def __init__(self, host: str, port: int) -> None:
        try:
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._sock.bind((host, port))
            self._sock.setblocking(False)
        except OSError as exc:
            raise TransportError(f"udpin://{host}:{port}: cannot bind: {exc}") from exc
        self.address: Address = (str(self._sock.getsockname()[0]), int(self._sock.getsockname()[1]))
        self.peer: Address | None = None
        """Who sent last (None: nobody yet; sends are refused until then)."""

    def send(self, datagram: bytes) -> bool:
        """Send to the last sender; False before anyone sent."""
        if self.peer is None:
            return False
        try:
            self._sock.sendto(datagram, self.peer)
        except OSError:
            return False
        return True

    def receive(self) -> bytes | None:
        """The next datagram, or None."""
        try:
            data, peer = self._sock.recvfrom(MAX_DATAGRAM_BYTES)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError:
            return None
        self.peer = (str(peer[0]), int(peer[1]))
        return data

    def fileno(self) -> int:
        """The socket's descriptor."""
        return self._sock.fileno()

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()


def open_transport(
    endpoint: LinkEndpoint, *, clock: MonotonicClock = SYSTEM_CLOCK
) -> DatagramTransport:
    """The transport of ``endpoint`` (TransportError when it cannot be opened)."""
    if endpoint.scheme == "udpout":
        return UdpTransport(endpoint.host, endpoint.port)
    if endpoint.scheme == "udpin":
        return UdpInTransport(endpoint.host, endpoint.port)
    if endpoint.scheme == "tcpout":
        return TcpOutTransport(endpoint.host, endpoint.port, clock=clock)
    if endpoint.scheme == "tcpin":
        return TcpInTransport(endpoint.host, endpoint.port, clock=clock)
    return SerialTransport(endpoint.device, endpoint.baud, clock=clock)


__all__ = [
    "RECONNECT_S",
    "SerialTransport",
    "StreamCounters",
    "StreamFramer",
    "TcpInTransport",
    "TcpOutTransport",
    "UdpInTransport",
    "open_transport",
]
