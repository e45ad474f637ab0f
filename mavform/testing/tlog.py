"""A run's tlogs as records, for tests that compare two runs' links (pure file reading).

A tlog is a sequence of records: an 8-byte big-endian microsecond timestamp,
then one MAVLink 2 frame. :func:`tlog_records` reads them as they are;
:func:`radio_records` keeps what a radio would carry, comparable across two
runs whose lockstep clocks travelled differently: each frame as (time,
sysid, compid, message id, payload), without its sequence number or CRC,
and without the lockstep ``SYSTEM_TIME(0, T)`` frames, which a vehicle on a
host channel does not exchange (its host's block steps it, docs/lockstep.md).
"""

from __future__ import annotations

import struct
from pathlib import Path

_STAMP = struct.Struct(">Q")
_SYSTEM_TIME = 2
_LOCKSTEP_MARKER = bytes(8)
"""SYSTEM_TIME's first field, ``time_unix_usec``, is 0 in a lockstep frame."""

RadioRecord = tuple[int, int, int, int, bytes]
"""(time_us, sysid, compid, msg_id, payload with trailing zeros trimmed)."""


def tlog_records(path: Path) -> list[tuple[int, bytes]]:
    """A tlog's records: (time in us, the whole frame). Raises ValueError if it is cut short."""
    data, i, out = path.read_bytes(), 0, []
    while i < len(data):
        if len(data) - i < 8 + 12:
            raise ValueError(f"{path}: a record cut short at byte {i}")
        (t_us,) = _STAMP.unpack_from(data, i)
        length, flags = data[i + 9], data[i + 10]
        size = 12 + length + (13 if flags & 1 else 0)
        if i + 8 + size > len(data):
            raise ValueError(f"{path}: a record cut short at byte {i}")
        out.append((t_us, data[i + 8 : i + 8 + size]))
        i += 8 + size
    return out


def is_lockstep_frame(frame: bytes) -> bool:
    """A lockstep step request or "done": ``SYSTEM_TIME`` with ``time_unix_usec`` 0."""
    msg_id = frame[7] | frame[8] << 8 | frame[9] << 16
    payload = frame[10 : 10 + frame[1]]
    return msg_id == _SYSTEM_TIME and payload[:8].ljust(8, b"\0") == _LOCKSTEP_MARKER


def radio_records(path: Path) -> list[RadioRecord]:
    """The tlog's frames but the lockstep ones, without sequence numbers (module docstring)."""
    out: list[RadioRecord] = []
    for t_us, frame in tlog_records(path):
        if is_lockstep_frame(frame):
            continue
        msg_id = frame[7] | frame[8] << 8 | frame[9] << 16
        out.append((t_us, frame[5], frame[6], msg_id, frame[10 : 10 + frame[1]]))
    return out
