"""Unit tests of the bridge's frame splitting and target lookup (no sockets)."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v10 import common as mavlink1
from pymavlink.dialects.v20 import common as mavlink2

from mavform.bridge import (
    BridgeError,
    FrameSplitter,
    TargetReader,
    frame_source,
    parse_vehicle,
)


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
