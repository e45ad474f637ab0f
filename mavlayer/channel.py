"""The host channel's framing: many vehicles' datagrams as blocks of one datagram (pure).

In lockstep, a run's manager and each vehicle host it started exchange one
datagram per direction and tick on a private loopback link (the host
channel, docs/lockstep.md) instead of one datagram per vehicle socket. Each
block is exactly the datagram that vehicle's own socket would have carried,
so the MAVLink bytes (signing, codecs, tlogs) are the same; the channel is a
private host link, like a MAVLink router carrying many systems on one link,
not a MAVLink link a GCS speaks.

A channel datagram is one or more blocks ``[sysid u8][length u16 LE][bytes]``.
:func:`pack_blocks` cuts a sequence of blocks into datagrams of at most
``max_bytes`` (a single larger block still goes alone), :func:`unpack_blocks`
splits one back, or says it is malformed (then the whole datagram is dropped
by the caller and counted).
"""

from __future__ import annotations

import struct
from collections.abc import Iterable

BLOCK_HEADER = struct.Struct("<BH")
"""One block's header: the vehicle's sysid, the datagram's length in bytes."""
BLOCK_HEADER_BYTES = BLOCK_HEADER.size
MAX_BLOCK_BYTES = 0xFFFF
"""The largest datagram one block carries (its length is a u16)."""
CHANNEL_DATAGRAM_BYTES = 60_000
"""A channel datagram is closed before it would exceed this (loopback UDP allows 65,507)."""
CHANNEL_LINE = "channel"
"""``sim-vehicle channel listening on HOST:PORT``: the host channel's port line."""
TRAFFIC_LINE = "traffic listening on"
"""``traffic listening on HOST:PORT``: the traffic source's port line (its own process's, or
a vehicle host's that flies it, ``sim-vehicle --traffic``)."""


def pack_blocks(
    blocks: Iterable[tuple[int, bytes]], max_bytes: int = CHANNEL_DATAGRAM_BYTES
) -> list[bytes]:
    """The channel datagrams carrying ``blocks`` (sysid, datagram) in order.

    A datagram is closed before the next block would take it past
    ``max_bytes``; a block too large for any datagram of ``max_bytes`` goes
    alone. Raises ValueError for a sysid outside 0..255, an empty datagram or
    one longer than :data:`MAX_BLOCK_BYTES`.
    """
    out: list[bytes] = []
    parts: list[bytes] = []
    size = 0
    header = BLOCK_HEADER.pack
    for sysid, data in blocks:
        n = len(data)
        if not 0 < n <= MAX_BLOCK_BYTES:
            raise ValueError(f"a channel block carries 1..{MAX_BLOCK_BYTES} bytes, not {n}")
        if not 0 <= sysid <= 255:
            raise ValueError(f"sysid {sysid} out of 0..255")
        need = BLOCK_HEADER_BYTES + n
        if parts and size + need > max_bytes:
            out.append(b"".join(parts))
            parts = []
            size = 0
        parts.append(header(sysid, n))
        parts.append(data)
        size += need
    if parts:
        out.append(b"".join(parts))
    return out


def unpack_blocks(datagram: bytes) -> list[tuple[int, bytes]] | None:
    """The (sysid, datagram) blocks of one channel datagram, or None if it is malformed.

    Malformed: empty, a header or block cut short, or a block of length 0.
    """
    end = len(datagram)
    if end == 0:
        return None
    out: list[tuple[int, bytes]] = []
    unpack = BLOCK_HEADER.unpack_from
    pos = 0
    while pos < end:
        if end - pos < BLOCK_HEADER_BYTES:
            return None
        sysid, n = unpack(datagram, pos)
        start = pos + BLOCK_HEADER_BYTES
        pos = start + n
        if n == 0 or pos > end:
            return None
        out.append((sysid, datagram[start:pos]))
    return out
