"""Unit tests of hosting at scale: short host names, the chosen layout, the CSV rate."""

from __future__ import annotations

import pytest

from mavform.running.options import RunOptions
from mavform.running.processes import host_name
from mavform.running.runner import (
    AUTO_ONE_HOST_MAX,
    AUTO_ONE_HOST_MAX_EXACT,
    choose_vehicles_per_process,
    cpu_cores,
    plan_layout,
    vehicle_groups,
)
from mavform.scenario.loader import parse_scenario
from mavform.scenario.shapes import FormationSpec, scenario_toml


def test_host_names_stay_short_and_distinct_for_any_fleet() -> None:
    # The old name listed every sysid: 101 vehicles gave a 300+ byte file name.
    groups = vehicle_groups(list(range(1, 254)), 0)
    assert host_name(groups[0]) == "vehicles-1-253-n253"
    assert len(host_name(groups[0]) + ".stderr.log") < 64
    many = vehicle_groups(list(range(1, 254)), 7)
    names = [host_name(g) for g in many]
    assert len(set(names)) == len(names)
    assert host_name([5]) == "vehicle-5"


@pytest.mark.parametrize(
    ("n", "cores", "want"),
    [
        (3, 2, 0),
        (AUTO_ONE_HOST_MAX_EXACT, 2, 0),
        (65, 2, 33),
        (101, 2, 51),
        (250, 2, 125),
        (250, 1, 0),
        (200, 4, 50),
    ],
)
def test_default_layout_from_fleet_size_and_cores(n: int, cores: int, want: int) -> None:
    assert choose_vehicles_per_process(n, cores) == want


@pytest.mark.parametrize("n", [65, 101, 250])
def test_real_time_and_pipelined_runs_keep_every_fleet_in_one_host(n: int) -> None:
    assert AUTO_ONE_HOST_MAX == 250  # MAVLink's vehicle sysids: every fleet
    assert choose_vehicles_per_process(n, 2, exact_loop=False) == 0
    assert choose_vehicles_per_process(n, 2, exact_loop=True) == (0 if n <= 64 else -(-n // 2))


def test_a_run_of_101_chooses_its_hosts_by_its_loop() -> None:
    scenario = parse_scenario(scenario_toml(FormationSpec("vee", 100)))
    assert plan_layout(scenario, RunOptions(pipeline=True)).hosts == 1
    assert plan_layout(scenario, RunOptions(lockstep=False)).hosts == 1
    assert (plan_layout(scenario, RunOptions()).hosts > 1) == (cpu_cores() > 1)


def test_plan_layout_states_what_it_chose() -> None:
    scenario = parse_scenario(scenario_toml(FormationSpec("vee", 200)))
    chosen = plan_layout(scenario, RunOptions())
    assert chosen.chosen and chosen.vehicles == 201
    assert chosen.hosts == (1 if chosen.cores <= 1 else chosen.cores)
    assert "201 UAVs" in chosen.describe() and "chosen" in chosen.describe()
    given = plan_layout(scenario, RunOptions(vehicles_per_process=10))
    assert (given.hosts, given.chosen) == (21, False)
    assert "--vehicles-per-process" in given.describe()
    respawn = plan_layout(scenario, RunOptions(respawn_lost=True))
    assert respawn.vehicles_per_process == 1 and respawn.hosts == 201


def test_tick_stats_in_lockstep_and_real_time() -> None:
    from mavform.running.runner import tick_stats

    lock = tick_stats([0.001] * 99 + [0.030], lockstep=True)
    assert lock["what"] == "tick wall duration" and lock["count"] == 100
    assert lock["p50_ms"] == 1.0 and lock["max_ms"] == 30.0 and "late_ticks" not in lock
    assert "skipped_ticks" not in lock
    real = tick_stats([0.0, 0.002, 0.060, 0.120], lockstep=False, skipped=7)
    assert real["what"] == "tick lateness" and real["late_ticks"] == 2
    assert real["skipped_ticks"] == 7
    assert tick_stats([], lockstep=True) == {"what": "none"}


def test_a_real_time_run_that_fell_behind_says_so_in_one_line(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from mavform.cli.main import _say_if_behind
    from mavform.running.runner import tick_stats

    on_time = tick_stats([0.001] * 400 + [0.06] * 20, lockstep=False)  # 4.8 % late
    _say_if_behind(on_time)
    _say_if_behind(tick_stats([0.2] * 50, lockstep=True))  # lockstep is never behind
    assert capsys.readouterr().err == ""
    _say_if_behind(tick_stats([0.001] * 300 + [0.2] * 100, lockstep=False, skipped=99))
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1
    assert err[0].startswith("mavform: fell behind real time: 99 of 499 ticks skipped, 100 of")
    _say_if_behind(tick_stats([0.001] * 90 + [0.06] * 10, lockstep=False))  # 10 % late
    assert "0 of 100 ticks skipped, 10 of the 100 flown" in capsys.readouterr().err
