"""The set-up kept out of the collector's full passes while a flight runs (mavlayer.heap)."""

from __future__ import annotations

import dataclasses
import gc
import weakref
from pathlib import Path

import pytest

from mavform.running.inprocess import run_inprocess
from mavform.running.options import RunOptions
from mavform.running.runner import run_scenario
from mavform.scenario.loader import load_scenario
from mavlayer.heap import frozen_setup


class _Node:
    """An object in a reference cycle (only the cyclic collector frees it)."""

    def __init__(self) -> None:
        self.me = self


def _cycle() -> weakref.ref[_Node]:
    return weakref.ref(_Node())


def test_the_set_up_is_left_alone_within_the_block_and_given_back_after_it() -> None:
    assert gc.get_freeze_count() == 0
    kept = _Node()  # made before the flight (held, so no collection can take it early)
    old = weakref.ref(kept)
    with frozen_setup():
        assert gc.get_freeze_count() > 0
        del kept  # garbage now, but frozen
        new = _cycle()  # garbage made in the flight
        gc.collect()
        assert new() is None  # collected as usual
        assert old() is not None  # frozen: not even looked at
    assert gc.get_freeze_count() == 0
    gc.collect()
    assert old() is None  # given back, then freed


def test_an_error_in_the_flight_gives_the_objects_back() -> None:
    with pytest.raises(RuntimeError), frozen_setup():
        raise RuntimeError("the flight failed")
    assert gc.get_freeze_count() == 0


def _short(seconds: float):  # type: ignore[no-untyped-def]
    sc = load_scenario("paper-s1")
    return dataclasses.replace(sc, info=dataclasses.replace(sc.info, duration_s=seconds))


def test_the_in_process_flight_runs_frozen_and_ends_unfrozen() -> None:
    seen: list[int] = []

    def tick() -> bool:
        seen.append(gc.get_freeze_count())
        return False

    run_inprocess(_short(1.0), should_stop=tick)
    assert len(seen) == 21 and min(seen) > 0
    assert gc.get_freeze_count() == 0


def test_the_managers_flight_runs_frozen_and_ends_unfrozen(tmp_path: Path) -> None:
    seen: list[int] = []

    def tick() -> bool:
        seen.append(gc.get_freeze_count())
        return False

    options = RunOptions(make_plots=False, tlogs=False, duration_s=1.0)
    run_scenario(load_scenario("paper-s1"), tmp_path / "run", options, should_stop=tick)
    assert len(seen) >= 20 and min(seen) > 0
    assert gc.get_freeze_count() == 0
