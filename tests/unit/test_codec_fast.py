"""Fast paths of the codec: field packing and frame splitting agree with pymavlink."""

from __future__ import annotations

import dataclasses
import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from mavlayer.codec import FieldDecoder, MavlinkCodec, split_frames
from sim_vehicle.endpoint import telemetry

KEY = bytes(range(32))
F32 = st.floats(allow_nan=False, allow_infinity=False, width=32)
I32 = st.integers(-(2**31), 2**31 - 1)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**32 - 1), st.lists(F32, min_size=6, max_size=6), I32, I32)
def test_encode_fields_is_byte_identical_to_pymavlink(t_ms, floats, lat, lon) -> None:  # type: ignore[no-untyped-def]
    slow, fast = MavlinkCodec(7, 1), MavlinkCodec(7, 1)
    cases = [
        (mavlink2.MAVLink_attitude_message, (t_ms, *floats)),
        (mavlink2.MAVLink_global_position_int_message, (t_ms, lat, lon, lat, lon, 5, -5, 0, 359)),
        (mavlink2.MAVLink_local_position_ned_message, (t_ms, *floats)),
        (mavlink2.MAVLink_named_value_float_message, (t_ms, b"MRAC_DEV", floats[0])),
        (mavlink2.MAVLink_system_time_message, (0, t_ms)),
    ]
    for cls, values in cases:
        assert fast.encode_fields(cls, values) == slow.encode(cls(*values))
    assert fast.mav.seq == slow.mav.seq == len(cases)


def test_encode_fields_signs_when_signing_is_on() -> None:
    tx, rx = MavlinkCodec(7, 1), MavlinkCodec(255, 190)
    tx.setup_signing(KEY)
    rx.setup_signing(KEY)
    frame = tx.encode_fields(*telemetry.system_time_done_fields(500))
    assert frame[2] & mavlink2.MAVLINK_IFLAG_SIGNED
    (msg,) = rx.decode(frame)
    assert msg.time_boot_ms == 500 and rx.stats.signature_rejected == 0
    wrong = MavlinkCodec(255, 190)
    wrong.setup_signing(bytes(32))
    assert wrong.decode(frame) == [] and wrong.stats.signature_rejected == 1


def test_concatenated_frames_split_and_decode_in_order() -> None:
    tx, rx = MavlinkCodec(7, 1), MavlinkCodec(255, 190)
    frames = [tx.encode_fields(*telemetry.system_time_done_fields(t)) for t in (10, 20, 30)]
    frames.insert(1, tx.encode(telemetry.statustext(4, "hello")))
    datagram = b"".join(frames)
    split = split_frames(datagram)
    assert split is not None and [bytes(f) for f in split] == frames
    msgs = rx.decode(datagram)
    assert [m.get_type() for m in msgs] == [
        "SYSTEM_TIME",
        "STATUSTEXT",
        "SYSTEM_TIME",
        "SYSTEM_TIME",
    ]
    assert [m.time_boot_ms for m in msgs if m.get_type() == "SYSTEM_TIME"] == [10, 20, 30]


def test_unclean_datagrams_take_the_robust_parser_and_are_counted() -> None:
    tx, rx = MavlinkCodec(7, 1), MavlinkCodec(255, 190)
    good = tx.encode_fields(*telemetry.system_time_done_fields(10))
    assert split_frames(b"\x00junk" + good) is None
    assert split_frames(good + good[:-3]) is None
    msgs = rx.decode(b"\x00junk" + good)
    assert len(msgs) == 1 and rx.stats.bad_data == 1
    msgs = rx.decode(good + good[:-3])
    assert len(msgs) == 1 and rx.stats.bad_data == 2
    corrupt = bytearray(good)
    corrupt[-1] ^= 0xFF
    assert rx.decode(bytes(corrupt) + good) and rx.stats.bad_crc == 1
    flags = bytearray(good)
    flags[2] = 0x80  # an incompatibility flag we do not know
    assert rx.decode(bytes(flags)) == [] and rx.stats.bad_data == 3


def test_named_value_float_is_float32_safe() -> None:
    rx = MavlinkCodec(255, 190)
    for value in (math.nan, math.inf, -1e300, 0.25):
        frame = MavlinkCodec(7, 1).encode_fields(
            *telemetry.named_value_float_fields(5, "MRAC_ERR", value)
        )
        (msg,) = rx.decode(frame)
        assert msg.name == "MRAC_ERR" and math.isfinite(msg.value)


