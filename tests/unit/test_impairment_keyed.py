"""Keyed impairment draws: a datagram's fate depends on what it is and when, not on its place.

mavform.link.impairment draws the four uniforms of a datagram from a keyed
BLAKE2b of (seed, stream, send time, first frame's identity, index among
same-identity datagrams at that time) (docs/reliability.md). These tests pin
the keying (same key, same draws; any part of the key changed, other draws),
the independence of one datagram's fate from every other datagram, and the
statistics in the pattern a lockstep run produces (a few frames per 50 ms
tick, so many datagrams share one send time).
"""

from __future__ import annotations

import itertools
import math
import statistics
import struct

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mavform.link.impairment import (
    ImpairmentConfig,
    ImpairmentError,
    ImpairmentFilter,
    KeyedDraws,
    LinkImpairment,
    Outage,
    datagram_identity,
)

TICK_S = 0.05


def _mav(sysid: int = 255, compid: int = 190) -> mavlink2.MAVLink:
    return mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)


def _packed(mav: mavlink2.MAVLink, msg: mavlink2.MAVLink_message) -> bytes:
    """One frame with the link's next sequence number (as ``mav.send`` would)."""
    frame = bytes(msg.pack(mav))
    mav.seq = (mav.seq + 1) % 256
    return frame


def _heartbeat(mav: mavlink2.MAVLink) -> bytes:
    return _packed(mav, mav.heartbeat_encode(6, 8, 0, 0, 4))


def _setpoint(mav: mavlink2.MAVLink, k: int) -> bytes:
    msg = mav.set_position_target_local_ned_encode(
        50 * k, 2, 1, 8, 1479, 0, 0, 0, 12.0, 0, 0, 0, 0, 0, 0, 0.01
    )
    return _packed(mav, msg)


def _command(mav: mavlink2.MAVLink, command: int) -> bytes:
    return _packed(mav, mav.command_long_encode(2, 1, command, 0, 1, 0, 0, 0, 0, 0, 0))


def test_same_key_same_draws_and_every_part_of_the_key_matters() -> None:
    draws = KeyedDraws(7, 3)
    ident = b"\xfd\xff\xbe\x54\x00\x00"
    u = draws.uniforms(1_250_000, ident, 0)
    assert len(u) == 4 and all(0.0 <= x < 1.0 for x in u)
    assert KeyedDraws(7, 3).uniforms(1_250_000, ident, 0) == u  # a fresh generator, same key
    others = [
        KeyedDraws(8, 3).uniforms(1_250_000, ident, 0),
        KeyedDraws(7, 4).uniforms(1_250_000, ident, 0),
        draws.uniforms(1_250_001, ident, 0),
        draws.uniforms(1_250_000, ident[:-1] + b"\x01", 0),
        draws.uniforms(1_250_000, ident, 1),
        draws.uniforms(1_250_000, b"", 0),
    ]
    assert all(o != u for o in others)
    assert len(set(others)) == len(others)
    # A string stream id is as stable as a number (crc32, not hash()).
    assert KeyedDraws(0, "gcs").uniforms(0, b"", 0) == KeyedDraws(0, "gcs").uniforms(0, b"", 0)


def test_identity_is_the_first_frames_source_and_msgid_not_its_sequence() -> None:
    mav = _mav()
    first, second = _heartbeat(mav), _heartbeat(mav)  # sequence numbers 0 and 1
    assert first != second
    assert datagram_identity(first) == datagram_identity(second) == b"\xfd\xff\xbe\x00\x00\x00"
    assert datagram_identity(_setpoint(mav, 1)) == b"\xfd\xff\xbe\x54\x00\x00"  # msgid 84
    assert datagram_identity(_heartbeat(_mav(2, 1)) + _setpoint(mav, 0)) == (
        b"\xfd\x02\x01\x00\x00\x00"
    )
    v1 = bytes(mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav, force_mavlink1=True))
    assert datagram_identity(v1) == b"\xfe\xff\xbe\x00"
    assert datagram_identity(b"\x01\x02\x03") == b""


