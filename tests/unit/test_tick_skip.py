"""Real time and the vehicle clock: a manager far behind skips to the newest due tick."""

from __future__ import annotations

from mavform.running.manager import newest_due_tick


def test_on_time_or_a_little_late_the_tick_itself_runs() -> None:
    # 50 ms ticks, 0.5 s allowed: tick 20 (t = 1.0 s) run at 1.0, 1.3 and 1.5 s.
    for now_s in (1.0, 1.3, 1.5):
        assert newest_due_tick(20, now_s, 50, 0.5, 4000) == 20


def test_far_behind_it_skips_to_the_newest_tick_already_due() -> None:
    # Tick 20 due at 1.0 s but the clock reads 3.27 s: tick 65 (3.25 s) is the newest due.
    assert newest_due_tick(20, 3.27, 50, 0.5, 4000) == 65
    # Never past the end of the run, never backwards.
    assert newest_due_tick(20, 500.0, 50, 0.5, 4000) == 4000
    assert newest_due_tick(3990, 500.0, 50, 0.5, 4000) == 4000
