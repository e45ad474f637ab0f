"""Deterministic radio-link impairment: loss, delay, jitter, duplication, reordering.

A pure model of one direction of one vehicle link (link faults, docs/architecture.md).
The paper (Liu et al., ICUAS 2015) assumes perfect communication between the
leader, the followers and the ground; this module is how the tests and users
take that assumption away. It knows nothing of sockets or wall time:
simulation time comes in as an argument, and every random draw comes from
``numpy.random.default_rng`` seeded by ``(seed, stream_id)``, so a lockstep run
with the same scenario and seed impairs exactly the same datagrams.

Model, per submitted datagram (four uniform draws, always, so the random
stream does not depend on the configuration or on earlier outcomes):

1. lost with probability ``loss``;
2. otherwise due at ``t + delay + jitter * u``, ``u`` uniform in [-1, 1],
   never earlier than ``t`` and never earlier than the previous in-order
   datagram: jitter stretches the queue like a serial radio, it does not
   reorder on its own;
3. with probability ``reorder`` it is held back and delivered right after the
   next in-order datagram of the stream (one adjacent swap), or after
   ``reorder_hold_ms`` if nothing follows;
4. with probability ``duplicate`` a second copy is delivered right after it.

Lockstep control messages (``SYSTEM_TIME`` with ``time_unix_usec == 0``, see
docs/lockstep.md) are the simulation's clock, not
radio traffic: :class:`ImpairmentFilter` passes them straight through, after
releasing whatever is due, and never drops, delays or duplicates them. In
lockstep a datagram usually *batches* radio traffic with the clock (a vehicle
sends a step's telemetry plus its "done" in one datagram, the manager its
setpoint, commands and the next SYSTEM_TIME): the filter cuts such a
datagram at its control frames (:func:`partition_control`) and impairs the
other frames together, as the one datagram the radio would have carried
(one loss draw per batch, so a lost batch loses the step's telemetry, as a
lost UDP datagram does).

A scheduled *outage* (:class:`Outage`, ``--link-outage SYSID:START_S-END_S``)
is total loss of one vehicle's link in both directions during a window of
simulation time: nothing but the lockstep clock gets through, including
datagrams that were already in flight when it began.
"""

from __future__ import annotations

import argparse
import heapq
import math
import struct
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Literal

import numpy as np

from mavlayer.codec import frame_length
from mavlayer.errors import MavformError

MAVLINK2_MAGIC = 0xFD
MAVLINK1_MAGIC = 0xFE
MSG_ID_SYSTEM_TIME = 2
_MAVLINK2_HEADER_LEN = 10
_MAVLINK1_HEADER_LEN = 6

Direction = Literal["uplink", "downlink"]
"""``uplink``: manager -> vehicle (tx on the manager's link); ``downlink``: the reverse."""


class ImpairmentError(MavformError, ValueError):
    """An impairment setting is out of range or cannot be parsed."""