def _fates(link: LinkImpairment, sends: list[tuple[float, bytes]]) -> dict[bytes, list[float]]:
    """Submit ``sends`` in order; each datagram's delivery times (empty: lost)."""
    fates: dict[bytes, list[float]] = {d: [] for _t, d in sends}
    for t, d in sends:
        link.submit(t, d)
        for out in link.release(t):
            fates[out].append(t)
    for k in range(1, 40):
        for out in link.release(sends[-1][0] + k * TICK_S):
            fates[out].append(sends[-1][0] + k * TICK_S)
    return fates


def test_one_datagram_more_changes_no_other_datagrams_fate() -> None:
    """A wall-timed extra datagram (a retry, a reply) leaves every other draw as it was.

    With one sequential generator per link, one datagram more shifted every
    later draw: two lockstep runs differed from the first second on.
    """
    cfg = ImpairmentConfig(loss=0.3, delay_ms=100, jitter_ms=20, duplicate=0.05)
    mav = _mav()
    base: list[tuple[float, bytes]] = []
    for k in range(400):
        base.append((k * TICK_S, _setpoint(mav, k)))
        if k % 20 == 0:
            base.append((k * TICK_S, _heartbeat(mav)))
    extra = list(base)
    # an ARM retry at 5 s, a second heartbeat at 10 s: new identities or later indices
    at_5s = next(i for i, (t, _d) in enumerate(extra) if t == 5.0)
    extra.insert(at_5s, (5.0, _command(mav, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM)))
    at_10s = next(i for i, (t, d) in enumerate(extra) if t == 10.0 and d[7] == 0)
    extra.insert(at_10s + 1, (10.0, _heartbeat(mav)))
    a = _fates(LinkImpairment(cfg, seed=3, stream_id=4), base)
    b = _fates(LinkImpairment(cfg, seed=3, stream_id=4), extra)
    lost = [d for d, times in a.items() if not times]
    assert 0.2 < len(lost) / len(a) < 0.4  # the loss is there (measured 0.31)
    # Loss and duplication are per datagram: identical. A delivery time can only move
    # where the in-order clamp ties a datagram to an extra one: at most the one datagram
    # of the same tick after each (jitter is 20 ms, the next tick 50 ms later).
    # Measured: 0 of 420 moved; with the sequential generator of before, 218 did.
    assert [len(a[d]) for _t, d in base] == [len(b[d]) for _t, d in base]
    moved = [d for _t, d in base if a[d] != b[d]]
    assert len(moved) <= 2


def test_outage_and_other_identities_leave_the_keys_of_the_rest() -> None:
    now = [0.0]

    def kept(outages: list[Outage], with_heartbeats: bool) -> list[int]:
        f = ImpairmentFilter(
            LinkImpairment(ImpairmentConfig(loss=0.5), seed=4, stream_id=4),
            lambda: now[0],
            [o for o in outages if o.sysid == 2],
        )
        mav = _mav()
        out = []
        for k in range(200):
            now[0] = k * TICK_S
            if with_heartbeats and k % 20 == 0:
                f(_heartbeat(mav))
            out.append(len(f(_setpoint(mav, k))))
        return out

    plain = kept([], False)
    assert kept([], True) == plain
    dark = kept([Outage(2, 3.0, 5.0)], True)
    assert dark[:60] == plain[:60] and dark[100:] == plain[100:]
    assert dark[60:100] == [0] * 40


def _lockstep_pattern(cfg: ImpairmentConfig, seed: int, ticks: int) -> tuple[LinkImpairment, int]:
    """A manager's uplink: setpoint every tick, heartbeat every second, commands now and then."""
    link = LinkImpairment(cfg, seed=seed, stream_id=5)
    mav = _mav()
    n = 0
    for k in range(ticks):
        t = k * TICK_S
        frames = [_setpoint(mav, k)]
        if k % 20 == 0:
            frames.append(_heartbeat(mav))
        if k % 7 == 0:
            frames += [_command(mav, 511), _command(mav, 511)]  # same identity, two indices
        for d in frames:
            link.submit(t, d)
            n += 1
        link.release(t)
    link.release(ticks * TICK_S + 10.0)
    return link, n


