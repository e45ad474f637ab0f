"""Unit tests of mavform.link.impairment: the deterministic link impairment model."""

from __future__ import annotations

import argparse
import itertools
import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mavform.link.impairment import (
    ImpairmentConfig,
    ImpairmentError,
    ImpairmentFilter,
    LinkImpairment,
    add_impairment_arguments,
    config_from_arguments,
    holds_lockstep_control,
    is_lockstep_control,
    make_filter_factory,
    make_link_filters,
    stream_id_for,
)

N = 4000
PERIOD_S = 0.01


def _tag(i: int) -> bytes:
    return i.to_bytes(4, "big")


def _run(link: LinkImpairment, n: int = N) -> list[tuple[float, int]]:
    """Submit n tagged datagrams every PERIOD_S, release each step, drain at the end."""
    out: list[tuple[float, int]] = []
    for i in range(n):
        t = i * PERIOD_S
        link.submit(t, _tag(i))
        out.extend((t, int.from_bytes(d, "big")) for d in link.release(t))
    t_end = n * PERIOD_S + 10.0
    out.extend((t_end, int.from_bytes(d, "big")) for d in link.release(t_end))
    return out


def _frame(msg: mavlink2.MAVLink_message, *, mavlink1: bool = False) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    return bytes(msg.pack(mav, force_mavlink1=mavlink1))


def test_perfect_link_is_identity() -> None:
    link = LinkImpairment(ImpairmentConfig(), seed=0, stream_id=1)
    out = _run(link, 500)
    assert [i for _, i in out] == list(range(500))
    assert all(t == i * PERIOD_S for (t, i) in out)  # delivered at once


def test_same_seed_same_output_and_streams_differ() -> None:
    cfg = ImpairmentConfig(loss=0.2, delay_ms=100, jitter_ms=20, duplicate=0.05, reorder=0.05)
    a = _run(LinkImpairment(cfg, seed=7, stream_id=3))
    b = _run(LinkImpairment(cfg, seed=7, stream_id=3))
    c = _run(LinkImpairment(cfg, seed=7, stream_id=4))
    d = _run(LinkImpairment(cfg, seed=8, stream_id=3))
    assert a == b
    assert a != c
    assert a != d


def test_loss_rate_matches_configuration() -> None:
    link = LinkImpairment(ImpairmentConfig(loss=0.2), seed=1, stream_id=0)
    out = _run(link)
    lost = 1.0 - len(out) / N
    # binomial sd at N=4000 is 0.0063; 5 sd
    assert abs(lost - 0.2) < 0.032
    assert link.stats().dropped == N - len(out)


def test_delay_and_jitter_bounds() -> None:
    cfg = ImpairmentConfig(delay_ms=100, jitter_ms=20)
    link = LinkImpairment(cfg, seed=2, stream_id=0)
    sent = {}
    delays = []
    for i in range(N):
        t = i * PERIOD_S
        sent[i] = t
        link.submit(t, _tag(i))
        # release on a fine grid to measure the delay closely
        for d in link.release(t):
            delays.append(t - sent[int.from_bytes(d, "big")])
    assert len(delays) > N * 0.9
    # release grid is 10 ms, FIFO clamp can add a little; lower bound is strict
    assert min(delays) >= 0.080 - 1e-9
    assert max(delays) <= 0.120 + PERIOD_S + 1e-9
    mean = sum(delays) / len(delays)
    assert abs(mean - 0.100) < 0.012


def test_jitter_alone_keeps_order() -> None:
    link = LinkImpairment(ImpairmentConfig(delay_ms=50, jitter_ms=45), seed=3, stream_id=0)
    ids = [i for _, i in _run(link)]
    assert ids == sorted(ids)
    assert len(ids) == N


def test_duplication_rate() -> None:
    link = LinkImpairment(ImpairmentConfig(duplicate=0.1), seed=4, stream_id=0)
    ids = [i for _, i in _run(link)]
    extra = len(ids) - len(set(ids))
    assert abs(extra / N - 0.1) < 0.025
    assert set(ids) == set(range(N))


def test_reorder_rate_counts_adjacent_swaps() -> None:
    link = LinkImpairment(ImpairmentConfig(reorder=0.05, delay_ms=30), seed=5, stream_id=0)
    ids = [i for _, i in _run(link)]
    assert sorted(ids) == list(range(N))  # nothing lost, nothing duplicated
    inversions = sum(1 for a, b in itertools.pairwise(ids) if a > b)
    assert inversions > 0
    assert abs(inversions / N - 0.05) < 0.02
    # displacement bounded: a reordered datagram only lets its successor pass
    assert max(abs(pos - i) for pos, i in enumerate(ids)) <= 10


def test_reordered_datagram_released_after_hold_when_alone() -> None:
    link = LinkImpairment(ImpairmentConfig(reorder=1.0, reorder_hold_ms=200), seed=0)
    link.submit(0.0, b"x")
    assert link.release(0.1) == []
    assert link.release(0.2) == [b"x"]
    assert link.pending == 0
    assert link.next_due_s() is None


def test_time_must_not_go_backwards_or_be_nan() -> None:
    link = LinkImpairment(ImpairmentConfig(), seed=0)
    link.submit(1.0, b"a")
    with pytest.raises(ImpairmentError):
        link.submit(0.5, b"b")
    with pytest.raises(ImpairmentError):
        link.release(math.nan)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"loss": -0.1},
        {"loss": 1.5},
        {"duplicate": math.nan},
        {"reorder": 2},
        {"delay_ms": -1},
        {"jitter_ms": math.inf},
        {"reorder_hold_ms": math.nan},
    ],
)
def test_config_rejects_bad_values(kwargs: dict[str, float]) -> None:
    with pytest.raises(ImpairmentError, match=next(iter(kwargs))):
        ImpairmentConfig(**kwargs)


