"""MAVLink 2 encode/decode with optional signing: pymavlink used as a codec only.

One :class:`MavlinkCodec` per local MAVLink identity (sysid, compid). It packs
messages into bytes and parses whole datagrams into messages; it owns no
socket. The protocol version is MAVLink 2, fixed by importing the v20 common
dialect directly (never through ``MAVLINK20`` environment variables or
``mavutil``'s import-time globals). Signing timestamps come from a clock
function passed in, so that lockstep runs are deterministic.

Bad input is counted, never raised: garbage prefixes, bad CRCs, truncated
frames and rejected signatures each have a counter in :class:`CodecStats`.

Hot telemetry can skip pymavlink's message objects both ways.
:meth:`MavlinkCodec.encode_fields` packs a message class's fields straight
into a MAVLink 2 frame with a cached ``struct`` layout (byte-identical to
pymavlink's ``pack``, about ten times cheaper); with signing on it falls back
to pymavlink, which signs. :class:`FieldDecoder` is the receive side: it
checks each unsigned MAVLink 2 frame's CRC and unpacks only the fields its
reader asked for, and hands everything else (signed frames, MAVLink 1,
garbage, unknown ids) to pymavlink's checked parser, so that both paths give
the reader the same values and the codec's counters stay the same.
"""

from __future__ import annotations

import functools
import hashlib
import hmac
import logging
import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from operator import attrgetter, itemgetter
from typing import Any, TypeAlias

from pymavlink.dialects.v20 import common as mavlink2

from mavlayer.clock import SYSTEM_CLOCK, HostClock
from mavlayer.errors import MavformError

logger = logging.getLogger(__name__)

MAVLinkMessage: TypeAlias = Any
"""A pymavlink message (``mavlink2.MAVLink_message``): pymavlink ships no type hints."""

SIGNING_EPOCH_UNIX_S = 1_420_070_400.0
"""MAVLink signing timestamps count 10 us units since 2015-01-01 00:00 UTC."""

AllowUnsignedCallback = Callable[[int], bool]
"""Decides from a message id whether an unsigned message may pass."""


class CodecError(MavformError):
    """A codec was misused (bad key, bad identity); never raised for bad input."""


MAVLINK2_STX = 0xFD
"""MAVLink 2 start-of-frame marker."""


def _crc16_slow(data: bytes | bytearray) -> int:
    return int(mavlink2.x25crc(data).crc)


_crc16_mcrf4xx: Callable[[bytes | bytearray], int] = (
    _crc16_slow if mavlink2.mcrf4xx is None else mavlink2.mcrf4xx
)
"""X.25 / MCRF4XX CRC from 0xFFFF: pymavlink's, through fastcrc (its dependency) when present."""


@dataclass(frozen=True)
class FastLayout:
    """How one message class is packed: id, CRC extra, wire struct, field order."""

    msg_id: int
    crc_extra: bytes
    """The one CRC-extra byte appended to the checksummed data."""
    packer: struct.Struct
    order: tuple[int, ...]
    """Wire position k takes constructor field ``order[k]`` (MAVLink sorts by size)."""
    n_fields: int

    @classmethod
    def of(cls, msg_class: type[Any]) -> FastLayout:
        """The layout of a pymavlink message class; CodecError if it has numeric arrays."""
        names = list(msg_class.fieldnames)
        types = dict(zip(names, msg_class.fieldtypes, strict=True))
        wire = msg_class.ordered_fieldnames
        for name, length in zip(wire, msg_class.array_lengths, strict=True):
            if length and types[name] != "char":
                raise CodecError(f"{msg_class.msgname}: numeric array fields are not supported")
        order = tuple(names.index(name) for name in wire)
        return cls(
            int(msg_class.id),
            bytes([msg_class.crc_extra]),
            msg_class.unpacker,
            order,
            len(names),
        )

    @property
    def pack(self) -> Callable[..., bytes]:
        """The wire struct's ``pack``."""
        return self.packer.pack

    @functools.cached_property
    def wire(self) -> Callable[[Sequence[Any]], tuple[Any, ...]]:
        """Constructor-order values -> wire order (a C-level ``itemgetter``)."""
        return _tuple_getter(itemgetter(*self.order), len(self.order))

    @functools.cached_property
    def msg_id_bytes(self) -> bytes:
        """The header's 24-bit message id, little-endian."""
        return self.msg_id.to_bytes(3, "little")


