"""A vehicle session on a transport: what the manager selects on and reads from.

:class:`VehicleConnection` joins a pure :class:`mavform.link.session.VehicleSession`
to a :class:`mavform.link.transport.DatagramTransport`: the session sends
through the transport, and :meth:`VehicleConnection.receive` moves what the
transport has waiting into the session. :func:`open_udp_connection` builds
the usual pair (one connected UDP socket per vehicle).
"""

from __future__ import annotations

from typing import Any

from mavform.link.session import SessionConfig, VehicleSession
from mavform.link.transport import DatagramTransport, UdpTransport


class VehicleConnection:
    """One vehicle's session and the transport under it."""

    def __init__(self, session: VehicleSession, transport: DatagramTransport) -> None:
        self.session = session
        self.transport = transport

    def receive(self, now_s: float, max_datagrams: int = 1000) -> int:
        """Read and decode up to ``max_datagrams`` waiting datagrams; returns how many were read.

        ``max_datagrams = 1`` after a ``select`` said readable costs one system call
        (no extra ``recv`` to learn that the queue is empty).
        """
        count = 0
        receive = self.transport.receive
        session = self.session
        session.set_now(now_s)
        while count < max_datagrams:
            data = receive()
            if data is None:
                break
            count += 1
            session.receive_datagram(data, now_s)
        return count

    def fileno(self) -> int:
        """The transport's descriptor (for select)."""
        return self.transport.fileno()

    def close(self) -> None:
        """Close the transport."""
        self.transport.close()


def open_udp_connection(
    config: SessionConfig, host: str, port: int, **session_kwargs: Any
) -> VehicleConnection:
    """A session for ``config`` over a new UDP socket to ``host:port``.

    ``session_kwargs`` go to :class:`VehicleSession` (filters, sinks, codec, frame).
    """
    transport = UdpTransport(host, port)
    return VehicleConnection(VehicleSession(config, transport.send, **session_kwargs), transport)
