"""The deterministic stream of hostile datagrams for one target.

Inputs come from ``numpy.random.default_rng([seed, stream])``: random bytes,
bytes behind a MAVLink magic, valid MAVLink 2 frames of any common-dialect
message with hostile field values, targeted frames (:mod:`tools.fuzz.templates`),
sysid 0, unknown msgids, truncated and oversized frames, bad CRCs, bit flips,
several frames in one datagram, and signed / unsigned / wrongly signed /
replayed mixes. The same seed, stream and profile give the same datagrams.
"""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from tools.fuzz.frames import FUZZ_KEY, WRONG_KEY, frame_v2
from tools.fuzz.templates import TEMPLATES, Profile
from tools.fuzz.values import Values


class Generator:
    """Deterministic stream of hostile datagrams for one target."""

    CATEGORIES = (
        ("random_bytes", 0.06),
        ("magic_junk", 0.05),
        ("generic_valid", 0.16),
        ("targeted", 0.38),
        ("truncated", 0.07),
        ("oversized", 0.06),
        ("bad_crc", 0.06),
        ("bit_flip", 0.05),
        ("unknown_msgid", 0.03),
        ("multi_frame", 0.04),
        ("replay", 0.04),
    )

    def __init__(self, seed: int, stream: int, profile: Profile, base_timestamp: int) -> None:
        self.rng = np.random.default_rng([seed, stream])
        self.v = Values(self.rng)
        self.profile = profile
        self._seq = 0
        self._timestamp = base_timestamp
        self._signed_history: list[bytes] = []
        names = [c for c, _ in self.CATEGORIES]
        weights = np.array([w for _, w in self.CATEGORIES])
        self._names = names
        self._cum = np.cumsum(weights / weights.sum())
        self._msg_classes = sorted(mavlink2.mavlink_map.items())
        self._templates = {name: TEMPLATES[name] for name in profile.templates}
        self._template_names = tuple(self._templates)

    def next(self) -> tuple[str, bytes]:
        """(category, datagram)."""
        if self.profile.clock_jumps:
            return "clock_jump", self._targeted()
        category = self._names[int(np.searchsorted(self._cum, self.rng.random(), side="right"))]
        return category, getattr(self, "_" + category)()

    # identity and signing of one frame
    def _identity(self) -> tuple[int, int]:
        p = self.profile
        if self.v.chance(0.8):
            return p.src_sysid, p.src_compid
        return self.v.pick((0, 1, 2, 254, 255, int(self.rng.integers(256)))), int(
            self.rng.integers(256)
        )

    def _frame(self, msgid: int, payload: bytes, crc_extra: int | None) -> bytes:
        sysid, compid = self._identity()
        self._seq += 1
        r = self.rng.random()
        key: bytes | None = None
        link_id = 0
        ts = 0
        if r < 0.45:  # correctly signed, fresh timestamp
            key = FUZZ_KEY
            self._timestamp += int(self.rng.integers(1, 2000))
            ts = self._timestamp
        elif r < 0.55:
            key = WRONG_KEY
            ts = self._timestamp + 1
        elif r < 0.6:  # right key, stale or absurd timestamp
            key = FUZZ_KEY
            ts = int(self.v.pick((0, 1, self._timestamp - 10**8, 2**48 - 1)))
            ts = max(ts, 0)
        elif r < 0.63:  # signed flag but no signature / unknown incompat flags
            frame = frame_v2(
                msgid,
                payload,
                sysid=sysid,
                compid=compid,
                seq=self._seq,
                crc_extra=crc_extra,
                incompat=int(self.v.pick((1, 2, 0xFE, 0xFF))),
            )
            return frame
        if key is not None:
            link_id = int(self.v.pick((0, 0, 0, 1, 255)))
        frame = frame_v2(
            msgid,
            payload,
            sysid=sysid,
            compid=compid,
            seq=self._seq,
            crc_extra=crc_extra,
            key=key,
            link_id=link_id,
            timestamp=ts,
            truncate=self.v.chance(0.9),
        )
        if key is FUZZ_KEY and len(self._signed_history) < 64:
            self._signed_history.append(frame)
        elif key is FUZZ_KEY:
            self._signed_history[int(self.rng.integers(64))] = frame
        return frame

    def _message_frame(self, msg: mavlink2.MAVLink_message) -> bytes:
        payload = msg.unpacker.pack(*ordered_values(msg))
        return self._frame(msg.id, payload, msg.crc_extra)

    def _valid(self) -> bytes:
        if self._template_names and self.v.chance(0.7):
            return self._targeted()
        return self._generic_valid()

    # categories
    def _random_bytes(self) -> bytes:
        return self.v.raw(int(self.v.pick((0, 1, 2, 8, 11, 12, 20, 64, 280))))

    def _magic_junk(self) -> bytes:
        magic = bytes([self.v.pick((0xFD, 0xFE))])
        return magic + self.v.raw(int(self.rng.integers(0, 300)))

    def _generic_valid(self) -> bytes:
        msgid, cls = self._msg_classes[int(self.rng.integers(len(self._msg_classes)))]
        payload = self.v.struct_payload(cls.unpacker.format)
        return self._frame(msgid, payload, cls.crc_extra)

    def _targeted(self) -> bytes:
        if not self._template_names:
            return self._generic_valid()
        build = self._templates[self.v.pick(self._template_names)]
        return self._message_frame(build(self.v, self.profile))

    def _truncated(self) -> bytes:
        frame = self._valid()
        return frame[: int(self.rng.integers(0, len(frame)))]

    def _oversized(self) -> bytes:
        frame = self._valid()
        r = self.rng.random()
        if r < 0.3:
            return frame + self.v.raw(int(self.rng.integers(1, 64)))
        if r < 0.6:  # length byte claims more than is there
            return (
                frame[:1] + bytes([min(255, frame[1] + int(self.rng.integers(1, 200)))]) + frame[2:]
            )
        if r < 0.8:  # a full-length payload with a valid CRC for a real message
            msgid, cls = self._msg_classes[int(self.rng.integers(len(self._msg_classes)))]
            return self._frame(msgid, self.v.raw(255), cls.crc_extra)
        return frame * int(self.rng.integers(20, 200))  # a big datagram

    def _bad_crc(self) -> bytes:
        frame = bytearray(self._valid())
        signed = frame[2] & 1
        pos = len(frame) - (15 if signed else 2) + int(self.rng.integers(2))
        if 0 <= pos < len(frame):
            frame[pos] ^= int(self.rng.integers(1, 256))
        return bytes(frame)

    def _bit_flip(self) -> bytes:
        frame = bytearray(self._valid())
        for _ in range(int(self.rng.integers(1, 4))):
            pos = int(self.rng.integers(len(frame)))
            frame[pos] ^= 1 << int(self.rng.integers(8))
        return bytes(frame)

    def _unknown_msgid(self) -> bytes:
        msgid = int(self.v.pick((2**24 - 1, 9999, 60000, int(self.rng.integers(2**24)))))
        while msgid in mavlink2.mavlink_map:
            msgid = int(self.rng.integers(2**24))
        return self._frame(
            msgid, self.v.raw(int(self.rng.integers(1, 255))), int(self.rng.integers(256))
        )

    def _multi_frame(self) -> bytes:
        return b"".join(self._valid() for _ in range(int(self.rng.integers(2, 6))))

    def _replay(self) -> bytes:
        if not self._signed_history:
            return self._valid()
        return bytes(self.v.pick(self._signed_history))


def ordered_values(msg: mavlink2.MAVLink_message) -> list[object]:
    """Field values in wire order with arrays flattened (what ``unpacker.pack`` takes)."""
    out: list[object] = []
    for name, length in zip(msg.ordered_fieldnames, msg.array_lengths, strict=True):
        value = getattr(msg, name)
        if length and not isinstance(value, bytes | str):
            out.extend(value)
        elif isinstance(value, str):
            out.append(value.encode("latin-1", "replace"))
        else:
            out.append(value)
    return out