@dataclass(frozen=True)
class _PlainDecode:
    """How a message without arrays or chars is unpacked: pymavlink's ``decode`` for it."""

    msg_class: type[Any]
    crc_extra: bytes
    size: int
    """Full payload size; MAVLink 2 trims trailing zeros, so shorter payloads are padded."""
    unpack: Callable[[Any], tuple[Any, ...]]
    order: Callable[[tuple[Any, ...]], tuple[Any, ...]]
    """Wire-order values -> constructor order (the class's ``orders``)."""

    @classmethod
    def of(cls, msg_id: int) -> _PlainDecode | None:
        """The layout of ``msg_id``; None outside the dialect or with array or char fields."""
        msg_class = mavlink2.mavlink_map.get(msg_id)
        if msg_class is None or "char" in msg_class.fieldtypes:
            return None
        if any(length != 1 for length in msg_class.lengths) or len(msg_class.orders) < 2:
            return None
        return cls(
            msg_class,
            bytes([msg_class.crc_extra]),
            msg_class.unpacker.size,
            msg_class.unpacker.unpack,
            itemgetter(*msg_class.orders),
        )


_UNSEEN = _PlainDecode(object, b"", 0, tuple, tuple)
"""Marks a message id not looked up yet in :data:`_PLAIN_DECODE`."""
_PLAIN_DECODE: dict[int, _PlainDecode | None] = {}
"""Message id -> its plain layout (None: pymavlink's decode), filled on first sight."""


def _plain_layout(msg_id: int) -> _PlainDecode | None:
    """``msg_id``'s plain layout from :data:`_PLAIN_DECODE`, looked up on first sight."""
    layout = _PLAIN_DECODE.get(msg_id, _UNSEEN)
    if layout is _UNSEEN:
        layout = _PLAIN_DECODE[msg_id] = _PlainDecode.of(msg_id)
    return layout


def _checked_payload(
    data: bytes | bytearray, crc_extra: bytes, size: int, start: int = 0
) -> bytes | bytearray | None:
    """The payload of the unsigned MAVLink 2 frame at ``start`` of ``data``, at the
    message's wire ``size``; None: bad CRC.

    MAVLink 2 trims trailing zeros, so a short payload is padded with zeros and a
    longer one (fields of a newer dialect) cut, as pymavlink does. The frame's
    length is already checked (:func:`split_frames`, :func:`_plain_frame_ends`).
    """
    end = start + 10 + data[start + 1]
    if _crc16_mcrf4xx(data[start + 1 : end] + crc_extra) != data[end] | data[end + 1] << 8:
        return None
    payload = data[start + 10 : end]
    missing = size - len(payload)
    if missing > 0:
        payload += bytes(missing)
    elif missing < 0:
        payload = payload[:size]
    return payload


def _decode_plain(frame: bytearray, msg_id: int, layout: _PlainDecode) -> MAVLinkMessage | None:
    """An unsigned MAVLink 2 frame as pymavlink's ``MAVLink.decode`` returns it; None: bad CRC.

    The same CRC (with the CRC extra), zero padding of a trimmed payload, cut
    of a longer one, field order, and the attributes pymavlink sets on the
    message (``_signed``, ``_msgbuf``, ``_payload`` as pymavlink slices it,
    ``_crc``, ``_header``). The frame's length is already checked
    (:func:`split_frames`).
    """
    payload = _checked_payload(frame, layout.crc_extra, layout.size)
    if payload is None:
        return None
    end = 10 + frame[1]
    crc = frame[end] | frame[end + 1] << 8
    msg = layout.msg_class(*layout.order(layout.unpack(payload)))
    msg._signed = False
    msg._msgbuf = frame
    msg._payload = frame[6:end]
    msg._crc = crc
    msg._header = mavlink2.MAVLink_header(
        msg_id, 0, frame[3], frame[1], frame[4], frame[5], frame[6]
    )
    return msg


