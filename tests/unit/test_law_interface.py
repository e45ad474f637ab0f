"""The outer-loop law contract: a user's class in place of the paper's law.

A scenario names the class (``[law] class = "module:Class"``); the
controller wrapping it checks every tick's commands, fills in the leader's
arc, and measures e_f, e_l itself the way the paper's controller does, so
the metrics of both laws compare. No sockets: in-process runs only.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import textwrap
import types
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import pytest

from mavform.laws.controller import ControllerError, FormationController
from mavform.laws.interface import (
    LawDiagnostics,
    LawError,
    LawOutput,
    UserLawController,
    load_law_class,
    make_controller,
)
from mavform.laws.signals import Obstacle, VehicleState, VelocityCommand
from mavform.running.inprocess import run_inprocess
from mavform.scenario.loader import (
    LawConfig,
    Scenario,
    ScenarioError,
    load_scenario,
    parse_scenario,
    read_scenario_text,
)
from mavform.scenario.shapes import FormationSpec, scenario_toml


class Hold:
    """Every follower flies its leader's speed and turn rate (no feedback at all)."""

    last: Hold | None = None
    """The latest instance built (a run builds its own)."""

    def __init__(self, scenario: Scenario, params: Mapping[str, Any]) -> None:
        self.scenario = scenario
        self.params = dict(params)
        self.calls: list[tuple[float, frozenset[int], int]] = []
        self.slots: dict[int, tuple[float, float]] = {}
        Hold.last = self

    def step(
        self, t_s: float, states: Mapping[int, VehicleState], obstacles: Sequence[Obstacle]
    ) -> LawOutput:
        self.calls.append((t_s, frozenset(states), len(obstacles)))
        lead = self.scenario.leader
        out = {
            f.sysid: VelocityCommand(f.sysid, lead.speed_mps, lead.turn_rate_rps)
            for f in self.scenario.followers
            if f.sysid in states
        }
        diags = {
            f.sysid: LawDiagnostics(avoidance_active=t_s > 5.0, against="x")
            for f in self.scenario.followers
        }
        return LawOutput(out, diags)

    def set_slot(self, sysid: int, forward_m: float, lateral_m: float) -> None:
        self.slots[sysid] = (forward_m, lateral_m)


class Broken(Hold):
    """Breaks the contract in the way ``params["how"]`` says, from t = 1 s."""

    def step(self, t_s, states, obstacles):  # type: ignore[no-untyped-def]
        good = super().step(t_s, states, obstacles)
        if t_s < 1.0:
            return good
        how = self.params["how"]
        cmds = dict(good.commands)
        if how == "missing":
            cmds.pop(3)
        elif how == "nan":
            cmds[3] = VelocityCommand(3, math.nan, 0.0)
        elif how == "unknown":
            cmds[99] = VelocityCommand(99, 10.0, 0.0)
        elif how == "type":
            return [1, 2]
        elif how == "raise":
            raise RuntimeError("the user's law fell over")
        return LawOutput(cmds)


@pytest.fixture
def user_module() -> Iterator[str]:
    """An importable module ``mavform_test_laws`` holding the laws above."""
    module = types.ModuleType("mavform_test_laws")
    module.Hold = Hold  # type: ignore[attr-defined]
    module.Broken = Broken  # type: ignore[attr-defined]
    module.NotALaw = type("NotALaw", (), {})  # type: ignore[attr-defined]
    sys.modules["mavform_test_laws"] = module
    try:
        yield "mavform_test_laws"
    finally:
        del sys.modules["mavform_test_laws"]


def scenario_with(
    law: str, params: Mapping[str, Any] | None = None, duration_s: float = 10.0
) -> Scenario:
    """paper-s1 for ``duration_s``, the leader on a straight line, flown by ``law``."""
    s = load_scenario("paper-s1")
    s = dataclasses.replace(
        s,
        info=dataclasses.replace(s.info, duration_s=duration_s),
        leader=dataclasses.replace(s.leader, turn_rate_dps=0.0),
    )
    return dataclasses.replace(s, law=LawConfig(law, tuple((params or {}).items())))


