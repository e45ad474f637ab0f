"""The codec's plain paths agree with pymavlink: decode (unsigned MAVLink 2, no arrays or
chars) gives pymavlink's message, and ``encode_fields`` gives ``encode``'s bytes.

For every message of the common dialect it takes, random field values
(integers over their whole range, floats with NaN, infinities and float32
extremes), random identities and sequence numbers: the same type, values and
the attributes pymavlink sets; a flipped byte is a bad CRC on both paths.
"""

from __future__ import annotations

import math
import random
import struct
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mavlayer import codec as codec_module
from mavlayer.codec import MavlinkCodec

INT_RANGES = {
    "uint8_t": (0, 2**8 - 1),
    "int8_t": (-(2**7), 2**7 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
}
FLOATS = (0.0, -0.0, math.nan, math.inf, -math.inf, 3.4028234e38, -1.5, 1e-45)

PLAIN_IDS = sorted(
    msg_id for msg_id in mavlink2.mavlink_map if codec_module._PlainDecode.of(msg_id) is not None
)


def _value(rng: random.Random, ftype: str) -> Any:
    if ftype in ("float", "double"):
        if rng.random() < 0.3:
            return rng.choice(FLOATS)
        value = rng.uniform(-1e6, 1e6)
        return struct.unpack("<f", struct.pack("<f", value))[0] if ftype == "float" else value
    lo, hi = INT_RANGES[ftype]
    if rng.random() < 0.3:
        return rng.choice((lo, hi, 0))
    return rng.randint(lo, hi)


def _same_value(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return struct.pack("<d", a) == struct.pack("<d", b)
    return type(a) is type(b) and a == b


def _assert_same(fast: Any, slow: Any) -> None:
    assert type(fast) is type(slow)
    for name in slow.fieldnames:
        assert _same_value(getattr(fast, name), getattr(slow, name)), name
    assert fast._signed is slow._signed is False
    assert fast._msgbuf == slow._msgbuf
    assert fast._payload == slow._payload
    assert fast._crc == slow._crc
    for attr in ("msgId", "incompat_flags", "compat_flags", "mlen", "seq"):
        assert getattr(fast._header, attr) == getattr(slow._header, attr), attr
    assert fast.get_srcSystem() == slow.get_srcSystem()
    assert fast.get_srcComponent() == slow.get_srcComponent()
    assert fast.get_type() == slow.get_type()


def test_many_messages_take_the_plain_path() -> None:
    """The hot ones among them; arrays and chars do not."""
    for msg_id in (
        mavlink2.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
        mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME,
        mavlink2.MAVLINK_MSG_ID_HEARTBEAT,
        mavlink2.MAVLINK_MSG_ID_COMMAND_LONG,
    ):
        assert msg_id in PLAIN_IDS
    assert mavlink2.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET not in PLAIN_IDS  # q[4]
    assert mavlink2.MAVLINK_MSG_ID_PARAM_SET not in PLAIN_IDS  # char param_id
    assert len(PLAIN_IDS) > 100


@pytest.mark.parametrize("seed", range(4))
def test_plain_decode_gives_pymavlink_s_message(seed: int) -> None:
    rng = random.Random(seed)
    rx = MavlinkCodec(1, 1)
    reference = mavlink2.MAVLink(None)
    decoded = 0
    for msg_id in PLAIN_IDS:
        cls = mavlink2.mavlink_map[msg_id]
        tx = MavlinkCodec(rng.randint(1, 255), rng.randint(0, 255))
        tx.mav.seq = rng.randint(0, 255)
        values = [_value(rng, ftype) for ftype in cls.fieldtypes]
        frame = tx.encode(cls(*values))
        slow = reference.decode(bytearray(frame))
        (fast,) = rx.decode(frame)
        _assert_same(fast, slow)
        decoded += 1
        flipped = bytearray(frame)
        flipped[rng.randrange(10, len(frame))] ^= 1 << rng.randrange(8)
        before = rx.stats.bad_crc
        assert rx.decode(bytes(flipped)) == []
        assert rx.stats.bad_crc == before + 1
    assert rx.stats.messages == decoded


def test_several_frames_and_a_signing_receiver() -> None:
    """Frames decode in order; with signing on, unsigned frames are refused as before."""
    tx = MavlinkCodec(9, 1)
    frames = [tx.encode(mavlink2.MAVLink_system_time_message(0, t)) for t in (50, 100, 150)]
    rx = MavlinkCodec(1, 1)
    assert [m.time_boot_ms for m in rx.decode(b"".join(frames))] == [50, 100, 150]
    assert [m.get_seq() for m in rx.decode(b"".join(frames))] == [0, 1, 2]
    signed = MavlinkCodec(1, 1)
    signed.setup_signing(bytes(range(32)))
    assert signed.decode(frames[0]) == []
    assert signed.stats.unsigned_rejected == 1


def _char_value(rng: random.Random, length: int) -> bytes:
    size = rng.randint(0, max(length, 1))
    return bytes(rng.choice(b"ABCXYZ_019") for _ in range(size))


ENCODABLE = []
for _msg_id, _cls in sorted(mavlink2.mavlink_map.items()):
    try:
        codec_module.FastLayout.of(_cls)
    except codec_module.CodecError:
        continue
    ENCODABLE.append(_cls)


@pytest.mark.parametrize("signing", [False, True])
@pytest.mark.parametrize("seed", range(3))
def test_encode_fields_is_pymavlink_s_encode_for_every_packable_message(
    seed: int, signing: bool
) -> None:
    """Random values (trailing zeros trimmed or not), sequence numbers wrapping past 255,
    random identities; with signing on both sign with the same timestamps."""
    rng = random.Random(seed)
    sysid, compid = rng.randint(1, 255), rng.randint(0, 255)
    clock = iter(range(10**6, 10**7, 7))
    fast = MavlinkCodec(sysid, compid, timestamp_fn=lambda: next(clock))
    clock_b = iter(range(10**6, 10**7, 7))
    slow = MavlinkCodec(sysid, compid, timestamp_fn=lambda: next(clock_b))
    if signing:
        fast.setup_signing(bytes(range(32)), link_id=3)
        slow.setup_signing(bytes(range(32)), link_id=3)
    start = rng.randint(0, 255)
    fast.mav.seq = slow.mav.seq = start
    assert len(ENCODABLE) > 100
    for _ in range(3):
        for cls in ENCODABLE:
            lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
            values = [
                _char_value(rng, lengths[name])
                if ftype == "char"
                else (0 if rng.random() < 0.3 else _value(rng, ftype))
                for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True)
            ]
            assert fast.encode_fields(cls, values) == slow.encode(cls(*values)), cls.msgname
    assert fast.mav.seq == slow.mav.seq == (start + 3 * len(ENCODABLE)) % 256