def test_loss_and_duplication_rates_hold_in_the_lockstep_pattern() -> None:
    link, n = _lockstep_pattern(ImpairmentConfig(loss=0.2, duplicate=0.05), seed=0, ticks=4000)
    stats = link.stats()
    assert stats.submitted == n == 5344
    loss = stats.dropped / n
    dup = stats.duplicated / (n - stats.dropped)
    # binomial sd: loss 0.0055, duplication 0.0033 at these counts; bounds ~3.5 sd.
    # Measured: loss 0.198, 0.201, 0.201; duplication 0.048, 0.050, 0.049 (seeds 0, 1, 2).
    assert abs(loss - 0.2) < 0.02
    assert abs(dup - 0.05) < 0.012


def test_keyed_uniforms_are_uniform_and_uncorrelated() -> None:
    draws = KeyedDraws(11, 2)
    ident = b"\xfd\x02\x01\x1e\x00\x00"
    rows = [draws.uniforms(50_000 * k, ident, i) for k in range(2500) for i in range(2)]
    cols = list(zip(*rows, strict=True))
    n = len(rows)
    for col in cols:
        # mean 1/2 (sd 0.0041 at n = 5000), variance 1/12 = 0.0833
        assert abs(statistics.fmean(col) - 0.5) < 0.015
        assert abs(statistics.pvariance(col) - 1.0 / 12.0) < 0.006
        # Kolmogorov-Smirnov distance to U(0, 1): 1.63/sqrt(n) = 0.023 is the 1 % level
        ordered = sorted(col)
        ks = max(max((i + 1) / n - x, x - i / n) for i, x in enumerate(ordered))
        assert ks < 0.023
    for a, b in itertools.combinations(cols, 2):
        r = statistics.correlation(a, b)
        assert abs(r) < 4.0 / math.sqrt(n)  # 4 sd of a null correlation (0.057)


def test_delay_and_jitter_model_unchanged() -> None:
    """Due times stay within delay +/- jitter (never before the previous one), mean the delay."""
    cfg = ImpairmentConfig(delay_ms=100, jitter_ms=20)
    link = LinkImpairment(cfg, seed=2, stream_id=0)
    mav = _mav()
    sent: dict[bytes, float] = {}
    delays: list[float] = []
    for k in range(3000):
        t = k * 0.01
        d = _setpoint(mav, k)
        sent[d] = t
        link.submit(t, d)
        delays.extend(t - sent[out] for out in link.release(t))
    assert len(delays) > 2900
    assert min(delays) >= 0.080 - 1e-9 and max(delays) <= 0.120 + 1e-9
    # The 10 ms release grid and the in-order clamp add about 8 ms to the 100 ms mean.
    # Measured 0.1078, 0.1077, 0.1083 (seeds 0, 1, 2); the sequential generator of before
    # gave 0.1078, 0.1084, 0.1080 on the same pattern: the same model.
    assert 0.104 < statistics.fmean(delays) < 0.112


def test_keyed_by_order_the_nth_datagram_keeps_its_fate_whenever_and_whatever_it_is() -> None:
    """The real-time proxy's keys: the same datagrams lost whenever they are sent."""
    cfg = ImpairmentConfig(loss=0.4)
    mav = _mav()

    def lost(spacing_s: float, key_by: str, mavlink: bool) -> list[bool]:
        link = LinkImpairment(cfg, seed=9, stream_id=0, key_by=key_by)  # type: ignore[arg-type]
        out = []
        for i in range(300):
            # junk that starts like a MAVLink 2 frame, with bytes that vary run to run
            data = _setpoint(mav, i) if mavlink else b"\xfd" + struct.pack("<Id", i, spacing_s)
            before = link.stats().dropped
            link.submit(i * spacing_s, data)
            out.append(link.stats().dropped > before)
        return out

    assert lost(0.01, "order", False) == lost(0.0137, "order", False) == lost(0.01, "order", True)
    assert 0.3 < sum(lost(0.01, "order", False)) / 300 < 0.5  # measured 0.43
    # keyed by time: other times, other fates
    assert lost(0.01, "time", True) != lost(0.0137, "time", True)
    with pytest.raises(ImpairmentError):
        LinkImpairment(cfg, seed=0, key_by="sequence")  # type: ignore[arg-type]
