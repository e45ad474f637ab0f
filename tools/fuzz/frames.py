"""MAVLink 2 frames built by hand, so that the fuzzer can break every field of them.

pymavlink's encoder refuses what the fuzzer needs (wrong lengths, unknown
flags, foreign CRC_EXTRA, forged signatures); :func:`frame_v2` writes the
header, payload, CRC-16/MCRF4XX and the optional 13-byte signature itself.
"""

from __future__ import annotations

import hashlib
import struct

from pymavlink.dialects.v20 import common as mavlink2

FUZZ_KEY = bytes(range(32))
"""The signing key the fuzzed endpoints trust (the generator also signs with others)."""
WRONG_KEY = bytes(range(1, 33))
"""A well-formed key that no fuzzed endpoint trusts."""
VEHICLE_SYSID = 1
"""sysid of the fuzzed vehicle (and of the codec target)."""
GCS_SYSID = 255
"""sysid of the legitimate ground station."""
GCS_COMPID = 190
"""compid of the legitimate ground station."""
TRAFFIC_SYSID = 254
"""sysid of the ADS-B traffic source."""


def x25(data: bytes, crc_extra: int | None) -> int:
    """MAVLink's CRC-16/MCRF4XX over ``data`` and the message's CRC_EXTRA."""
    crc = mavlink2.x25crc(data)
    if crc_extra is not None:
        crc.accumulate(bytes([crc_extra]))
    return int(crc.crc)


def frame_v2(
    msgid: int,
    payload: bytes,
    *,
    sysid: int,
    compid: int,
    seq: int,
    crc_extra: int | None,
    key: bytes | None = None,
    link_id: int = 0,
    timestamp: int = 0,
    truncate: bool = True,
    incompat: int | None = None,
) -> bytes:
    """A MAVLink 2 frame, optionally signed, with the spec's trailing-zero truncation."""
    if truncate:
        payload = payload.rstrip(b"\x00") or payload[:1]
    payload = payload[:255]
    flags = (1 if key is not None else 0) if incompat is None else incompat
    header = struct.pack(
        "<BBBBBBBHB",
        0xFD,
        len(payload),
        flags & 0xFF,
        0,
        seq & 0xFF,
        sysid & 0xFF,
        compid & 0xFF,
        msgid & 0xFFFF,
        (msgid >> 16) & 0xFF,
    )
    frame = header + payload + struct.pack("<H", x25(header[1:] + payload, crc_extra))
    if key is not None:
        frame += bytes([link_id & 0xFF]) + struct.pack("<Q", timestamp)[:6]
        frame += hashlib.sha256(key + frame).digest()[:6]
    return frame