@dataclass(frozen=True)
class ImpairmentConfig:
    """Impairment of one direction of one link. All zero = a perfect link."""

    loss: float = 0.0
    """Probability that a datagram is lost, 0..1."""
    delay_ms: float = 0.0
    """Fixed one-way delay, milliseconds."""
    jitter_ms: float = 0.0
    """Half-width of the uniform delay spread around ``delay_ms``, milliseconds."""
    duplicate: float = 0.0
    """Probability that a delivered datagram arrives twice, 0..1."""
    reorder: float = 0.0
    """Probability that a datagram swaps places with the next one, 0..1."""
    reorder_hold_ms: float = 200.0
    """Longest a reordered datagram waits for a successor, milliseconds."""

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not 0.0 <= value <= 1.0:
                raise ImpairmentError(f"{name}: must be a probability in [0, 1], got {value!r}")
        for name in ("delay_ms", "jitter_ms", "reorder_hold_ms"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value < 0.0:
                raise ImpairmentError(f"{name}: must be a finite number >= 0, got {value!r}")

    @property
    def is_perfect(self) -> bool:
        """True when this configuration changes nothing."""
        return (
            self.loss == 0.0
            and self.delay_ms == 0.0
            and self.jitter_ms == 0.0
            and self.duplicate == 0.0
            and self.reorder == 0.0
        )

    @classmethod
    def from_values(cls, values: Mapping[str, object]) -> ImpairmentConfig:
        """Build from CLI-style values (strings or numbers), keyed by field name.

        ``None`` values are skipped (an unset flag keeps the default); unknown
        keys and unparsable numbers raise :class:`ImpairmentError` naming the key.
        """
        known = {f.name for f in fields(cls)}
        kwargs: dict[str, float] = {}
        for key, raw in values.items():
            name = key.replace("-", "_")
            if name not in known:
                raise ImpairmentError(f"{key}: unknown impairment setting (known: {sorted(known)})")
            if raw is None:
                continue
            kwargs[name] = _parse_number(key, raw)
        return cls(**kwargs)

    @classmethod
    def parse(cls, spec: str) -> ImpairmentConfig:
        """Parse ``"loss=0.2,delay_ms=100,jitter_ms=20"`` (empty string = perfect link)."""
        values: dict[str, object] = {}
        for item in spec.split(","):
            item = item.strip()
            if not item:
                continue
            key, sep, raw = item.partition("=")
            if not sep:
                raise ImpairmentError(f"{item!r}: expected key=value")
            values[key.strip()] = raw.strip()
        return cls.from_values(values)


_CLI_FIELDS = (
    ("loss", "probability that a datagram is lost, 0..1"),
    ("delay-ms", "fixed one-way delay, ms"),
    ("jitter-ms", "uniform delay spread +/- around the delay, ms"),
    ("duplicate", "probability that a datagram arrives twice, 0..1"),
    ("reorder", "probability that a datagram swaps with the next one, 0..1"),
)


def add_impairment_arguments(parser: argparse.ArgumentParser, prefix: str = "link-") -> None:
    """Add ``--<prefix>loss``, ``--<prefix>delay-ms``, ... (the ``--link-*`` flags)."""
    for name, help_text in _CLI_FIELDS:
        parser.add_argument(f"--{prefix}{name}", type=float, default=None, help=help_text)


def config_from_arguments(args: argparse.Namespace, prefix: str = "link-") -> ImpairmentConfig:
    """The :class:`ImpairmentConfig` given by :func:`add_impairment_arguments` flags."""
    values: dict[str, object] = {}
    for name, _ in _CLI_FIELDS:
        values[name] = getattr(args, f"{prefix}{name}".replace("-", "_"), None)
    return ImpairmentConfig.from_values(values)


def _parse_number(key: str, raw: object) -> float:
    if isinstance(raw, bool):
        raise ImpairmentError(f"{key}: expected a number, got {raw!r}")
    if isinstance(raw, int | float):
        return float(raw)
    if isinstance(raw, str):
        try:
            return float(raw)
        except ValueError:
            raise ImpairmentError(f"{key}: expected a number, got {raw!r}") from None
    raise ImpairmentError(f"{key}: expected a number, got {raw!r}")


@dataclass(frozen=True)
class ImpairmentStats:
    """Counters of one :class:`LinkImpairment` (or filter)."""

    submitted: int
    """Datagrams offered to the link."""
    dropped: int
    """Datagrams lost."""
    duplicated: int
    """Extra copies created."""
    reordered: int
    """Datagrams held back to swap with a successor."""
    delivered: int
    """Datagrams handed out by ``release`` (copies included)."""
    bypassed: int
    """Lockstep control datagrams passed straight through (filters only)."""
    pending: int
    """Datagrams still in flight."""
    outage_dropped: int = 0
    """Datagrams (or batches) lost to a scheduled outage (filters only)."""


def stream_id_for(sysid: int, direction: Direction) -> int:
    """Stable stream id of one direction of the link to vehicle ``sysid``."""
    if direction not in ("uplink", "downlink"):
        raise ImpairmentError(f"direction: must be 'uplink' or 'downlink', got {direction!r}")
    return 2 * int(sysid) + (0 if direction == "uplink" else 1)


def _seed_words(seed: int, stream_id: int | str) -> list[int]:
    if isinstance(stream_id, str):
        # crc32 is stable across processes, unlike hash().
        stream_id = zlib.crc32(stream_id.encode("utf-8"))
    if seed < 0 or stream_id < 0:
        raise ImpairmentError(f"seed and stream_id must be >= 0, got {seed}, {stream_id}")
    return [int(seed), int(stream_id)]


class LinkImpairment:
    """One direction of one link, impaired deterministically from ``(seed, stream_id)``.

    ``submit`` a datagram when it is sent, ``release`` at any later time to get
    those whose delivery time has come, in delivery order. Times are
    simulation seconds and must not go backwards.
    """

    def __init__(self, config: ImpairmentConfig, seed: int, stream_id: int | str = 0) -> None:
        self._config = config
        self._rng = np.random.default_rng(_seed_words(seed, stream_id))
        # heap of (due_s, order, datagram); order breaks ties in submission order.
        self._queue: list[tuple[float, int, bytes]] = []
        self._held: list[tuple[float, bytes]] = []  # reordered: (latest due_s, datagram)
        self._order = 0
        self._last_in_order_due_s = -math.inf
        self._last_t_s = -math.inf
        self._submitted = 0
        self._dropped = 0
        self._duplicated = 0
        self._reordered = 0
        self._delivered = 0

    @property
    def config(self) -> ImpairmentConfig:
        """The configuration this link was built with."""
        return self._config

    def _push(self, due_s: float, datagram: bytes) -> None:
        heapq.heappush(self._queue, (due_s, self._order, datagram))
        self._order += 1

    def _check_time(self, t_s: float) -> None:
        if not math.isfinite(t_s):
            raise ImpairmentError(f"time must be finite, got {t_s!r}")
        if t_s < self._last_t_s:
            raise ImpairmentError(f"time went backwards: {t_s} < {self._last_t_s}")
        self._last_t_s = t_s

    def submit(self, t_s: float, datagram: bytes) -> None:
        """Offer ``datagram``, sent at simulation time ``t_s`` seconds."""
        self._check_time(t_s)
        cfg = self._config
        u_loss, u_jitter, u_dup, u_reorder = self._rng.random(4)
        self._submitted += 1
        if u_loss < cfg.loss:
            self._dropped += 1
            return
        delay_s = (cfg.delay_ms + cfg.jitter_ms * (2.0 * u_jitter - 1.0)) / 1000.0
        due_s = t_s + max(delay_s, 0.0)
        copies = 2 if u_dup < cfg.duplicate else 1
        self._duplicated += copies - 1
        if u_reorder < cfg.reorder:
            self._reordered += 1
            latest_s = max(due_s, self._last_in_order_due_s) + cfg.reorder_hold_ms / 1000.0
            self._held.extend((latest_s, datagram) for _ in range(copies))
            return
        due_s = max(due_s, self._last_in_order_due_s)
        self._last_in_order_due_s = due_s
        for _ in range(copies):
            self._push(due_s, datagram)
        # The held ones overtake nobody: they go right after this successor.
        for _, held in self._held:
            self._push(due_s, held)
        self._held.clear()

    def discard(self, t_s: float) -> None:
        """Count a datagram lost to an outage; draws like :meth:`submit` (stream stays aligned)."""
        self._check_time(t_s)
        self._rng.random(4)
        self._submitted += 1
        self._dropped += 1

    def release(self, t_s: float) -> list[bytes]:
        """Datagrams due at or before ``t_s``, in delivery order."""
        self._check_time(t_s)
        if self._held:
            expired = [(s, d) for s, d in self._held if s <= t_s]
            if expired:
                self._held = [(s, d) for s, d in self._held if s > t_s]
                for due_s, held in expired:
                    self._push(due_s, held)
        out: list[bytes] = []
        while self._queue and self._queue[0][0] <= t_s:
            out.append(heapq.heappop(self._queue)[2])
        self._delivered += len(out)
        return out

    def next_due_s(self) -> float | None:
        """Earliest time something is due (``None`` when nothing is in flight)."""
        candidates = [s for s, _ in self._held]
        if self._queue:
            candidates.append(self._queue[0][0])
        return min(candidates) if candidates else None

    @property
    def pending(self) -> int:
        """Datagrams in flight (queued or held for reordering)."""
        return len(self._queue) + len(self._held)

    def stats(self, bypassed: int = 0, outage_dropped: int = 0) -> ImpairmentStats:
        """A snapshot of the counters."""
        return ImpairmentStats(
            outage_dropped=outage_dropped,
            submitted=self._submitted,
            dropped=self._dropped,
            duplicated=self._duplicated,
            reordered=self._reordered,
            delivered=self._delivered,
            bypassed=bypassed,
            pending=self.pending,
        )


def is_lockstep_control(datagram: bytes) -> bool:
    """True for a lockstep step/done message: SYSTEM_TIME with ``time_unix_usec == 0``.

    Reads the frame header only (no CRC check, no pymavlink): MAVLink 2
    (magic 0xFD, 24-bit msgid at bytes 7..9, payload from byte 10) or MAVLink 1
    (magic 0xFE, msgid at byte 5, payload from byte 6). MAVLink 2 truncates
    trailing zero bytes of the payload, so a short payload is zero-padded
    before ``time_unix_usec`` (its first 8 bytes, little-endian) is read. Only
    the first frame of a datagram is looked at.
    """
    n = len(datagram)
    if n < 1:
        return False
    magic = datagram[0]
    if magic == MAVLINK2_MAGIC:
        if n < _MAVLINK2_HEADER_LEN + 2:
            return False
        length = datagram[1]
        msgid = datagram[7] | datagram[8] << 8 | datagram[9] << 16
        start = _MAVLINK2_HEADER_LEN
    elif magic == MAVLINK1_MAGIC:
        if n < _MAVLINK1_HEADER_LEN + 2:
            return False
        length = datagram[1]
        msgid = datagram[5]
        start = _MAVLINK1_HEADER_LEN
    else:
        return False
    if msgid != MSG_ID_SYSTEM_TIME or length < 1 or n < start + length + 2:
        return False
    head = bytes(datagram[start : start + min(length, 8)]).ljust(8, b"\x00")
    (time_unix_usec,) = struct.unpack("<Q", head)
    return bool(time_unix_usec == 0)


_MAX_FRAMES_WALKED = 256


def _frame_length(datagram: bytes, offset: int) -> int | None:
    """Length of the whole frame starting at ``offset``, or None (not a whole frame)."""
    length = frame_length(datagram, offset)
    return length if length is not None and offset + length <= len(datagram) else None


def partition_control(datagram: bytes) -> list[tuple[bool, bytes]]:
    """Cut a (possibly batched) datagram into ``(is_control, bytes)`` segments, in order.

    Lockstep control frames (:func:`is_lockstep_control`) become segments of
    their own; runs of other frames are joined into one segment. The walk
    follows the header lengths (at most 256 frames); from the first byte that
    does not start a whole frame, the rest of the datagram joins the current
    non-control segment unchanged. A datagram without a control frame is one
    segment ``[(False, datagram)]``; joining the segments gives back the datagram.
    """
    segments: list[tuple[bool, bytes]] = []
    offset = 0
    run_start = 0
    n = len(datagram)
    for _ in range(_MAX_FRAMES_WALKED):
        if offset >= n:
            break
        length = _frame_length(datagram, offset)
        if length is None:
            break
        frame = datagram[offset : offset + length]
        if is_lockstep_control(frame):
            if run_start < offset:
                segments.append((False, bytes(datagram[run_start:offset])))
            segments.append((True, bytes(frame)))
            run_start = offset + length
        offset += length
    if run_start < n:
        segments.append((False, bytes(datagram[run_start:])))
    return segments


def holds_lockstep_control(datagram: bytes) -> bool:
    """True if any frame of a (possibly batched) datagram is a lockstep control message.

    Walks the frames by their header lengths (MAVLink 2: 12 + payload, plus 13
    when signed; MAVLink 1: 8 + payload), at most 256 frames; stops at the
    first byte that does not start a whole frame.
    """
    return any(is_control for is_control, _ in partition_control(datagram))


@dataclass(frozen=True)
class Outage:
    """Total loss of vehicle ``sysid``'s link, both directions, for ``start_s <= t < end_s``."""

    sysid: int
    """The vehicle whose link goes dark."""
    start_s: float
    """Simulation time the outage begins, s."""
    end_s: float
    """Simulation time the link returns, s."""

    def __post_init__(self) -> None:
        if not 1 <= self.sysid <= 255:
            raise ImpairmentError(f"outage sysid must be 1..255, got {self.sysid}")
        if not (math.isfinite(self.start_s) and math.isfinite(self.end_s)):
            raise ImpairmentError("outage times must be finite")
        if not 0.0 <= self.start_s < self.end_s:
            raise ImpairmentError(
                f"outage window must satisfy 0 <= start < end, got {self.start_s}-{self.end_s}"
            )

    def covers(self, t_s: float) -> bool:
        """True while the link is dark at simulation time ``t_s``."""
        return self.start_s <= t_s < self.end_s

    @classmethod
    def parse(cls, spec: str) -> Outage:
        """Parse ``"SYSID:START_S-END_S"``, e.g. ``"3:60-75"`` (seconds of simulation time)."""
        sysid_text, sep, window = spec.strip().partition(":")
        start_text, dash, end_text = window.partition("-")
        if not sep or not dash:
            raise ImpairmentError(f"{spec!r}: expected SYSID:START_S-END_S, e.g. 3:60-75")
        try:
            sysid = int(sysid_text)
            start_s, end_s = float(start_text), float(end_text)
        except ValueError:
            raise ImpairmentError(f"{spec!r}: expected SYSID:START_S-END_S, e.g. 3:60-75") from None
        return cls(sysid, start_s, end_s)


def add_outage_argument(parser: argparse.ArgumentParser, flag: str = "--link-outage") -> None:
    """Add the repeatable ``--link-outage SYSID:START_S-END_S`` flag (parsed to :class:`Outage`)."""

    def parse(text: str) -> Outage:
        try:
            return Outage.parse(text)
        except ImpairmentError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    parser.add_argument(
        flag,
        action="append",
        type=parse,
        default=[],
        metavar="SYSID:START_S-END_S",
        help="total loss of one vehicle's link, both directions, in this window "
        "of simulation time (repeatable)",
    )


class ImpairmentFilter:
    """A link hook: ``filter(datagram) -> datagrams to pass on now``.

    Wraps a :class:`LinkImpairment` and a simulation-time source (a
    ``Clock.now_s``). Each call first releases whatever has fallen due. A
    datagram without lockstep control frames is submitted to the impaired
    link whole. A datagram that holds control frames is cut at them
    (:func:`partition_control`): each run of other frames is submitted as one
    datagram (one loss/delay draw for the batch), and each control frame is
    passed straight through after releasing what is due, so telemetry or
    setpoints due before a step are applied before it. ``outages`` (windows
    of simulation time) drop everything but control frames, in flight or
    new. Call :meth:`poll` once per tick so delayed datagrams come out even
    when nothing new flows.
    """

    def __init__(
        self,
        impairment: LinkImpairment,
        now_s: Callable[[], float],
        outages: Sequence[Outage] = (),
    ) -> None:
        self._impairment = impairment
        self._now_s = now_s
        self._outages = tuple(outages)
        self._bypassed = 0
        self._outage_dropped = 0

    @property
    def impairment(self) -> LinkImpairment:
        """The underlying model."""
        return self._impairment

    @property
    def outages(self) -> tuple[Outage, ...]:
        """The scheduled outages of this link."""
        return self._outages

    def in_outage(self, t_s: float) -> bool:
        """True while a scheduled outage covers ``t_s``."""
        return any(o.covers(t_s) for o in self._outages)

    def _release(self, t_s: float) -> list[bytes]:
        out = self._impairment.release(t_s)
        if out and self._outages and self.in_outage(t_s):
            self._outage_dropped += len(out)
            return []
        return out

    def _submit(self, t_s: float, datagram: bytes) -> None:
        if self._outages and self.in_outage(t_s):
            self._impairment.discard(t_s)
            self._outage_dropped += 1
        else:
            self._impairment.submit(t_s, datagram)

    def __call__(self, datagram: bytes) -> list[bytes]:
        """Filter one datagram; returns what is to be sent/processed now, in order."""
        t_s = self._now_s()
        out = self._release(t_s)
        segments = partition_control(datagram)
        for is_control, segment in segments:
            if is_control:
                out.extend(self._release(t_s))
                self._bypassed += 1
                out.append(segment)
            else:
                self._submit(t_s, segment)
        out.extend(self._release(t_s))
        return out

    def poll(self) -> list[bytes]:
        """Datagrams that have fallen due since the last call."""
        return self._release(self._now_s())

    def stats(self) -> ImpairmentStats:
        """Counters, including lockstep frames that bypassed the model and outage losses."""
        return self._impairment.stats(bypassed=self._bypassed, outage_dropped=self._outage_dropped)


def make_link_filters(
    uplink: ImpairmentConfig,
    downlink: ImpairmentConfig,
    *,
    seed: int,
    sysid: int,
    now_s: Callable[[], float],
    outages: Sequence[Outage] = (),
) -> tuple[ImpairmentFilter, ImpairmentFilter]:
    """The ``(tx_filter, rx_filter)`` pair for the manager's link to vehicle ``sysid``.

    ``tx_filter`` impairs manager -> vehicle (uplink), ``rx_filter`` vehicle ->
    manager (downlink); their random streams are independent and fixed by
    ``(seed, sysid, direction)``. The ``outages`` of this ``sysid`` apply to both.
    """
    mine = tuple(o for o in outages if o.sysid == sysid)
    tx = ImpairmentFilter(
        LinkImpairment(uplink, seed, stream_id_for(sysid, "uplink")),
        now_s,
        mine,
    )
    rx = ImpairmentFilter(
        LinkImpairment(downlink, seed, stream_id_for(sysid, "downlink")),
        now_s,
        mine,
    )
    return tx, rx


FilterPair = tuple[ImpairmentFilter, ImpairmentFilter]


def make_filter_factory(
    uplink: ImpairmentConfig,
    downlink: ImpairmentConfig | None = None,
    *,
    seed: int,
    outages: Sequence[Outage] = (),
) -> Callable[[int, Callable[[], float]], FilterPair]:
    """A ``(sysid, now_s) -> (tx_filter, rx_filter)`` factory for the manager.

    Matches ``mavform.running.manager.FilterFactory``: every vehicle link gets its own
    pair, both directions impaired (``downlink`` defaults to ``uplink``), and
    each vehicle's :class:`Outage` windows apply to its own pair.
    """
    down = uplink if downlink is None else downlink
    windows = tuple(outages)

    def factory(sysid: int, now_s: Callable[[], float]) -> FilterPair:
        return make_link_filters(uplink, down, seed=seed, sysid=sysid, now_s=now_s, outages=windows)

    return factory
