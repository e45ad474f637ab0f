"""What crosses the wire of one vehicle session (pure): the filter seam, counters, the outbox.

Every outgoing datagram passes through a ``tx_filter`` and every incoming
one through an ``rx_filter`` (:data:`DatagramFilter`, identity by default):
the seam for link impairment (:mod:`mavform.link.impairment`). The
:class:`Outbox` turns a session's frames into datagrams: with no filter, the
frames of one tick share one datagram (MAVLink allows several frames per
datagram: half the sends and wake-ups in lockstep); a filter sees one frame
per datagram, so that it can judge each (e.g. SYSTEM_TIME). It hands them to
the transport's send and counts what went.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Protocol

DatagramFilter = Callable[[bytes], Iterable[bytes]]
"""Maps one datagram to the datagrams to deliver now (drop: none; duplicate: two)."""

DatagramSend = Callable[[bytes], bool]
"""Puts one datagram on the wire; False when the transport refused it."""


def identity_filter(datagram: bytes) -> tuple[bytes, ...]:
    """The default filter: deliver every datagram unchanged."""
    return (datagram,)


class DelayingFilter(Protocol):
    """A filter that holds datagrams back and releases them when polled (impairment delay)."""

    def __call__(self, datagram: bytes) -> Iterable[bytes]: ...
    def poll(self) -> Iterable[bytes]: ...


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


class Outbox:
    """A session's outgoing frames as datagrams on the wire (batched, or one per frame)."""

    def __init__(
        self,
        send: DatagramSend,
        counters: LinkCounters,
        tx_filter: DatagramFilter = identity_filter,
    ) -> None:
        self._send = send
        self._counters = counters
        self._tx_filter = tx_filter
        self.batching = tx_filter is identity_filter
        """True without a filter: frames wait for :meth:`flush` and leave as one datagram."""
        self._batch: list[bytes] = []

    @property
    def delays(self) -> bool:
        """Whether the filter holds datagrams back (then :meth:`release` every tick)."""
        return hasattr(self._tx_filter, "poll")

    def put(self, frame: bytes) -> None:
        """One frame out: batched, or through the filter at once."""
        if self.batching:
            self._batch.append(frame)
            return
        delivered = 0
        for datagram in self._tx_filter(frame):
            # A refused send (nothing listens yet: ICMP on loopback) is not fatal.
            delivered += self._put(datagram)
        if delivered == 0:
            self._counters.tx_filtered_out += 1

    def flush(self) -> None:
        """Send the frames batched since the last flush as one datagram."""
        if self._batch:
            self._put(b"".join(self._batch))
            self._batch.clear()

    def release(self) -> None:
        """Send what a delaying filter releases now."""
        poll = getattr(self._tx_filter, "poll", None)
        if poll is not None:
            for datagram in poll():
                self._put(datagram)

    def _put(self, datagram: bytes) -> bool:
        if not self._send(datagram):
            return False
        self._counters.tx_datagrams += 1
        return True