FIELDS = {
    mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: ("time_boot_ms", "lat", "lon", "hdg"),
    mavlink2.MAVLINK_MSG_ID_STATUSTEXT: ("severity", "text"),
    mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME: ("time_boot_ms",),
}


def _collect(decoder: FieldDecoder, data: bytes) -> list[tuple[object, ...]]:
    out: list[tuple[object, ...]] = []
    decoder.decode(data, lambda *record: out.append(record[:4]))
    return out


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**32 - 1), I32, I32, st.integers(0, 65535), st.text("abc \0", max_size=50))
def test_field_decoder_gives_what_pymavlink_gives(t_ms, lat, lon, hdg, text) -> None:  # type: ignore[no-untyped-def]
    tx = MavlinkCodec(7, 1)
    msgs = [
        mavlink2.MAVLink_global_position_int_message(t_ms, lat, lon, 0, 0, 0, 0, 0, hdg),
        mavlink2.MAVLink_statustext_message(4, text.encode()),
        mavlink2.MAVLink_system_time_message(0, t_ms),  # trailing zeros trimmed on the wire
        mavlink2.MAVLink_attitude_message(t_ms, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0),  # not selected
    ]
    data = b"".join(tx.encode(m) for m in msgs)
    fast = FieldDecoder(MavlinkCodec(255, 190), FIELDS)
    got = _collect(fast, data)
    expected = [
        (
            m.get_msgId(),
            7,
            1,
            tuple(getattr(m, n) for n in FIELDS[m.get_msgId()])
            if m.get_msgId() in FIELDS
            else None,
        )
        for m in MavlinkCodec(255, 190).decode(data)
    ]
    assert got == expected
    assert fast.codec.stats.messages == 4 and fast.codec.stats.rejected == 0


def test_field_decoder_counts_bad_frames_and_takes_the_checked_path_when_signing() -> None:
    tx = MavlinkCodec(7, 1)
    good = tx.encode(mavlink2.MAVLink_system_time_message(0, 42))
    bad = bytearray(good)
    bad[11] ^= 0xFF
    rx = MavlinkCodec(255, 190)
    decoder = FieldDecoder(rx, FIELDS)
    assert _collect(decoder, bytes(bad) + good) == [(2, 7, 1, (42,))]
    assert rx.stats.bad_crc == 1 and rx.stats.datagrams == 1
    assert _collect(decoder, b"junk" + good) == [(2, 7, 1, (42,))]  # the robust parser
    assert rx.stats.bad_data == 1
    signer, checker = MavlinkCodec(7, 1), MavlinkCodec(255, 190)
    signer.setup_signing(KEY)
    checker.setup_signing(KEY)
    signed = FieldDecoder(checker, FIELDS)
    unsigned = tx.encode(mavlink2.MAVLink_system_time_message(0, 43))
    assert _collect(signed, signer.encode(mavlink2.MAVLink_system_time_message(0, 44))) == [
        (2, 7, 1, (44,))
    ]
    assert _collect(signed, unsigned) == [] and checker.stats.unsigned_rejected == 1


def _records(decoder: FieldDecoder, data: bytes, *, per_frame: bool) -> list[tuple[object, ...]]:
    """What ``decoder`` hands on for ``data``: by the one-loop path or frame by frame."""
    out: list[tuple[object, ...]] = []

    def handler(*record: object) -> None:
        out.append((*record[:4], bytes(record[4])))  # type: ignore[arg-type]

    if per_frame:
        frames = split_frames(data)
        assert frames is not None
        for frame in frames:
            decoder._decode_frame(frame, handler)
    else:
        decoder.decode(data, handler)
    return out


