"""Spin, then block (mavlayer.spin): the guard's looks, the bounded spin, the run's choice.

The waits run on a fake clock that advances a fixed step per reading and a
fake poller that answers from a script, so every loop here is bounded by
count and no test reads the wall clock.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from mavform.running.options import RunOptions
from mavform.running.runner import choose_spin, run_processes
from mavform.scenario.loader import load_scenario
from mavlayer.spin import (
    FREE_LOOKS,
    LOOK_AFTER_S,
    SPIN_BUDGET_S,
    SpinGuard,
    SpinWait,
    runnable_tasks,
)

STEP_S = 10e-6
"""The fake clock's advance per reading."""


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        self.t += STEP_S
        return self.t


class ScriptedPoller:
    """poll(0) answers empty until the ``ready_after``-th zero-timeout call; logs calls."""

    def __init__(self, ready_after: int | None) -> None:
        self.ready_after = ready_after
        self.zero_calls = 0
        self.blocking: list[float] = []

    def poll(self, timeout: float | None = None, /) -> list[tuple[int, int]]:
        if timeout == 0:
            self.zero_calls += 1
            if self.ready_after is not None and self.zero_calls >= self.ready_after:
                return [(7, 1)]
            return []
        self.blocking.append(float(timeout or 0.0))
        return [(7, 1)]


def counts(values: list[int | None]) -> Iterator[int | None]:
    yield from values


def guard_of(values: list[int | None], cores: int = 2, look_every: int = 1) -> SpinGuard:
    it = counts(values)
    return SpinGuard(cores, lambda: next(it), look_every=look_every)


# -- runnable tasks -----------------------------------------------------------------------


def test_runnable_tasks_reads_the_fourth_field_and_is_none_where_unknown(tmp_path: Path) -> None:
    path = tmp_path / "loadavg"
    path.write_text("0.83 0.59 0.95 3/116 7040\n", encoding="ascii")
    assert runnable_tasks(path) == 3
    path.write_text("garbage\n", encoding="ascii")
    assert runnable_tasks(path) is None
    assert runnable_tasks(tmp_path / "absent") is None
    # This machine's own file, where there is one, gives a count that includes the reader.
    here = runnable_tasks()
    assert here is None or here >= 1


# -- the guard --------------------------------------------------------------------------------


def test_a_busy_look_stops_spinning_and_free_looks_in_a_row_start_it_again() -> None:
    guard = guard_of([3, 2] + [2] * FREE_LOOKS)
    assert guard.spinning  # starts free
    assert guard.start_wait()  # a look is due
    assert guard.look() is False  # 3 runnable on 2 cores
    assert (guard.looks, guard.busy_looks) == (1, 1)
    for k in range(FREE_LOOKS):
        guard.start_wait()
        assert guard.look() is (k == FREE_LOOKS - 1)
    assert guard.spinning and guard.busy_looks == 1


def test_an_unknown_count_leaves_the_static_rule_standing() -> None:
    guard = guard_of([None, None])
    guard.start_wait()
    assert guard.look() is True
    assert guard.busy_looks == 0


def test_a_look_is_due_every_n_waits_and_stays_due_until_taken() -> None:
    guard = guard_of([2, 2], look_every=4)
    due = [guard.start_wait() for _ in range(4)]
    assert due == [True, True, True, True]  # the first look was never taken: still due
    guard.look()
    assert guard.start_wait() is True  # the fifth wait: the next look is due
    guard.look()
    assert [guard.start_wait() for _ in range(3)] == [False, False, False]


def test_guard_refuses_nonsense() -> None:
    with pytest.raises(ValueError, match=">= 1"):
        SpinGuard(0)
    with pytest.raises(ValueError, match="> 0 s"):
        SpinWait(0.0, SpinGuard(2), FakeClock())


# -- the wait ---------------------------------------------------------------------------------


def test_a_spin_that_sees_the_datagram_never_blocks() -> None:
    wait = SpinWait(SPIN_BUDGET_S, guard_of([2]), FakeClock())
    poller = ScriptedPoller(ready_after=3)
    assert wait.poll(poller, 2000.0) == [(7, 1)]
    assert poller.blocking == [] and poller.zero_calls == 3
    assert wait.counters.as_dict() == {"waits": 1, "spun": 1, "caught": 1}


def test_a_spin_that_runs_out_blocks_for_the_rest_of_the_timeout() -> None:
    clock = FakeClock()
    wait = SpinWait(SPIN_BUDGET_S, guard_of([2]), clock)
    poller = ScriptedPoller(ready_after=None)
    assert wait.poll(poller, 50.0) == [(7, 1)]
    spins = poller.zero_calls
    # Bounded by the budget: one zero-timeout poll per two clock readings.
    assert SPIN_BUDGET_S / (2 * STEP_S) - 2 <= spins <= SPIN_BUDGET_S / STEP_S + 2
    assert len(poller.blocking) == 1
    assert 50.0 - SPIN_BUDGET_S * 1000.0 - 0.05 <= poller.blocking[0] < 50.0 - 1.9
    assert wait.counters.as_dict() == {"waits": 1, "spun": 1, "caught": 0}


def test_a_busy_machine_blocks_after_the_look() -> None:
    wait = SpinWait(SPIN_BUDGET_S, guard_of([3], look_every=16), FakeClock())
    poller = ScriptedPoller(ready_after=None)
    wait.poll(poller, 50.0)  # spins until its look, 50 us in, finds 3 runnable: blocks
    assert poller.zero_calls <= LOOK_AFTER_S / STEP_S + 2
    assert not wait.guard.spinning
    zero_before = poller.zero_calls
    wait.poll(poller, 50.0)  # no look due (every 16 waits): blocks at once
    assert poller.zero_calls == zero_before
    assert wait.counters.as_dict() == {"waits": 2, "spun": 1, "caught": 0}
    assert len(poller.blocking) == 2


def test_a_zero_timeout_is_one_poll() -> None:
    wait = SpinWait(SPIN_BUDGET_S, guard_of([2]), FakeClock())
    poller = ScriptedPoller(ready_after=None)
    assert wait.poll(poller, 0.0) == []
    assert poller.zero_calls == 1 and poller.blocking == []


# -- the run's choice --------------------------------------------------------------------------


def test_auto_spins_when_the_runs_processes_fit_the_cores() -> None:
    s1 = load_scenario("paper-s1")  # obstacles: flown in the host, no process of their own
    groups = [list(s1.sysids)]
    assert run_processes(s1, RunOptions(), groups, traffic_host=0) == 2
    assert run_processes(s1, RunOptions(), groups, traffic_host=None) == 3
    assert run_processes(s1, RunOptions(rows_process=True), groups, traffic_host=0) == 3
    auto = choose_spin(RunOptions(), processes=2, cores=2)
    assert auto.spin and auto.budget_s == SPIN_BUDGET_S
    assert auto.describe() == (
        "lockstep waits: spin, then block, while a core is free (2 process(es) on 2 cores)"
    )
    assert not choose_spin(RunOptions(), processes=3, cores=2).spin
    assert choose_spin(RunOptions(lockstep_spin="on"), processes=3, cores=2).spin
    off = choose_spin(RunOptions(lockstep_spin="off"), processes=2, cores=2)
    assert not off.spin and off.budget_s == 0.0
    assert off.describe() == "lockstep waits: block (--lockstep-spin off)"
    assert not choose_spin(RunOptions(lockstep=False), processes=1, cores=2).spin
    assert off.as_metrics(None) == {
        "spin": False,
        "mode": "off",
        "processes": 2,
        "cores": 2,
        "budget_us": 0.0,
    }