def signing_timestamp_from_unix(unix_s: Callable[[], float]) -> Callable[[], int]:
    """A signing timestamp function (10 us since 2015) from a Unix-time clock (real time)."""

    def timestamp() -> int:
        return int((unix_s() - SIGNING_EPOCH_UNIX_S) * 100_000)

    return timestamp


def signing_timestamp_from_seconds(clock_s: Callable[[], float]) -> Callable[[], int]:
    """A signing timestamp function from a simulation clock in seconds (lockstep)."""

    def timestamp() -> int:
        return round(clock_s() * 100_000)

    return timestamp


@dataclass
class CodecStats:
    """Counters of what a codec received; mutable, read by tests and SYS_STATUS."""

    datagrams: int = 0
    """Datagrams (or byte chunks) handed to :meth:`MavlinkCodec.decode`."""
    messages: int = 0
    """Valid messages decoded."""
    bad_data: int = 0
    """Garbage bytes, bad prefixes, truncated or malformed frames."""
    bad_crc: int = 0
    """Frames whose checksum did not match."""
    signature_rejected: int = 0
    """Frames refused by signing (the sum of the three kinds below)."""
    unsigned_rejected: int = 0
    """Unsigned frames refused while signing is on (HEARTBEAT may be let through)."""
    bad_signature: int = 0
    """Signed frames whose signature does not match our key."""
    replayed: int = 0
    """Correctly signed frames whose timestamp is not newer than the last of their stream."""
    unknown: int = 0
    """Well-formed frames of message ids outside the common dialect."""
    parser_errors: int = 0
    """Exceptions escaping pymavlink's parser (caught; the parser is reset)."""

    @property
    def rejected(self) -> int:
        """Every frame or chunk that did not yield a usable message."""
        refused = self.bad_data + self.bad_crc + self.signature_rejected
        return refused + self.unknown + self.parser_errors