def test_config_parsing() -> None:
    cfg = ImpairmentConfig.parse("loss=0.2, delay_ms=100,jitter-ms=20")
    assert cfg == ImpairmentConfig(loss=0.2, delay_ms=100.0, jitter_ms=20.0)
    assert ImpairmentConfig.parse("") == ImpairmentConfig()
    assert ImpairmentConfig.parse("").is_perfect
    with pytest.raises(ImpairmentError, match="lose"):
        ImpairmentConfig.parse("lose=0.2")
    with pytest.raises(ImpairmentError, match="loss"):
        ImpairmentConfig.parse("loss=lots")
    with pytest.raises(ImpairmentError):
        ImpairmentConfig.parse("loss")
    assert ImpairmentConfig.from_values({"loss": "0.5", "delay_ms": None}).loss == 0.5


def test_argparse_flags() -> None:
    parser = argparse.ArgumentParser()
    add_impairment_arguments(parser)
    args = parser.parse_args(["--link-loss", "0.2", "--link-delay-ms", "100"])
    cfg = config_from_arguments(args)
    assert cfg == ImpairmentConfig(loss=0.2, delay_ms=100.0)
    assert config_from_arguments(parser.parse_args([])).is_perfect


def test_is_lockstep_control_on_real_frames() -> None:
    step = _frame(mavlink2.MAVLink_system_time_message(0, 1234))
    zero = _frame(mavlink2.MAVLink_system_time_message(0, 0))  # payload truncated to 1 byte
    gcs = _frame(mavlink2.MAVLink_system_time_message(1_700_000_000_000_000, 1234))
    small = _frame(mavlink2.MAVLink_system_time_message(1, 0))  # truncated, non-zero
    hb = _frame(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    v1 = _frame(mavlink2.MAVLink_system_time_message(0, 50), mavlink1=True)
    assert zero[1] < 12  # the truncation this check must survive
    assert is_lockstep_control(step)
    assert is_lockstep_control(zero)
    assert is_lockstep_control(v1)
    assert not is_lockstep_control(gcs)
    assert not is_lockstep_control(small)
    assert not is_lockstep_control(hb)
    for junk in (b"", b"\xfd", step[:8], step[: len(step) - 3], b"\x00" * 20):
        assert not is_lockstep_control(junk)


def test_filter_bypasses_lockstep_and_keeps_order() -> None:
    now = [0.0]
    tx, rx = make_link_filters(
        ImpairmentConfig(loss=1.0),
        ImpairmentConfig(delay_ms=100),
        seed=0,
        sysid=2,
        now_s=lambda: now[0],
    )
    step = _frame(mavlink2.MAVLink_system_time_message(0, 0))
    # total uplink loss: everything dropped except the lockstep clock
    assert tx(b"setpoint") == []
    assert tx(step) == [step]
    assert tx.stats().bypassed == 1 and tx.stats().dropped == 1
    # delayed downlink: a datagram due before a step comes out before it
    assert rx(b"telemetry") == []
    now[0] = 0.1
    assert rx(step) == [b"telemetry", step]
    assert rx.poll() == []


def test_filter_poll_releases_without_traffic() -> None:
    now = [0.0]
    f = ImpairmentFilter(LinkImpairment(ImpairmentConfig(delay_ms=50), seed=0), lambda: now[0])
    assert f(b"a") == []
    now[0] = 0.04
    assert f.poll() == []
    now[0] = 0.05
    assert f.poll() == [b"a"]


def test_stream_ids_distinct() -> None:
    ids = {stream_id_for(s, d) for s in range(1, 50) for d in ("uplink", "downlink")}
    assert len(ids) == 98
    with pytest.raises(ImpairmentError):
        stream_id_for(1, "sideways")  # type: ignore[arg-type]


def test_batched_datagram_with_lockstep_frame_bypasses() -> None:
    hb = _frame(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    step = _frame(mavlink2.MAVLink_system_time_message(0, 20))
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.signing.secret_key = bytes(32)
    mav.signing.sign_outgoing = True
    signed_hb = bytes(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav))
    assert holds_lockstep_control(hb + signed_hb + step)
    assert not holds_lockstep_control(hb + signed_hb + hb)
    assert not holds_lockstep_control(hb + b"junk" + step)  # walk stops at junk
    now = [0.0]
    f = ImpairmentFilter(LinkImpairment(ImpairmentConfig(loss=1.0), seed=0), lambda: now[0])
    # the batch around the clock is radio traffic: lost; only the clock frame passes
    assert f(hb + step) == [step]


def test_filter_factory_gives_independent_pairs_per_vehicle() -> None:
    factory = make_filter_factory(ImpairmentConfig(loss=0.5), seed=3)
    now = [0.0]
    pairs = {sysid: factory(sysid, lambda: now[0]) for sysid in (1, 2)}
    kept = {sysid: [len(tx(_tag(i))) for i in range(200)] for sysid, (tx, _rx) in pairs.items()}
    assert kept[1] != kept[2]
    again = make_filter_factory(ImpairmentConfig(loss=0.5), seed=3)(1, lambda: now[0])[0]
    assert [len(again(_tag(i))) for i in range(200)] == kept[1]
