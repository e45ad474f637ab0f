"""Unit tests of mavform.link.impairment on batched lockstep datagrams and scheduled outages.

In lockstep a vehicle sends one step's telemetry plus its "done" SYSTEM_TIME(0, T)
in one datagram, and the manager its setpoint, commands and the next
SYSTEM_TIME: the filter must impair the radio traffic of such a batch and pass
only the clock frame through.
"""

from __future__ import annotations

import argparse

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mavform.link.impairment import (
    ImpairmentConfig,
    ImpairmentError,
    ImpairmentFilter,
    LinkImpairment,
    Outage,
    add_outage_argument,
    make_filter_factory,
    partition_control,
)


def _mav(sysid: int = 1, *, signed: bool = False) -> mavlink2.MAVLink:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    if signed:
        mav.signing.secret_key = bytes(range(32))
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = 1
    return mav


def _telemetry(mav: mavlink2.MAVLink, k: int) -> bytes:
    pos = mavlink2.MAVLink_global_position_int_message(k, 473977000 + k, 85456000, 0, 0, 0, 0, 0, 0)
    att = mavlink2.MAVLink_attitude_message(k, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0)
    return bytes(pos.pack(mav)) + bytes(att.pack(mav))


def _done(mav: mavlink2.MAVLink, t_ms: int) -> bytes:
    return bytes(mavlink2.MAVLink_system_time_message(0, t_ms).pack(mav))


def test_partition_splits_at_control_and_round_trips() -> None:
    for signed in (False, True):
        mav = _mav(signed=signed)
        tele, done = _telemetry(mav, 1), _done(mav, 50)
        v1 = bytes(
            mavlink2.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3).pack(mav, force_mavlink1=True)
        )
        segments = partition_control(tele + v1 + done + tele)
        assert [c for c, _ in segments] == [False, True, False]
        assert segments[0][1] == tele + v1 and segments[1][1] == done
        assert b"".join(b for _, b in segments) == tele + v1 + done + tele
    assert partition_control(b"junk") == [(False, b"junk")]
    assert partition_control(b"") == []
    # junk stops the walk: a clock frame behind it is not found (and not passed)
    mav = _mav()
    assert partition_control(b"\x00" + _done(mav, 50)) == [(False, b"\x00" + _done(mav, 50))]
    # a truncated frame at the end is not a frame
    tele = _telemetry(mav, 2)
    assert partition_control(tele[:-1]) == [(False, tele[:-1])]


def test_lockstep_batch_telemetry_is_impaired_clock_passes() -> None:
    """20 % loss on one-datagram-per-step downlink: ~20 % of steps lose their telemetry."""
    now = [0.0]
    f = ImpairmentFilter(LinkImpairment(ImpairmentConfig(loss=0.2), seed=7), lambda: now[0])
    mav = _mav()
    n = 2000
    telemetry_kept = 0
    for k in range(n):
        now[0] = k * 0.05
        out = f(_telemetry(mav, k) + _done(mav, 50 * k))
        assert out[-1] == _done(mav, 50 * k)  # the clock frame, always last
        telemetry_kept += len(out) - 1
    assert 0.17 < 1.0 - telemetry_kept / n < 0.23
    stats = f.stats()
    assert stats.bypassed == n and stats.submitted == n


def test_delayed_batch_arrives_before_a_later_clock_frame() -> None:
    now = [0.0]
    f = ImpairmentFilter(LinkImpairment(ImpairmentConfig(delay_ms=100), seed=0), lambda: now[0])
    mav = _mav()
    outs = []
    for k in range(6):
        now[0] = k * 0.05
        outs.append(f(_telemetry(mav, k) + _done(mav, 50 * k)))
    # steps 0 and 1 carry only their clock; from step 2 on the telemetry of step k-2 precedes it
    assert len(outs[0]) == 1 and len(outs[1]) == 1
    for k in range(2, 6):
        assert len(outs[k]) == 2
        assert partition_control(outs[k][0]) == [(False, outs[k][0])]
        assert outs[k][1] == partition_control(outs[k][1])[0][1]


def test_same_seed_same_batches_lost() -> None:
    def run(seed: int) -> list[int]:
        now = [0.0]
        f = ImpairmentFilter(
            LinkImpairment(ImpairmentConfig(loss=0.3, duplicate=0.1), seed=seed), lambda: now[0]
        )
        mav = _mav()
        kept = []
        for k in range(300):
            now[0] = k * 0.05
            kept.append(len(f(_telemetry(mav, k) + _done(mav, 50 * k))))
        return kept

    assert run(1) == run(1)
    assert run(1) != run(2)


def test_outage_drops_everything_but_the_clock_in_both_directions() -> None:
    now = [0.0]
    outage = Outage(2, 1.0, 2.0)
    factory = make_filter_factory(ImpairmentConfig(delay_ms=100), seed=0, outages=[outage])
    tx, rx = factory(2, lambda: now[0])
    other_tx, _ = factory(3, lambda: now[0])
    mav = _mav(2)
    delivered: list[tuple[float, int]] = []
    for k in range(60):
        now[0] = k * 0.05
        for f in (tx, rx):
            out = f(_telemetry(mav, k) + _done(mav, 50 * k))
            assert partition_control(out[-1])[0][0]  # clock always passes
            delivered.extend((now[0], len(b)) for b in out[:-1])
    assert other_tx.outages == () and tx.outages == (outage,)
    times = [t for t, _ in delivered]
    # nothing delivered during the window, not even what was in flight at its start
    assert not [t for t in times if 1.0 <= t < 2.0]
    assert any(t < 1.0 for t in times) and any(t >= 2.0 for t in times)
    assert tx.stats().outage_dropped > 0 and rx.stats().outage_dropped > 0
    # after the outage only datagrams sent after it ended (plus the 100 ms delay) arrive
    assert min(t for t in times if t >= 2.0) == pytest.approx(2.1)


def test_outage_parsing_and_flag() -> None:
    assert Outage.parse("3:60-75") == Outage(3, 60.0, 75.0)
    assert Outage.parse(" 2:0.5-1.5 ") == Outage(2, 0.5, 1.5)
    for bad in ("3", "3:60", "x:1-2", "3:2-1", "0:1-2", "3:-1-2", "3:1-nan", "3:1-inf"):
        with pytest.raises(ImpairmentError):
            Outage.parse(bad)
    parser = argparse.ArgumentParser()
    add_outage_argument(parser)
    args = parser.parse_args(["--link-outage", "2:1-2", "--link-outage", "3:4-5"])
    assert args.link_outage == [Outage(2, 1.0, 2.0), Outage(3, 4.0, 5.0)]
    assert parser.parse_args([]).link_outage == []
    with pytest.raises(SystemExit):
        parser.parse_args(["--link-outage", "bogus"])


def test_outage_keeps_the_random_stream_aligned() -> None:
    """Outside the outage the same datagrams are lost as in a run without it."""

    def kept(outages: list[Outage]) -> list[int]:
        now = [0.0]
        tx, _ = make_filter_factory(ImpairmentConfig(loss=0.5), seed=4, outages=outages)(
            2, lambda: now[0]
        )
        out = []
        for k in range(100):
            now[0] = k * 0.1
            out.append(len(tx(k.to_bytes(2, "big"))))
        return out

    a, b = kept([]), kept([Outage(2, 3.0, 5.0)])
    assert a[:30] == b[:30] and a[50:] == b[50:]
    assert b[30:50] == [0] * 20
