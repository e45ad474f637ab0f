"""A vehicle session on a transport: what the manager selects on and reads from.

:class:`VehicleConnection` joins a pure :class:`mavform.link.session.VehicleSession`
to a :class:`mavform.link.transport.DatagramTransport`: the session sends
through the transport, and :meth:`VehicleConnection.receive` moves what the
transport has waiting into the session. :func:`open_udp_connection` builds
the usual pair (one connected UDP socket per vehicle), :func:`open_connection`
one for any connection string (:mod:`mavform.link.endpoints`; TCP, serial and
UDP-in transports in :mod:`mavform.link.transports`).

Every datagram (or stream frame) received is first shown to ``tap`` when one
is given (the GCS router forwards it, :mod:`mavform.running.gcs_router`).
On a stream, frames of messages outside the common dialect (ArduPilot's own,
e.g. AHRS or MEMINFO) are counted in ``other_dialect_frames`` and not
decoded: the manager reads none of them, and they would count as bad frames.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from mavform.link.endpoints import LinkEndpoint
from mavform.link.session import SessionConfig, VehicleSession
from mavform.link.transport import DatagramTransport, UdpTransport
from mavform.link.transports import open_transport
from mavlayer.clock import SYSTEM_CLOCK, MonotonicClock
from mavlayer.codec import MAVLINK2_STX

FrameTap = Callable[[bytes], None]
"""Sees every datagram or frame received from the vehicle, before the session."""


def _common_message(frame: bytes) -> bool:
    if frame[:1] == bytes([MAVLINK2_STX]) and len(frame) >= 10:
        msg_id = frame[7] | frame[8] << 8 | frame[9] << 16
    elif len(frame) >= 6:
        msg_id = frame[5]
    else:
        return True  # let the codec count it
    return msg_id in mavlink2.mavlink_map


class VehicleConnection:
    """One vehicle's session and the transport under it."""

    def __init__(
        self,
        session: VehicleSession,
        transport: DatagramTransport,
        *,
        stream: bool = False,
        tap: FrameTap | None = None,
    ) -> None:
        self.session = session
        self.transport = transport
        self.stream = stream
        """True when ``receive`` returns frames cut from a byte stream (TCP, serial)."""
        self.tap = tap
        """Sees every datagram received (the GCS router), or None."""
        self.other_dialect_frames = 0
        """Stream frames of messages outside the common dialect, not decoded."""

    def receive(self, now_s: float, max_datagrams: int = 1000) -> int:
        """Read and decode up to ``max_datagrams`` waiting datagrams; returns how many were read.

        ``max_datagrams = 1`` after a ``select`` said readable costs one system call
        (no extra ``recv`` to learn that the queue is empty).
        """
        count = 0
        receive = self.transport.receive
        session = self.session
        session.set_now(now_s)
        tap, stream = self.tap, self.stream
        while count < max_datagrams:
            data = receive()
            if data is None:
                break
            count += 1
            if tap is not None:
                tap(data)
            if stream and not _common_message(data):
                self.other_dialect_frames += 1
                continue
            session.receive_datagram(data, now_s)
        return count

    def send_raw(self, datagram: bytes) -> bool:
        """Put bytes from elsewhere (a GCS, through the router) on this vehicle's transport."""
        return self.transport.send(datagram)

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


def open_connection(
    config: SessionConfig,
    endpoint: LinkEndpoint,
    *,
    clock: MonotonicClock = SYSTEM_CLOCK,
    tap: FrameTap | None = None,
    **session_kwargs: Any,
) -> VehicleConnection:
    """A session for ``config`` over the transport of ``endpoint`` (any connection string).

    ``clock`` times the stream transports' reconnects; ``session_kwargs`` go to
    :class:`VehicleSession` (filters, sinks, codec, frame).
    """
    transport = open_transport(endpoint, clock=clock)
    session = VehicleSession(config, transport.send, **session_kwargs)
    return VehicleConnection(session, transport, stream=endpoint.is_stream, tap=tap)