def test_the_scenario_file_names_the_law_and_its_parameters() -> None:
    text = read_scenario_text("paper-s1")[0] + textwrap.dedent(
        """
        [law]
        class = "my_pkg.laws:Mine"
        [law.params]
        k_p = 0.3
        gains = [1, 2]
        """
    )
    s = parse_scenario(text)
    assert s.law.class_path == "my_pkg.laws:Mine" and not s.law.is_paper
    assert dict(s.law.params) == {"k_p": 0.3, "gains": [1, 2]}
    assert load_scenario("paper-s1").law.is_paper
    for bad, message in [
        ('class = "mine"', 'law.class: expected "paper" or "module:Class"'),
        ('class = "a b:C"', 'law.class: expected "paper" or "module:Class"'),
        ("klass = 1", "law.klass: unknown key"),
        ('class = "paper"\n[law.params]\nk = 1', "law.params: the paper's law takes its gains"),
    ]:
        with pytest.raises(ScenarioError) as info:
            parse_scenario(read_scenario_text("paper-s1")[0] + "\n[law]\n" + bad + "\n")
        assert str(info.value).startswith(message)


def test_the_paper_law_is_the_default_controller() -> None:
    assert isinstance(make_controller(load_scenario("paper-s1")), FormationController)


def test_a_user_law_flies_in_process_with_its_params(user_module: str) -> None:
    s = scenario_with(f"{user_module}:Hold", {"k": 1.5})
    controller = make_controller(s)
    assert isinstance(controller, UserLawController)
    built = controller.law
    assert isinstance(built, Hold) and built.params == {"k": 1.5}
    result = run_inprocess(s)
    # Same geometry as the paper's controller: at t = 0 both measure e_f = D (10 m).
    paper = run_inprocess(dataclasses.replace(s, law=LawConfig()))
    first = [r for r in result.rows if r.time_s == 0.0 and r.role == "follower"]
    first_paper = [r for r in paper.rows if r.time_s == 0.0 and r.role == "follower"]
    assert [(r.e_f_m, r.e_l_m) for r in first] == [(r.e_f_m, r.e_l_m) for r in first_paper]
    assert first[0].e_f_m == pytest.approx(10.0)
    # Without feedback the 10 m never closes; the paper's law closes it.
    assert result.metrics["followers"]["2"]["final_e_f_m"] == pytest.approx(10.0, abs=0.1)
    assert abs(paper.metrics["followers"]["2"]["final_e_f_m"]) < 7.0
    # The law saw every member, dead-reckoned to each tick; the leader was filled in.
    law = Hold.last
    assert law is not None
    t0, members, n_obstacles = law.calls[0]
    assert t0 == 0.0 and members == {1, 2, 3} and n_obstacles == 1
    assert len(law.calls) == 201
    assert {r.v_cmd_mps for r in result.rows if r.sysid == 1} == {s.leader.speed_mps}
    assert any(r.avoiding for r in result.rows if r.time_s > 5.0)


@pytest.mark.parametrize(
    ("how", "message"),
    [
        ("missing", "no command for follower 3"),
        ("nan", "non-finite command for 3: nan m/s, 0.0 rad/s"),
        ("unknown", "command for unknown 99"),
        ("type", "step returned list, expected LawOutput or {sysid: VelocityCommand}"),
    ],
)
def test_a_law_that_breaks_the_contract_is_stopped_naming_it(
    user_module: str, how: str, message: str
) -> None:
    s = scenario_with(f"{user_module}:Broken", {"how": how})
    with pytest.raises(LawError) as info:
        run_inprocess(s)
    assert str(info.value) == f"law {user_module}:Broken at t = 1.000 s: {message}"


