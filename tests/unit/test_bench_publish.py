"""tools/bench_publish.py: every message of a period, on the ticks it leaves."""

from __future__ import annotations

from tools.bench_publish import bench


def test_the_benchmark_publishes_whole_periods_spread_only_for_a_big_fleet() -> None:
    small, big = bench(3, 2), bench(40, 2)
    assert small["messages_per_period"] == small["messages_first_tick"] == 4  # all at once
    assert big["messages_per_period"] == 41  # 40 states and the formation
    assert big["messages_first_tick"] == 20  # the first half; the rest on the next tick
    assert big["period_ms"] > 0.0 and big["worst_tick_ms"] > 0.0


def test_with_nobody_subscribed_the_benchmark_builds_no_message() -> None:
    unwatched = bench(40, 2, watched=False)
    assert unwatched["watched"] is False
    assert unwatched["messages_per_period"] == unwatched["messages_first_tick"] == 0
