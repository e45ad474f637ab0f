"""Transports under a vehicle session: the small interface, and UDP.

A :class:`DatagramTransport` moves whole datagrams between the manager and
one vehicle endpoint and nothing else (no MAVLink, no clock). UDP
(:class:`UdpTransport`: one connected, non-blocking socket) is the one the
project uses; a TCP or serial transport fits the same interface by cutting
its byte stream at MAVLink frame boundaries
(:func:`mavlayer.codec.frame_length`) and returning whole frames from
:meth:`DatagramTransport.receive`.
"""

from __future__ import annotations

import socket
from typing import Protocol

from mavlayer.errors import MavformError
from mavlayer.udp import MAX_DATAGRAM_BYTES, Address


class TransportError(MavformError):
    """A transport could not be set up (bad address, socket failure)."""


class DatagramTransport(Protocol):
    """Whole datagrams to and from one vehicle endpoint, never blocking."""

    def send(self, datagram: bytes) -> bool:
        """Send one datagram; False if it was refused (nothing listens yet, a full buffer)."""
        ...

    def receive(self) -> bytes | None:
        """The next datagram already waiting, or None when none is (no waiting)."""
        ...

    def fileno(self) -> int:
        """A descriptor that ``select`` reports readable when :meth:`receive` has data."""
        ...

    def close(self) -> None:
        """Release the transport (idempotent)."""
        ...


def connected_udp_socket(
    host: str, port: int, *, rcvbuf_bytes: int | None = None, what: str = "link"
) -> socket.socket:
    """A non-blocking UDP socket connected to ``host:port``, bound to an OS-chosen port.

    Bound to 127.0.0.1 when ``host`` is on loopback (any address otherwise);
    ``rcvbuf_bytes`` asks for a receive buffer (capped by the OS). Raises
    :class:`TransportError` naming ``what`` when the socket cannot be opened.
    """
    try:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    except OSError as exc:
        raise TransportError(f"cannot open a UDP socket: {exc}") from exc
    try:
        if rcvbuf_bytes is not None:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf_bytes)
        sock.bind(("127.0.0.1" if host.startswith("127.") else "", 0))
        sock.connect((host, port))
        sock.setblocking(False)
    except (OSError, OverflowError) as exc:
        sock.close()
        raise TransportError(f"cannot open {what} to {host}:{port}: {exc}") from exc
    return sock


class UdpTransport:
    """One connected, non-blocking UDP socket to a vehicle endpoint.

    Bound to 127.0.0.1 when the vehicle is on loopback (any address
    otherwise), port chosen by the OS. Errors from earlier sends that nobody
    received (ICMP port unreachable on loopback, reported on a later call)
    are swallowed: a vehicle that is not up yet is not an error.
    """

    def __init__(self, host: str, port: int) -> None:
        self._sock = connected_udp_socket(host, port)

    @property
    def local_address(self) -> Address:
        """The bound (host, port) the vehicle sees as the manager's."""
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def send(self, datagram: bytes) -> bool:
        """Send one datagram; False if the OS refused it."""
        try:
            self._sock.send(datagram)
        except OSError:
            return False
        return True

    def receive(self) -> bytes | None:
        """The next waiting datagram, or None."""
        recv = self._sock.recv
        while True:
            try:
                return recv(MAX_DATAGRAM_BYTES)
            except (BlockingIOError, InterruptedError):
                return None
            except OSError:
                # ECONNREFUSED from an earlier send to a port nobody holds.
                continue

    def fileno(self) -> int:
        """The socket's descriptor (for select)."""
        return self._sock.fileno()

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()