def test_laws_that_cannot_be_built_say_why(user_module: str) -> None:
    cases = [
        ("no_such_mod:Law", "law.class: cannot import 'no_such_mod': ModuleNotFoundError"),
        (f"{user_module}:Missing", f"law.class: module '{user_module}' has no class 'Missing'"),
        (f"{user_module}:NotALaw", f"law.class: {user_module}:NotALaw has no step("),
    ]
    for path, message in cases:
        with pytest.raises(LawError) as info:
            load_law_class(path)
        assert str(info.value).startswith(message)

    class Picky(Hold):
        def __init__(self, scenario: Scenario, params: Mapping[str, Any]) -> None:
            raise ValueError("k_p must be positive")

    sys.modules[user_module].Picky = Picky  # type: ignore[attr-defined]
    with pytest.raises(LawError, match=r"law.class: .*Picky\(scenario, \{\}\) failed: ValueError"):
        make_controller(scenario_with(f"{user_module}:Picky"))


def test_slots_go_to_the_law_or_are_refused(user_module: str) -> None:
    controller = make_controller(scenario_with(f"{user_module}:Hold"))
    controller.set_slot(2, -50.0, -60.0)
    assert controller.slot_of(2) == (-50.0, -60.0)
    assert controller.law.slots == {2: (-50.0, -60.0)}  # type: ignore[attr-defined]
    with pytest.raises(ControllerError):
        controller.set_slot(1, 0.0, 0.0)  # the leader has no slot
    with pytest.raises(ControllerError):
        controller.set_slot(2, math.inf, 0.0)

    class NoSlots:
        def __init__(self, scenario: Scenario, params: Mapping[str, Any]) -> None:
            pass

        def step(self, t_s, states, obstacles):  # type: ignore[no-untyped-def]
            return {}

    wrapped = UserLawController(
        scenario_with("paper"), NoSlots(scenario_with("paper"), {}), "x:NoSlots"
    )
    with pytest.raises(ControllerError, match="does not take slot changes"):
        wrapped.set_slot(2, 0.0, 0.0)
    wrapped.reset_follower(2)  # optional: nothing to reset


def test_closest_distances_of_a_big_fleet_are_the_loop_over_members_and_traffic() -> None:
    # 40 UAVs and 2 obstacles (beyond the loop's size: the k-d tree); one follower 3 m
    # from an obstacle, two followers 4 m apart, one follower without a state.
    scenario = dataclasses.replace(
        parse_scenario(scenario_toml(FormationSpec("grid", 39))),
        law=LawConfig(class_path="x:Hold"),
    )
    wrapped = UserLawController(scenario, Hold(scenario, {}), "x:Hold")
    states = {
        sid: VehicleState(sid, 0.0, 120.0 * (k // 8), 120.0 * (k % 8), -100.0, 0.0, 0.0, 0.0, 0.0)
        for k, sid in enumerate(scenario.sysids)
    }
    a, b, c, gone = (f.sysid for f in scenario.followers[3:7])
    states[b] = dataclasses.replace(states[a], sysid=b, north_m=states[a].north_m + 4.0)
    del states[gone]
    traffic = [
        Obstacle("t1", "traffic", states[c].north_m, states[c].east_m + 3.0),
        Obstacle("t2", "traffic", -5000.0, 0.0),
    ]
    out = wrapped.step(0.0, states, traffic)
    pts = {sid: (s.north_m, s.east_m) for sid, s in states.items()}
    for f in scenario.followers:
        d = out.diagnostics[f.sysid]
        if f.sysid == gone:
            assert d.status == "no_state" and d.closest_m == math.inf
            continue
        own = pts[f.sysid]
        others = [p for sid, p in pts.items() if sid != f.sysid]
        others += [(o.north_m, o.east_m) for o in traffic]
        assert d.closest_m == min(math.hypot(n - own[0], e - own[1]) for n, e in others)
    assert out.diagnostics[a].closest_m == out.diagnostics[b].closest_m == 4.0
    assert out.diagnostics[c].closest_m == 3.0