class _CheckedMAVLink(mavlink2.MAVLink):
    """pymavlink's MAVLink with the signature checked before the replay window moves.

    Upstream records a frame's timestamp before comparing its hash, so one forged
    frame with a far-future timestamp would lock out the genuine stream.
    ``last_refusal`` tells why the last check failed ("bad_signature" or
    "replayed"), so that the codec counts the kinds apart.
    """

    last_refusal = ""

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        """Accept a signed frame only if its hash matches and its timestamp is fresh."""
        key = self.signing.secret_key
        self.last_refusal = "bad_signature"
        if key is None:
            return False
        digest = hashlib.sha256(bytes(key) + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(digest, bytes(msgbuf[-6:])):
            return False
        self.last_refusal = "replayed"
        link_id = msgbuf[-13]
        tlow, thigh = self.mav_sign_unpacker.unpack(msgbuf[-12:-6])
        timestamp = tlow + (thigh << 32)
        stream_key = (link_id, srcSystem, srcComponent)
        last = self.signing.stream_timestamps.get(stream_key)
        if last is not None and timestamp <= last:
            return False
        if last is None and timestamp + 6_000_000 < self.signing.timestamp:
            return False  # a new stream more than a minute behind us: a replay
        self.last_refusal = ""
        self.signing.stream_timestamps[stream_key] = timestamp
        self.signing.timestamp = max(self.signing.timestamp, timestamp)
        return True


class _NullFile:
    """A write sink for pymavlink's ``file`` argument: we never let it send."""

    def write(self, data: bytes) -> None:  # pragma: no cover - never called
        """Discard."""


class MavlinkCodec:
    """MAVLink 2 codec for one (sysid, compid): bytes <-> pymavlink messages.

    ``timestamp_fn`` gives the signing timestamp (10 us units) for outgoing
    signed frames; the default follows ``clock``'s Unix time
    (:func:`signing_timestamp_from_unix`; the host's unless a test passes its
    own), lockstep passes :func:`signing_timestamp_from_seconds` of its
    simulation clock.
    """

    def __init__(
        self,
        sysid: int,
        compid: int,
        *,
        timestamp_fn: Callable[[], int] | None = None,
        clock: HostClock = SYSTEM_CLOCK,
    ) -> None:
        if not (0 <= sysid <= 255 and 0 <= compid <= 255):
            raise CodecError(f"sysid/compid out of range: {sysid}/{compid}")
        self._mav = _CheckedMAVLink(_NullFile(), srcSystem=sysid, srcComponent=compid)
        self._mav.robust_parsing = True
        self._timestamp_fn = timestamp_fn or signing_timestamp_from_unix(clock.unix_s)
        self._layouts: dict[type[Any], FastLayout] = {}
        self.stats = CodecStats()

    @property
    def sysid(self) -> int:
        """Our MAVLink system id."""
        return int(self._mav.srcSystem)

    @property
    def compid(self) -> int:
        """Our MAVLink component id."""
        return int(self._mav.srcComponent)

    @property
    def mav(self) -> mavlink2.MAVLink:
        """The underlying pymavlink object, for its ``*_encode`` message builders."""
        return self._mav

    @property
    def signing_enabled(self) -> bool:
        """Whether a signing key is set (incoming frames are then checked)."""
        return self._mav.signing.secret_key is not None

    def setup_signing(
        self,
        key32: bytes,
        *,
        sign_outgoing: bool = True,
        allow_unsigned_callback: AllowUnsignedCallback | None = None,
        link_id: int = 0,
    ) -> None:
        """Turn on MAVLink 2 signing with a 32-byte secret.

        ``allow_unsigned_callback(msgid)`` may let some unsigned messages pass
        (e.g. HEARTBEAT); without it every unsigned frame is rejected.
        """
        if len(key32) != 32:
            raise CodecError("signing key must be 32 bytes")
        if not 0 <= link_id <= 255:
            raise CodecError(f"link id out of range: {link_id}")
        signing = self._mav.signing
        signing.secret_key = bytes(key32)
        signing.sign_outgoing = sign_outgoing
        signing.link_id = link_id
        signing.timestamp = max(int(signing.timestamp), self._timestamp_fn())
        if allow_unsigned_callback is None:
            signing.allow_unsigned_callback = _refuse_unsigned
        else:
            callback = allow_unsigned_callback

            def allow(_mav: object, msgid: int) -> bool:
                return bool(callback(msgid))

            signing.allow_unsigned_callback = allow

    def encode(self, msg: MAVLinkMessage) -> bytes:
        """Pack one message with our identity and the next sequence number."""
        signing = self._mav.signing
        if signing.sign_outgoing:
            # Timestamps must strictly increase per stream; pymavlink adds one per frame.
            signing.timestamp = max(int(signing.timestamp), self._timestamp_fn())
        data = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        return bytes(data)

    def encode_fields(self, msg_class: type[Any], fields: Sequence[Any]) -> bytes:
        """Pack ``msg_class(*fields)`` without building the message object.

        ``fields`` are in the class's constructor order, every field given
        (char arrays as bytes). The frame is exactly what :meth:`encode` would
        produce; with outgoing signing on this *is* :meth:`encode`.
        """
        mav = self._mav
        if mav.signing.sign_outgoing:
            return self.encode(msg_class(*fields))
        layout = self._layouts.get(msg_class)
        if layout is None:
            layout = self._layouts[msg_class] = FastLayout.of(msg_class)
        if len(fields) != layout.n_fields:
            raise CodecError(f"{msg_class.msgname}: {layout.n_fields} fields expected")
        payload = layout.pack(*layout.wire(fields)).rstrip(b"\0") or b"\0"
        seq = mav.seq
        # The MAVLink 2 header: STX, length, no incompat/compat flags, seq, sysid, compid, id.
        body = (
            bytes((MAVLINK2_STX, len(payload), 0, 0, seq, mav.srcSystem, mav.srcComponent))
            + layout.msg_id_bytes
            + payload
        )
        crc = _crc16_mcrf4xx(body[1:] + layout.crc_extra)
        mav.seq = (seq + 1) % 256
        return body + crc.to_bytes(2, "little")

    def decode(self, data: bytes) -> list[MAVLinkMessage]:
        """Parse one datagram into its valid messages; count everything else.

        Each datagram is parsed on its own: a partial frame at its end is
        dropped (and counted), never glued to the next datagram.
        """
        self.stats.datagrams += 1
        return self._parse(data)

    def _parse(self, data: bytes) -> list[MAVLinkMessage]:
        """:meth:`decode` without counting a datagram (a part of one already counted)."""
        frames = split_frames(data)
        if frames is not None:
            return self._decode_frames(frames)
        self._reset_parser()
        out: list[MAVLinkMessage] = []
        try:
            msgs = self._mav.parse_buffer(data) or []
        except Exception as exc:  # pymavlink may raise on hostile input
            logger.debug("parser error: %s", exc)
            self.stats.parser_errors += 1
            self._reset_parser()
            return out
        for msg in msgs:
            self._classify(msg, out)
        if self._mav.buf_len() > 0:
            self.stats.bad_data += 1
        self._reset_parser()
        return out

    def _decode_frames(self, frames: list[bytearray]) -> list[MAVLinkMessage]:
        """Decode well-delimited frames one by one (pymavlink's ``decode``: CRC, signature).

        An unsigned MAVLink 2 frame of a message without arrays or chars, while
        signing is off, takes :func:`_decode_plain` (the same checks and the
        same message object, without pymavlink's general path).
        """
        out: list[MAVLinkMessage] = []
        decode = self._mav.decode
        stats = self.stats
        plain = self._mav.signing.secret_key is None
        for frame in frames:
            if frame[0] == MAVLINK2_STX and frame[2] & ~mavlink2.MAVLINK_IFLAG_SIGNED:
                stats.bad_data += 1  # incompatible flags we cannot honour
                continue
            if plain and frame[0] == MAVLINK2_STX and not frame[2]:
                msg_id = frame[7] | frame[8] << 8 | frame[9] << 16
                layout = _plain_layout(msg_id)
                if layout is not None:
                    msg = _decode_plain(frame, msg_id, layout)
                    if msg is None:
                        stats.bad_crc += 1
                    else:
                        stats.messages += 1
                        out.append(msg)
                    continue
            try:
                msg = decode(frame)
            except mavlink2.MAVError as exc:
                reason = str(exc)
                if "signature" in reason:
                    self._count_refusal(frame)
                elif "CRC" in reason:
                    stats.bad_crc += 1
                else:
                    stats.bad_data += 1
                continue
            except Exception as exc:  # pymavlink may raise on hostile input
                logger.debug("parser error: %s", exc)
                stats.parser_errors += 1
                continue
            self._classify(msg, out)
        return out

    def message_of(self, frame: bytes | bytearray) -> MAVLinkMessage | None:
        """The message object of one frame a :class:`FieldDecoder` of this codec already
        checked and counted (with signing off); nothing is counted again. None: the frame
        does not decode (it cannot, after the decoder's checks, but never raises).

        For a reader that takes most messages as fields and a few, rarely, as objects.
        """
        buf = bytearray(frame)
        if buf[0] == MAVLINK2_STX and not buf[2] and self._mav.signing.secret_key is None:
            msg_id = buf[7] | buf[8] << 8 | buf[9] << 16
            layout = _plain_layout(msg_id)
            if layout is not None:
                return _decode_plain(buf, msg_id, layout)
        try:
            return self._mav.decode(buf)
        except Exception as exc:  # pymavlink may raise on hostile input
            logger.debug("parser error: %s", exc)
            return None

    def _classify(self, msg: MAVLinkMessage, out: list[MAVLinkMessage]) -> None:
        msg_type = msg.get_type()
        if msg_type == "BAD_DATA":
            reason = str(getattr(msg, "reason", ""))
            if "signature" in reason:
                self._count_refusal(bytes(getattr(msg, "data", b"")))
            elif "CRC" in reason:
                self.stats.bad_crc += 1
            else:
                self.stats.bad_data += 1
        elif msg_type.startswith("UNKNOWN_"):
            self.stats.unknown += 1
        else:
            self.stats.messages += 1
            out.append(msg)

    def _count_refusal(self, frame: bytes | bytearray) -> None:
        """Count a frame refused by signing by its kind: unsigned, bad signature, replay."""
        stats = self.stats
        stats.signature_rejected += 1
        signed = len(frame) > 2 and frame[0] == MAVLINK2_STX and frame[2] & 1
        if not signed:
            stats.unsigned_rejected += 1
        elif self._mav.last_refusal == "replayed":
            stats.replayed += 1
        else:
            stats.bad_signature += 1

    def _reset_parser(self) -> None:
        mav = self._mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
        mav.have_prefix_error = False


MAX_FRAMES_PER_DATAGRAM = 256
"""More frames than this in one datagram go through pymavlink's byte parser."""


MAVLINK1_STX = mavlink2.PROTOCOL_MARKER_V1
"""MAVLink 1 start marker (0xFE)."""
SIGNATURE_LEN = 13
"""Bytes a MAVLink 2 signature adds (incompat_flags bit 0)."""


def frame_length(data: bytes, offset: int) -> int | None:
    """Whole length of the frame whose start marker is at ``offset``, read from its header.

    MAVLink 2: 10-byte header + payload + 2 CRC (+ 13 signature bytes when
    ``incompat_flags & 1``); MAVLink 1: 6 + payload + 2. None when
    ``data[offset]`` is no start marker. The length may run past the end of
    ``data`` (a truncated frame): callers check; a header cut before its
    length bytes gives the shortest frame, which then runs past the end.
    """
    if offset >= len(data):
        return None
    magic = data[offset]
    if magic == MAVLINK2_STX:
        if len(data) - offset < 3:
            return 12
        return 12 + data[offset + 1] + (SIGNATURE_LEN if data[offset + 2] & 1 else 0)
    if magic == MAVLINK1_STX:
        if len(data) - offset < 2:
            return 8
        return 8 + data[offset + 1]
    return None


def split_frames(data: bytes) -> list[bytearray] | None:
    """Cut a datagram into MAVLink frames by their headers, or None if it is not clean.

    Clean means: frame after frame, each starting with a MAVLink 1 or 2
    marker, the last ending exactly at the datagram's end. Anything else
    (garbage, a truncated tail) returns None and takes pymavlink's robust
    byte-by-byte parser, which resynchronises and counts it. The checks of
    each frame (CRC, signature, payload) stay with pymavlink's ``decode``.
    """
    n = len(data)
    frames: list[bytearray] = []
    pos = 0
    while pos < n:
        if len(frames) >= MAX_FRAMES_PER_DATAGRAM:
            return None
        length = frame_length(data, pos)
        if length is None or pos + length > n:
            return None
        end = pos + length
        frames.append(bytearray(data[pos:end]))
        pos = end
    return frames if frames else None


def _plain_frame_ends(data: bytes) -> list[int] | None:
    """Where each frame of ``data`` ends, if it is only unsigned MAVLink 2 frames; else None.

    The common datagram (a vehicle's telemetry, a manager's setpoints): frame
    after frame with the MAVLink 2 marker and no incompatibility flags, the
    last ending exactly at the datagram's end, at most
    :data:`MAX_FRAMES_PER_DATAGRAM`. Anything else is left to
    :func:`split_frames`.
    """
    n = len(data)
    ends: list[int] = []
    pos = 0
    while pos < n:
        if n - pos < 12 or data[pos] != MAVLINK2_STX or data[pos + 2]:
            return None
        pos += 12 + data[pos + 1]
        ends.append(pos)
    if not ends or pos != n or len(ends) > MAX_FRAMES_PER_DATAGRAM:
        return None
    return ends


def _refuse_unsigned(_mav: object, _msgid: int) -> bool:
    return False


MessageHandler = Callable[[int, int, int, "tuple[Any, ...] | None", "bytes | bytearray"], None]
"""Called once per valid message: (msg id, source system, source component, the values of
the fields asked for (in the order asked; char arrays as ``str``) or None for a message
whose fields were not asked for, the whole frame as received)."""


@dataclass(frozen=True)
class _FieldSpec:
    """How the fast path checks and (for selected ids) unpacks one message id."""

    size: int
    """Full payload size; MAVLink 2 trims trailing zeros, so shorter payloads are padded."""
    crc_extra: bytes
    unpack: Callable[[Any], tuple[Any, ...]] | None
    """The message's wire ``struct`` unpack, or None: checked and counted, not decoded."""
    pick: Callable[[tuple[Any, ...]], tuple[Any, ...]] | None
    """Wire-order values -> the selected fields, in the order they were asked for."""
    texts: tuple[int, ...]
    """Positions (in the selected order) of char arrays, turned into ``str`` as pymavlink does."""

    def values(self, payload: bytes | bytearray) -> tuple[Any, ...] | None:
        """The selected fields of a checked payload of the full ``size``; None: not selected."""
        if self.unpack is None or self.pick is None:
            return None
        values = self.pick(self.unpack(payload))
        if self.texts:
            picked = list(values)
            for k in self.texts:
                picked[k] = _text_of(picked[k])
            values = tuple(picked)
        return values


def _tuple_getter(get: Callable[[Any], Any], n: int) -> Callable[[Any], tuple[Any, ...]]:
    """``get`` (an item/attr getter of ``n`` names) made to return a tuple even when n == 1."""
    if n > 1:
        return get

    def one(obj: Any) -> tuple[Any, ...]:
        return (get(obj),)

    return one


def _text_of(raw: bytes | bytearray) -> str:
    """A NUL-padded MAVLink char array as text, exactly as pymavlink decodes it."""
    return bytes(raw).split(b"\0", 1)[0].decode("ascii", "replace")


_UNSEEN_SPEC = _FieldSpec(0, b"", None, None, ())
"""Marks a message id a :class:`FieldDecoder` has not looked up yet."""


class FieldDecoder:
    """The receive fast path: CRC-check each frame, then unpack only the fields a reader uses.

    ``fields`` maps each message id the reader handles to the field names it
    reads. :meth:`decode` calls ``handler`` once per valid message of a
    datagram, in order. Unsigned MAVLink 2 frames of the common dialect are
    checked here as pymavlink checks them (CRC with the message's CRC extra,
    payloads trimmed of trailing zeros padded back, longer ones cut) without
    building message objects; anything else (signing on, MAVLink 1,
    incompatibility flags, unknown ids, garbage, a truncated tail) goes
    through :meth:`MavlinkCodec.decode`. Both paths give the same values and
    count into the same :class:`CodecStats`.
    """

    def __init__(self, codec: MavlinkCodec, fields: Mapping[int, Sequence[str]]) -> None:
        self._codec = codec
        self._fields = {int(msg_id): tuple(names) for msg_id, names in fields.items()}
        for msg_id, names in self._fields.items():
            if not names:
                raise CodecError(f"message {msg_id}: no fields selected")
        self._getters = {
            msg_id: _tuple_getter(attrgetter(*names), len(names))
            for msg_id, names in self._fields.items()
        }
        self._specs: dict[int, _FieldSpec | None] = {}

    @property
    def codec(self) -> MavlinkCodec:
        """The codec whose parser, identity and counters this decoder uses."""
        return self._codec

    def _spec(self, msg_id: int) -> _FieldSpec | None:
        """The fast-path spec of ``msg_id`` (cached); None for ids outside the dialect."""
        specs = self._specs
        if msg_id in specs:
            return specs[msg_id]
        cls = mavlink2.mavlink_map.get(msg_id)
        spec: _FieldSpec | None = None
        if cls is not None:
            extra = bytes([cls.crc_extra])
            names = self._fields.get(msg_id)
            if names is None:
                spec = _FieldSpec(cls.unpacker.size, extra, None, None, ())
            else:
                wire = list(cls.ordered_fieldnames)
                types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
                pick = _tuple_getter(itemgetter(*(wire.index(n) for n in names)), len(names))
                texts = tuple(k for k, n in enumerate(names) if types[n] == "char")
                spec = _FieldSpec(cls.unpacker.size, extra, cls.unpacker.unpack, pick, texts)
        specs[msg_id] = spec
        return spec

    def decode(self, datagram: bytes | bytearray, handler: MessageHandler) -> None:
        """Decode one datagram, calling ``handler`` for each valid message in it.

        ``handler`` must not raise: an exception would drop the rest of the
        datagram (readers count and swallow their own rejections).
        """
        codec = self._codec
        codec.stats.datagrams += 1
        data = bytes(datagram)
        if not codec.signing_enabled:
            ends = _plain_frame_ends(data)
            if ends is not None:
                self._decode_plain_frames(data, ends, handler)
                return
            frames = split_frames(data)
            if frames is not None:
                for frame in frames:
                    self._decode_frame(frame, handler)
                return
        # Signed frames, garbage or a truncated tail: pymavlink's checked parser.
        self._decode_checked(data, handler)

    def _decode_plain_frames(self, data: bytes, ends: list[int], handler: MessageHandler) -> None:
        """Every frame of a datagram of unsigned MAVLink 2 frames (:func:`_plain_frame_ends`).

        The same checks and values as :meth:`_decode_frame` frame by frame, in one
        loop over offsets into ``data`` (no frame copied but the one handed on).
        """
        stats = self._codec.stats
        specs = self._specs
        start = 0
        for end in ends:
            msg_id = data[start + 7] | data[start + 8] << 8 | data[start + 9] << 16
            spec = specs.get(msg_id, _UNSEEN_SPEC)
            if spec is _UNSEEN_SPEC:
                spec = self._spec(msg_id)
            if spec is None:
                self._decode_checked(data[start:end], handler)
                start = end
                continue
            payload = _checked_payload(data, spec.crc_extra, spec.size, start)
            if payload is None:
                stats.bad_crc += 1
            else:
                stats.messages += 1
                values = spec.values(payload)
                handler(msg_id, data[start + 5], data[start + 6], values, data[start:end])
            start = end

    def _decode_checked(self, data: bytes, handler: MessageHandler) -> None:
        """pymavlink's checked parser on ``data``, a datagram or a frame of one (counted by
        :meth:`decode`)."""
        getters = self._getters
        for msg in self._codec._parse(data):
            msg_id = msg.get_msgId()
            getter = getters.get(msg_id)
            values = getter(msg) if getter is not None else None
            handler(msg_id, msg.get_srcSystem(), msg.get_srcComponent(), values, msg.get_msgbuf())

    def _decode_frame(self, frame: bytearray, handler: MessageHandler) -> None:
        """One whole frame of a clean datagram: fast when it can, checked parser otherwise."""
        if frame[0] != MAVLINK2_STX or frame[2]:
            self._decode_checked(bytes(frame), handler)
            return
        msg_id = frame[7] | frame[8] << 8 | frame[9] << 16
        spec = self._spec(msg_id)
        if spec is None:
            self._decode_checked(bytes(frame), handler)
            return
        stats = self._codec.stats
        payload = _checked_payload(frame, spec.crc_extra, spec.size)
        if payload is None:
            stats.bad_crc += 1
            return
        stats.messages += 1
        handler(msg_id, frame[5], frame[6], spec.values(payload), frame)
