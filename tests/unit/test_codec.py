"""MavlinkCodec: MAVLink 2 round trips, counted rejects, signing (no sockets)."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavlayer.codec import (
    CodecError,
    MavlinkCodec,
    signing_timestamp_from_seconds,
)

KEY = bytes(range(32))


def _hb(codec: MavlinkCodec) -> bytes:
    return codec.encode(codec.mav.heartbeat_encode(1, 12, 0, 0, 0))


def test_round_trip_is_mavlink2_with_identity_and_sequence() -> None:
    tx, rx = MavlinkCodec(3, 1), MavlinkCodec(255, 190)
    frames = [_hb(tx) for _ in range(3)]
    assert all(f[0] == 0xFD for f in frames)  # MAVLink 2 magic
    msgs = [rx.decode(f)[0] for f in frames]
    assert [x.get_seq() for x in msgs] == [0, 1, 2]
    assert {(x.get_srcSystem(), x.get_srcComponent()) for x in msgs} == {(3, 1)}
    assert rx.stats.messages == 3 and rx.stats.rejected == 0


def test_several_frames_in_one_datagram() -> None:
    tx, rx = MavlinkCodec(3, 1), MavlinkCodec(255, 190)
    assert len(rx.decode(_hb(tx) + _hb(tx) + _hb(tx))) == 3


def test_rejects_are_counted_by_kind() -> None:
    tx, rx = MavlinkCodec(3, 1), MavlinkCodec(255, 190)
    good = _hb(tx)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0x55
    assert rx.decode(bytes(bad_crc)) == []
    assert rx.stats.bad_crc == 1
    assert rx.decode(b"garbage") == []
    assert rx.decode(good[:8]) == []  # truncated, not glued to the next datagram
    assert rx.decode(good)  # the next datagram parses on its own
    assert rx.stats.bad_data >= 2
    unknown = bytearray(good)
    unknown[7:10] = (200, 200, 0)
    assert rx.decode(bytes(unknown)) == []
    assert rx.stats.unknown == 1


def test_signing_accepts_good_refuses_unsigned_wrong_and_replayed() -> None:
    tx, rx = MavlinkCodec(3, 1), MavlinkCodec(255, 190)
    tx.setup_signing(KEY)
    rx.setup_signing(KEY, allow_unsigned_callback=lambda msgid: msgid == 0)
    signed = tx.encode(tx.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    got = rx.decode(signed)
    assert got and got[0].get_signed()
    assert rx.decode(signed) == []  # replay: same timestamp
    plain = MavlinkCodec(3, 1)
    assert rx.decode(_hb(plain))  # unsigned HEARTBEAT allowed by the callback
    cmd = plain.encode(plain.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    assert rx.decode(cmd) == []
    wrong = MavlinkCodec(3, 1)
    wrong.setup_signing(bytes(32))
    assert (
        rx.decode(wrong.encode(wrong.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)))
        == []
    )
    assert rx.stats.signature_rejected == 3  # replay, unsigned, wrong key
    assert (rx.stats.replayed, rx.stats.unsigned_rejected, rx.stats.bad_signature) == (1, 1, 1)
    older = MavlinkCodec(3, 1, timestamp_fn=lambda: 1)  # same stream, a timestamp from the past
    older.setup_signing(KEY)
    old_cmd = older.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    assert rx.decode(older.encode(old_cmd)) == []
    assert rx.stats.replayed == 2 and rx.stats.bad_signature == 1


def test_forged_future_timestamp_does_not_lock_out_the_stream() -> None:
    tx, rx = MavlinkCodec(3, 1), MavlinkCodec(255, 190)
    tx.setup_signing(KEY)
    rx.setup_signing(KEY)
    forger = MavlinkCodec(3, 1, timestamp_fn=lambda: 2**47)
    forger.setup_signing(bytes(32))
    assert rx.decode(_hb(forger)) == []
    assert rx.decode(_hb(tx)), "a forged frame must not move the replay window"


def test_lockstep_signing_is_deterministic() -> None:
    def run() -> list[bytes]:
        t = [0.0]
        codec = MavlinkCodec(3, 1, timestamp_fn=signing_timestamp_from_seconds(lambda: t[0]))
        codec.setup_signing(KEY)
        out = []
        for k in range(5):
            t[0] = 0.1 * k
            out.append(_hb(codec))
        return out

    assert run() == run()


def test_misuse_raises() -> None:
    with pytest.raises(CodecError):
        MavlinkCodec(256, 1)
    with pytest.raises(CodecError):
        MavlinkCodec(1, 1).setup_signing(b"short")


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_garbage_never_raises(data: bytes) -> None:
    rx = MavlinkCodec(255, 190)
    rx.setup_signing(KEY)
    rx.decode(data)
    assert rx.stats.datagrams == 1


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 400), st.integers(0, 255))
def test_bit_flips_in_a_valid_frame_never_raise(pos: int, flip: int) -> None:
    tx, rx = MavlinkCodec(3, 1), MavlinkCodec(255, 190)
    frame = bytearray(tx.encode(tx.mav.param_value_encode(b"FW_R_LIM", 60.0, 9, 17, 3)))
    frame[pos % len(frame)] ^= flip
    msgs = rx.decode(bytes(frame))
    if flip == 0:
        assert len(msgs) == 1 and msgs[0].param_id == "FW_R_LIM"
    else:  # CRC-16 catches every single-byte error; a bad magic is bad data
        assert msgs == [] and rx.stats.rejected >= 1


def test_signing_timestamps_follow_the_clock_passed_in() -> None:
    class Clock:
        unix = 1_420_070_400.0 + 10.0  # 10 s after the signing epoch

        def monotonic_s(self) -> float:
            return 0.0

        def unix_s(self) -> float:
            return self.unix

        def sleep_s(self, duration_s: float) -> None:
            raise AssertionError("never sleeps")

    tx = MavlinkCodec(3, 1, clock=Clock())
    tx.setup_signing(bytes(range(32)))
    frame = _hb(tx)
    stamp = int.from_bytes(frame[-12:-6], "little")
    assert stamp == 10 * 100_000  # 10 us units since 2015-01-01
