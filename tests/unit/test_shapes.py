"""Unit tests of mavform.scenario.shapes, feasibility and ``mavform scenario new``."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from mavform.cli.main import main
from mavform.scenario import feasibility
from mavform.scenario.loader import ScenarioError, load_scenario, parse_scenario
from mavform.scenario.shapes import (
    SHAPES,
    FormationSpec,
    assign_leaders,
    scenario_toml,
    shape_offsets,
)


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("n", [1, 2, 11, 100, 249])
def test_every_shape_writes_a_valid_scenario_with_distinct_slots(shape: str, n: int) -> None:
    scenario = parse_scenario(scenario_toml(FormationSpec(shape, n, spacing_m=120.0)))
    assert len(scenario.followers) == n
    assert len(set(scenario.sysids)) == n + 1
    assert 254 not in scenario.sysids and 255 not in scenario.sysids
    spots = {(f.start.north_m, f.start.east_m) for f in scenario.followers} | {(0.0, 0.0)}
    assert len(spots) == n + 1  # nobody on top of anybody
    nearest = min(math.dist(a, b) for a in spots for b in spots if a != b)
    assert nearest >= 120.0 - 1e-9


def test_the_paper_triangle_is_the_vee_of_two() -> None:
    assert shape_offsets("vee", 2, 100.0) == [(-100.0, -100.0), (-100.0, 100.0)]


def test_trees_respect_the_fan_out_and_slots_add_up_to_the_shape() -> None:
    offsets = shape_offsets("grid", 60, 100.0)
    placed = assign_leaders(offsets, list(range(2, 62)), 1, 3)
    led: dict[int, int] = {}
    for p in placed:
        led[p.leader] = led.get(p.leader, 0) + 1
    assert max(led.values()) <= 3
    assert len([p for p in placed if p.leader == 1]) == 3
    where = {1: (0.0, 0.0)} | {p.sysid: (p.north_m, p.east_m) for p in placed}
    for p in placed:  # slot = offset from its own leader (all heading north at t = 0)
        ln, le = where[p.leader]
        assert p.forward_m == pytest.approx(p.north_m - ln)
        assert p.lateral_m == pytest.approx(p.east_m - le)
    scenario = parse_scenario(scenario_toml(FormationSpec("grid", 60, 100.0, fan_out=3)))
    assert {f.leader for f in scenario.followers} != {1}


def test_slot_needs_match_the_circle_radius() -> None:
    # Straight-ahead root in a right turn: centre 1146 m to the right.
    omega = math.radians(0.5)
    r = 10.0 / omega
    needs = feasibility.slot_needs(1, 10.0, omega, [(2, 1, -100.0, -100.0), (3, 1, -100.0, 100.0)])
    assert needs[0].radius_m == pytest.approx(math.hypot(100.0, r + 100.0))
    assert needs[1].speed_mps == pytest.approx(omega * math.hypot(100.0, r - 100.0))
    # A chain: 3 follows 2, which sits on the root's circle a quarter turn back.
    chain = feasibility.slot_needs(1, 10.0, omega, [(2, 1, 0.0, 0.0), (3, 2, 0.0, -50.0)])
    assert chain[1].radius_m == pytest.approx(r + 50.0)


def test_the_loader_refuses_an_infeasible_slot_naming_its_key_and_speed() -> None:
    text = scenario_toml(FormationSpec("vee", 100, 120.0, turn_rate_dps=0.5, slot_check="warn"))
    accepted = parse_scenario(text)
    assert accepted.warnings and "needs" in accepted.warnings[0]
    refused = text.replace('slot_check = "warn"\n', "")
    with pytest.raises(ScenarioError, match=r"follower\[\d+\]\.slot: needs [\d.]+ m/s"):
        parse_scenario(refused)
    off = text.replace('slot_check = "warn"', 'slot_check = "off"')
    assert parse_scenario(off).warnings == ()
    with pytest.raises(ScenarioError, match=r"scenario\.slot_check"):
        parse_scenario(text.replace('"warn"', '"maybe"'))


def test_the_bank_limit_is_checked_too() -> None:
    need = feasibility.SlotNeed(2, 0, 15.0, 40.0, 100.0)
    (verdict,) = feasibility.judge([need], (5.0, 20.0), 30.0)
    assert not verdict.feasible and "bank" in verdict.problem


def test_bundled_scenarios_are_feasible_without_warnings() -> None:
    for name in ("paper-s1", "paper-s2", "threat-obstacle", "threat-fault"):
        assert load_scenario(name).warnings == ()


def test_cli_writes_a_file_and_refuses_bad_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "v.toml"
    assert main(["scenario", "new", "vee", "-n", "30", "--out", str(out)]) == 0
    assert len(load_scenario(out).followers) == 30
    assert main(["scenario", "new", "vee", "-n", "30", "--out", str(out)]) == 2
    assert main(["scenario", "new", "vee", "-n", "300"]) == 2
    assert main(["scenario", "new", "vee", "-n", "200", "--turn-rate-dps", "1"]) == 2
    err = capsys.readouterr().err
    assert "exists" in err and "1..249" in err and "needs" in err
    assert "Traceback" not in err