def _variant(tx: MavlinkCodec, kind: int, t_ms: int, lat: int) -> bytes:
    """One frame of a kind the one-loop path must treat exactly as the per-frame path."""
    if kind == 0:  # trailing zeros trimmed
        return tx.encode(mavlink2.MAVLink_system_time_message(0, t_ms))
    if kind == 1:
        return tx.encode(
            mavlink2.MAVLink_global_position_int_message(t_ms, lat, 5, 0, 0, 0, 0, 0, 9)
        )
    if kind == 2:  # not selected: no values
        return tx.encode(mavlink2.MAVLink_attitude_message(t_ms, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0))
    frame = bytearray(tx.encode(mavlink2.MAVLink_system_time_message(t_ms + 1, t_ms)))
    if kind == 3:  # a corrupt CRC
        frame[-1] ^= 0x5A
        return bytes(frame)
    if kind == 4:  # an id outside the dialect, a valid frame otherwise: the checked parser
        frame[7:10] = (0xFFFFF0).to_bytes(3, "little")
        return bytes(frame)
    # A longer payload (a newer dialect's extension fields): cut to the known size.
    payload = bytes(frame[10:-2]) + bytes([1, 2, 3])
    body = bytes([0xFD, len(payload)]) + bytes(frame[2:10]) + payload
    crc = mavlink2.mcrf4xx(body[1:] + bytes([mavlink2.MAVLink_system_time_message.crc_extra]))
    return body + crc.to_bytes(2, "little")


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(st.integers(0, 5), min_size=1, max_size=12),
    st.integers(0, 2**31),
    I32,
)
def test_one_loop_decode_matches_the_per_frame_path(kinds, t_ms, lat) -> None:  # type: ignore[no-untyped-def]
    tx = MavlinkCodec(7, 1)
    data = b"".join(_variant(tx, k, t_ms + i, lat) for i, k in enumerate(kinds))
    fast, slow = (
        FieldDecoder(MavlinkCodec(255, 190), FIELDS),
        FieldDecoder(MavlinkCodec(255, 190), FIELDS),
    )
    assert _records(fast, data, per_frame=False) == _records(slow, data, per_frame=True)
    a, b = fast.codec.stats, slow.codec.stats
    assert (a.messages, a.bad_crc, a.unknown, a.bad_data) == (
        b.messages,
        b.bad_crc,
        b.unknown,
        b.bad_data,
    )
    assert a.messages == sum(1 for k in kinds if k in (0, 1, 2, 5))
    assert a.bad_crc == kinds.count(3) and a.unknown == kinds.count(4)


def test_one_loop_decode_leaves_mavlink1_and_cut_datagrams_to_the_splitter() -> None:
    tx = MavlinkCodec(7, 1)
    good = tx.encode(mavlink2.MAVLink_system_time_message(0, 42))
    v1 = mavlink2.MAVLink_system_time_message(0, 7).pack(
        mavlink2.MAVLink(None, 7, 1), force_mavlink1=True
    )
    assert v1[0] == 0xFE
    rx = MavlinkCodec(255, 190)
    decoder = FieldDecoder(rx, FIELDS)
    assert _collect(decoder, good + good) == [(2, 7, 1, (42,)), (2, 7, 1, (42,))]
    assert _collect(decoder, v1 + good) == [(2, 7, 1, (7,)), (2, 7, 1, (42,))]
    assert _collect(decoder, good + good[:5]) == [(2, 7, 1, (42,))]  # the robust parser
    assert rx.stats.bad_data == 1 and rx.stats.messages == 5


def test_the_crc_is_mcrf4xx_from_0xffff() -> None:
    from mavlayer.codec import _crc16_mcrf4xx

    assert _crc16_mcrf4xx(b"123456789") == 0x6F91  # CRC-16/MCRF4XX's check value


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(st.integers(0, 6), min_size=1, max_size=8),
    st.sampled_from(["clean", "junk before", "cut tail"]),
    st.integers(0, 2**31),
    I32,
)
def test_field_decoder_counts_what_the_codec_counts(kinds, wrap, t_ms, lat) -> None:  # type: ignore[no-untyped-def]
    """Every counter, the datagrams too, as MavlinkCodec.decode counts the same datagram:
    MAVLink 1 frames (kind 6), ids outside the dialect and garbage take the checked
    parser inside a datagram the decoder already counted, and are not counted twice."""
    tx = MavlinkCodec(7, 1)
    frames = []
    for i, k in enumerate(kinds):
        if k == 6:
            frames.append(
                mavlink2.MAVLink_system_time_message(0, t_ms + i).pack(
                    mavlink2.MAVLink(None, 7, 1), force_mavlink1=True
                )
            )
        else:
            frames.append(_variant(tx, k, t_ms + i, lat))
    data = b"".join(frames)
    if wrap == "junk before":
        data = b"junk" + data
    elif wrap == "cut tail":
        data = data + data[:5]
    fast, slow = MavlinkCodec(255, 190), MavlinkCodec(255, 190)
    FieldDecoder(fast, FIELDS).decode(data, lambda *_record: None)
    slow.decode(data)
    assert dataclasses.astuple(fast.stats) == dataclasses.astuple(slow.stats)
    assert fast.stats.datagrams == 1
