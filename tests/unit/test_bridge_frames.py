"""Unit tests of the bridge's frame splitting, target lookup, signing and verification."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v10 import common as mavlink1
from pymavlink.dialects.v20 import common as mavlink2

from mavform.supervision.bridge import (
    BridgeError,
    BridgeStats,
    FrameSigner,
    FrameSplitter,
    FrameVerifier,
    TargetReader,
    frame_is_signed,
    frame_source,
    parse_vehicle,
)
from mavlayer.codec import MavlinkCodec
from mavlayer.keyfile import SecretKey


def _v2(msg, sysid: int = 1, key: bytes | None = None) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    if key is not None:
        mav.signing.secret_key, mav.signing.link_id = key, 1
        mav.signing.timestamp, mav.signing.sign_outgoing = 1, True
    return bytes(msg.pack(mav))


HB = mavlink2.MAVLink_heartbeat_message(1, 12, 0, 0, 4, 3)
CMD = mavlink2.MAVLink_command_long_message(7, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)


def test_split_concatenated_v1_v2_and_signed_frames_unchanged() -> None:
    v1 = bytes(
        mavlink1.MAVLink_heartbeat_message(1, 12, 0, 0, 4, 3).pack(mavlink1.MAVLink(None, 9, 1))
    )
    frames = [_v2(HB), _v2(CMD, key=bytes(32)), v1]
    assert FrameSplitter().split(b"".join(frames)) == frames


def test_garbage_and_truncation_counted() -> None:
    sp = FrameSplitter()
    frame = _v2(HB)
    assert sp.split(b"\x00\x11" + frame + frame[:-3]) == [frame]
    assert sp.skipped_bytes == 2 and sp.truncated == 1


def test_frame_source_and_target() -> None:
    frame = _v2(CMD, sysid=245)
    assert frame_source(frame) == (245, 1, 76)
    reader = TargetReader()
    assert reader.target_system(frame) == 7
    assert reader.target_system(_v2(HB)) == 0
    assert reader.target_system(_v2(CMD, key=bytes(range(32)))) == 7  # signed, no key needed


def test_corrupt_frame_is_none_and_counted() -> None:
    bad = bytearray(_v2(CMD))
    bad[12] ^= 0x55
    reader = TargetReader()
    assert reader.target_system(bytes(bad)) is None and reader.rejected == 1


@given(st.binary(max_size=600))
def test_split_never_crashes_and_returns_prefix_consistent_frames(data: bytes) -> None:
    for frame in FrameSplitter().split(data):
        assert frame in data and frame[0] in (0xFD, 0xFE)
        TargetReader().target_system(frame)  # never raises


@pytest.mark.parametrize("spec", ["1", "x=127.0.0.1:5", "0=127.0.0.1:5", "1=nohost", "1=1.2.3:5"])
def test_bad_vehicle_spec(spec: str) -> None:
    with pytest.raises(BridgeError):
        parse_vehicle(spec)


def test_vehicle_spec() -> None:
    assert parse_vehicle("3=127.0.0.1:14550") == (3, ("127.0.0.1", 14550))


# --- signing (issue 5): the far side's signer, the vehicle side's verifier ---

KEY = SecretKey(bytes(range(32)))
OTHER = SecretKey(bytes(range(1, 33)))
SETPOINT = mavlink2.MAVLink_set_position_target_local_ned_message(
    0, 1, 1, 8, 1479, 0, 0, 0, 12.0, 0, 0, float("nan"), 0, 0, 0, 0.05
)


def _codec(key: SecretKey) -> MavlinkCodec:
    codec = MavlinkCodec(250, 1)
    codec.setup_signing(key.reveal(), sign_outgoing=False, allow_unsigned_callback=lambda _m: False)
    return codec


def test_signer_keeps_header_and_payload_and_signs() -> None:
    plain = _v2(SETPOINT, sysid=245)
    signed = FrameSigner(KEY, link_id=3).sign(plain, TargetReader().read(plain)[1])
    assert frame_is_signed(signed) and not frame_is_signed(plain)
    assert len(signed) == len(plain) + 13
    # Same length, seq, sysid, compid, msgid and payload bytes; only flags, CRC, signature differ.
    assert signed[1] == plain[1] and signed[4:10] == plain[4:10]
    assert signed[10 : 10 + plain[1]] == plain[10 : 10 + plain[1]]
    assert signed[-13] == 3  # link id
    assert len(_codec(KEY).decode(signed)) == 1
    assert _codec(OTHER).decode(signed) == []


def test_signer_timestamps_strictly_increase_when_the_clock_goes_back() -> None:
    clock = iter([5_000, 5_000, 4_000, 9_000, 1])
    signer = FrameSigner(KEY, timestamp_fn=lambda: next(clock))
    stamps = []
    for _ in range(4):
        frame = signer.sign(_v2(HB, sysid=245), HB)
        stamps.append(int.from_bytes(frame[-12:-6], "little"))
    assert all(b > a for a, b in itertools.pairwise(stamps))
    assert stamps[2] >= 9_000


def test_signer_converts_mavlink1_to_signed_mavlink2() -> None:
    v1 = bytes(
        mavlink1.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mavlink1.MAVLink(None, 9, 1))
    )
    msg = TargetReader().read(v1)[1]
    signed = FrameSigner(KEY).sign(v1, msg)
    assert signed[0] == 0xFD and frame_is_signed(signed) and frame_source(signed)[:2] == (9, 1)
    assert _codec(KEY).decode(signed)[0].get_type() == "HEARTBEAT"


def test_bad_link_id_refused() -> None:
    with pytest.raises(BridgeError):
        FrameSigner(KEY, link_id=256)


def test_verifier_refuses_unsigned_wrong_key_replay_unknown_and_counts_them() -> None:
    verifier = FrameVerifier(KEY)
    signer = FrameSigner(KEY, timestamp_fn=lambda: 1_000)  # lockstep-like small stamps pass
    good = signer.sign(_v2(SETPOINT, sysid=245), SETPOINT)
    wrong = FrameSigner(OTHER).sign(_v2(SETPOINT, sysid=245), SETPOINT)
    unknown = bytearray(_v2(HB))
    unknown[7:10] = (60000).to_bytes(3, "little")
    assert verifier.accept(good)
    assert not verifier.accept(_v2(SETPOINT, sysid=245))
    assert not verifier.accept(wrong)
    assert not verifier.accept(good)  # replay
    assert not verifier.accept(bytes(unknown))
    assert verifier.accept(_v2(HB))  # HEARTBEAT may pass unsigned, as on the vehicles
    cs = verifier.codec_stats
    assert (cs.unsigned_rejected, cs.bad_signature, cs.replayed) == (1, 1, 1)
    assert verifier.unverifiable == 1


def test_forged_far_future_stamp_does_not_lock_out_the_genuine_stream() -> None:
    verifier = FrameVerifier(KEY)
    genuine = FrameSigner(KEY, timestamp_fn=lambda: 1_000)
    forged_bytes = bytearray(genuine.sign(_v2(SETPOINT, sysid=245), SETPOINT))
    forged_bytes[-12:-6] = (2**47).to_bytes(6, "little")  # far future, hash now wrong
    assert not verifier.accept(bytes(forged_bytes))
    assert verifier.accept(genuine.sign(_v2(SETPOINT, sysid=245), SETPOINT))


def test_stats_summary_names_refusals_not_the_key() -> None:
    stats = BridgeStats(unsigned_rejected=2, bad_signature=1)
    line = stats.summary()
    assert "unsigned=2" in line and "bad=1" in line
    assert KEY.reveal().hex() not in repr(FrameVerifier(KEY).__dict__)
    assert KEY.reveal().hex() not in repr(FrameSigner(KEY).__dict__)
