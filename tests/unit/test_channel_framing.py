"""The host channel's framing (mavlayer.channel): blocks in, the same blocks out.

A channel datagram is repeated ``[sysid u8][length u16 LE][datagram]``
(docs/lockstep.md, "The host channel"). Round trips of random blocks, the
cut at the size limit (no datagram over it unless one block alone is), and
malformed input refused as a whole (never an exception), by table and by
random corruption.
"""

from __future__ import annotations

import random
import struct

import pytest

from mavlayer.channel import (
    BLOCK_HEADER_BYTES,
    CHANNEL_DATAGRAM_BYTES,
    MAX_BLOCK_BYTES,
    pack_blocks,
    unpack_blocks,
)


def _random_blocks(rng: random.Random, n: int, max_len: int = 1400) -> list[tuple[int, bytes]]:
    return [(rng.randrange(256), rng.randbytes(rng.randint(1, max_len))) for _ in range(n)]


def _unpacked(datagrams: list[bytes]) -> list[tuple[int, bytes]]:
    out: list[tuple[int, bytes]] = []
    for datagram in datagrams:
        blocks = unpack_blocks(datagram)
        assert blocks is not None
        out.extend(blocks)
    return out


def test_one_block_is_its_header_and_bytes() -> None:
    (datagram,) = pack_blocks([(7, b"\xfd\x01\x02")])
    assert datagram == b"\x07\x03\x00\xfd\x01\x02"
    assert unpack_blocks(datagram) == [(7, b"\xfd\x01\x02")]


def test_random_blocks_round_trip_in_order() -> None:
    rng = random.Random(11)
    for _ in range(200):
        blocks = _random_blocks(rng, rng.randint(1, 60))
        datagrams = pack_blocks(blocks)
        assert _unpacked(datagrams) == blocks


def test_a_tick_of_125_vehicles_fits_one_datagram() -> None:
    # 125 vehicles' telemetry + "done" (about 300 bytes each, measured 250-320) in one.
    blocks = [(sysid, bytes(320)) for sysid in range(1, 126)]
    assert len(pack_blocks(blocks)) == 1


def test_datagrams_are_cut_before_the_size_limit() -> None:
    rng = random.Random(5)
    for limit in (100, 1500, CHANNEL_DATAGRAM_BYTES):
        blocks = _random_blocks(rng, 400, max_len=min(1400, limit - BLOCK_HEADER_BYTES))
        datagrams = pack_blocks(blocks, max_bytes=limit)
        assert all(len(d) <= limit for d in datagrams)
        assert _unpacked(datagrams) == blocks
        # Cut only when the next block would not fit: no two neighbours could be one.
        sizes = [len(d) for d in datagrams]
        firsts = [unpack_blocks(d)[0][1] for d in datagrams[1:]]  # type: ignore[index]
        for size, first in zip(sizes, firsts, strict=False):
            assert size + BLOCK_HEADER_BYTES + len(first) > limit


def test_a_block_larger_than_the_limit_goes_alone() -> None:
    big = (3, bytes(5000))
    datagrams = pack_blocks([(1, b"a"), big, (2, b"b")], max_bytes=1000)
    assert [unpack_blocks(d) for d in datagrams] == [[(1, b"a")], [big], [(2, b"b")]]


def test_unframeable_blocks_are_refused() -> None:
    for blocks in ([(1, b"")], [(1, bytes(MAX_BLOCK_BYTES + 1))], [(256, b"x")], [(-1, b"x")]):
        with pytest.raises(ValueError):
            pack_blocks(blocks)


@pytest.mark.parametrize(
    "datagram",
    [
        b"",  # nothing
        b"\x01",  # a header cut short
        b"\x01\x05",
        b"\x01\x05\x00abc",  # a block cut short
        b"\x01\x00\x00",  # a zero-length block
        b"\x01\x01\x00a\x02",  # a good block, then a cut header
        b"\x01\x01\x00a\x02\x03\x00ab",  # a good block, then a cut block
    ],
)
def test_malformed_datagrams_are_refused_whole(datagram: bytes) -> None:
    assert unpack_blocks(datagram) is None


def test_random_corruption_never_raises_and_never_overruns() -> None:
    rng = random.Random(3)
    refused = 0
    for _ in range(2000):
        (datagram,) = pack_blocks(_random_blocks(rng, rng.randint(1, 5), max_len=40))
        data = bytearray(datagram)
        for _ in range(rng.randint(1, 3)):
            data[rng.randrange(len(data))] = rng.randrange(256)
        if rng.random() < 0.3:
            del data[rng.randrange(len(data)) :]
        blocks = unpack_blocks(bytes(data))
        if blocks is None:
            refused += 1
            continue
        # Whatever is accepted is a whole framing of the bytes.
        rebuilt = b"".join(struct.pack("<BH", s, len(b)) + b for s, b in blocks)
        assert rebuilt == bytes(data)
    assert refused > 0
