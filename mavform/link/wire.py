"""What crosses the wire of one vehicle session (pure): the filter seam, counters, the outbox.

Every outgoing datagram passes through a ``tx_filter`` and every incoming
one through an ``rx_filter`` (:data:`DatagramFilter`, identity by default):
the seam for link impairment (:mod:`mavform.link.impairment`). The
:class:`Outbox` turns a session's frames into datagrams: the frames of one
tick share one datagram (MAVLink allows several frames per datagram: half
the sends and wake-ups in lockstep). A filter sees one frame per call, when
the frame is put (at the session's simulation time), so that it can judge
each (e.g. SYSTEM_TIME); what it passes, and what a delaying filter releases
when polled, joins the tick's datagram. So a lockstep tick reaches the
vehicle as one datagram with or without impairment, and the vehicle answers
it with one datagram (what it cuts its replies into never depends on how its
socket happened to be drained: docs/reliability.md, "Reproducible impaired
runs"). It hands them to the transport's send and counts what went.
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
    """A session's outgoing frames as datagrams on the wire: one per :meth:`flush`."""

    def __init__(
        self,
        send: DatagramSend,
        counters: LinkCounters,
        tx_filter: DatagramFilter = identity_filter,
    ) -> None:
        self._send = send
        self._counters = counters
        self._tx_filter = tx_filter
        self._filtered = tx_filter is not identity_filter
        self._poll: Callable[[], Iterable[bytes]] | None = getattr(tx_filter, "poll", None)
        self._batch: list[bytes] = []

    @property
    def delays(self) -> bool:
        """Whether the filter holds datagrams back (then :meth:`release` every tick)."""
        return self._poll is not None

    def put(self, frame: bytes) -> None:
        """One frame out: through the filter at once, what it passes waits for :meth:`flush`."""
        if not self._filtered:
            self._batch.append(frame)
            return
        before = len(self._batch)
        self._batch.extend(self._tx_filter(frame))
        if len(self._batch) == before:
            self._counters.tx_filtered_out += 1

    def flush(self) -> None:
        """Send the frames batched since the last flush as one datagram."""
        if self._batch:
            self._put(b"".join(self._batch))
            self._batch.clear()

    def release(self) -> None:
        """Batch what a delaying filter releases now (it leaves at the next :meth:`flush`)."""
        if self._poll is not None:
            self._batch.extend(self._poll())

    def _put(self, datagram: bytes) -> bool:
        # A refused send (nothing listens yet: ICMP on loopback) is not fatal.
        if not self._send(datagram):
            return False
        self._counters.tx_datagrams += 1
        return True
