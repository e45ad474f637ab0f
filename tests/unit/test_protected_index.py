"""The protected law's neighbourhood (a k-d tree): the same commands, bit for bit, as every pair.

From ``neighbours.MEMBER_INDEX_MIN`` members each UAV looks only at the members
that can change its command (docs/scale-history.md, "The protected law's
neighbourhood"). These tests fly dense formations closed loop, with members
inside each other's d_max and d_safe and traffic crossing, once with the index
and once with every pair, and require every command and every diagnostic to be
identical at every tick.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from mavform.laws import neighbours
from mavform.laws.controller import FormationController
from mavform.scenario.loader import (
    FollowerConfig,
    LeaderConfig,
    ObstacleConfig,
    Scenario,
    ScenarioInfo,
    Slot,
    Start,
    load_scenario,
)
from tools.bench_controller import closed_loop


def dense_grid(n_followers: int, spacing_m: float, jitter_m: float, seed: int) -> Scenario:
    """Rows of 6 behind the leader (each row follows the one ahead), starts jittered."""
    rng = np.random.default_rng(seed)
    cols = 6
    followers = []
    for k in range(n_followers):
        row, col = divmod(k, cols)
        lateral = (col - (cols - 1) / 2.0) * spacing_m
        sysid = 2 + k
        leader = 1 if row == 0 else sysid - cols
        start = Start(
            north_m=-spacing_m * (row + 1) + float(rng.uniform(-jitter_m, jitter_m)),
            east_m=lateral + float(rng.uniform(-jitter_m, jitter_m)),
            heading_deg=float(rng.uniform(-25.0, 25.0)),
        )
        slot = Slot(-spacing_m, lateral if row == 0 else 0.0)
        followers.append(FollowerConfig(sysid, leader, start, slot))
    obstacles = (
        ObstacleConfig(north_m=-150.0, east_m=-900.0, north_mps=0.0, east_mps=16.0),
        ObstacleConfig(north_m=700.0, east_m=100.0, north_mps=-14.0, east_mps=0.0),
    )
    return Scenario(
        info=ScenarioInfo(name=f"dense-{n_followers}", duration_s=60.0),
        leader=LeaderConfig(1, Start(0.0, 0.0), speed_mps=10.0, turn_rate_dps=1.0),
        followers=tuple(followers),
        obstacles=obstacles,
    ).with_law("protected")


def fly(
    scenario: Scenario,
    index_min: int,
    ticks: int,
    bound_skip: bool = True,
    looked: list[int] | None = None,
) -> tuple[list[tuple], int]:
    """Closed loop on the unicycle model: every tick's commands and diagnostics; pairs seen.

    ``bound_skip``: the filter's lower bound on (SafetyFilter.bound_skip); ``looked``
    gets one count per nominal look-ahead: the obstacles it looked at."""
    ctl = FormationController(scenario)
    law = ctl._protected
    assert law is not None
    law.index_min_members = index_min
    law.safety.bound_skip = bound_skip
    if looked is not None:
        inner = law.safety._separation_one

        def counted(g: Any, *args: Any) -> Any:
            looked.append(len(g.lists[0]))
            return inner(g, *args)

        law.safety._separation_one = counted  # type: ignore[method-assign]
    sysids = scenario.sysids
    record: list[tuple] = []
    engaged = 0
    for out in closed_loop(scenario, ticks, ctl):
        cmds = tuple((s, out.commands[s].speed_mps, out.commands[s].turn_rate_rps) for s in sysids)
        record.append((cmds, repr(sorted(out.avoidance.items())), repr(out.diagnostics)))
        engaged += sum(a.filter_active for a in out.avoidance.values())
        # The filter's index of held sides is the held sides (safety.SafetyFilter.sides).
        held = {(u, key) for u, keys in law.safety._held_by.items() for key in keys}
        assert held == set(law.safety.sides) and all(law.safety._held_by.values())
    return record, engaged


@pytest.mark.parametrize("core_members", [False, True])
@pytest.mark.parametrize(("spacing_m", "seed"), [(45.0, 1), (80.0, 2), (140.0, 3)])
def test_the_index_gives_the_commands_of_every_pair(
    core_members: bool, spacing_m: float, seed: int
) -> None:
    sc = dense_grid(29, spacing_m, jitter_m=0.4 * spacing_m, seed=seed)
    sc = dataclasses.replace(
        sc, avoidance=dataclasses.replace(sc.avoidance, core_members=core_members)
    )
    every_pair, engaged = fly(sc, index_min=10**9, ticks=120)
    indexed, _ = fly(sc, index_min=neighbours.MEMBER_INDEX_MIN, ticks=120)
    # The filter acts (measured over 240 ticks: 7120, 4072 and 535 UAV-ticks at 45, 80 and
    # 140 m): encounters between members are part of what is compared.
    assert engaged > 100
    for k, (a, b) in enumerate(zip(every_pair, indexed, strict=True)):
        assert a == b, f"tick {k} differs"


@pytest.mark.parametrize(
    ("spacing_m", "seed", "share"), [(45.0, 1, 0.55), (80.0, 2, 0.25), (140.0, 3, 0.1)]
)
def test_the_look_ahead_bound_leaves_out_only_what_cannot_matter(
    spacing_m: float, seed: int, share: float
) -> None:
    """SafetyFilter.bound_skip: near obstacles the nominal provably keeps beyond d_safe are
    not looked ahead at, and every command and diagnostic stays the same bits."""
    sc = dense_grid(12, spacing_m, jitter_m=0.4 * spacing_m, seed=seed)  # below the index
    every: list[int] = []
    bounded: list[int] = []
    a, engaged = fly(sc, neighbours.MEMBER_INDEX_MIN, 240, bound_skip=False, looked=every)
    b, _ = fly(sc, neighbours.MEMBER_INDEX_MIN, 240, bound_skip=True, looked=bounded)
    # Encounters among members are compared (measured: 3106, 1329 and 245 engaged
    # UAV-ticks at 45, 80 and 140 m).
    assert engaged > 100
    for k, (x, y) in enumerate(zip(a, b, strict=True)):
        assert x == y, f"tick {k} differs"
    # Obstacles looked ahead at: measured 50448 -> 24350, 43984 -> 7475, 30890 -> 2031.
    assert sum(bounded) < share * sum(every), (sum(bounded), sum(every))


def test_the_look_ahead_bound_on_the_papers_scenario() -> None:
    """paper-s1 to past its obstacle (t = 100 s): the same bits, most look-aheads gone."""
    sc = load_scenario("paper-s1").with_law("protected")
    every: list[int] = []
    bounded: list[int] = []
    a, engaged = fly(sc, 10**9, 2000, bound_skip=False, looked=every)
    b, _ = fly(sc, 10**9, 2000, bound_skip=True, looked=bounded)
    assert engaged > 0
    for k, (x, y) in enumerate(zip(a, b, strict=True)):
        assert x == y, f"tick {k} differs"
    assert sum(bounded) < 0.2 * sum(every), (sum(bounded), sum(every))  # 2645 of 18215


def test_the_index_leaves_far_members_out() -> None:
    # A 30-UAV line abreast 400 m apart: each sees only its neighbours within reach.
    n = 30
    north = np.zeros(n)
    east = np.arange(n) * 400.0
    floor = np.full(n, 460.0)  # d_safe + (v_o + v_hi) H_m for the bundled limits
    reach = np.full(n, 300.0)
    seen = neighbours.members_that_matter(north, east, floor, reach)
    assert seen is not None
    # radius max(460, 400 + 300) = 700 m: the next one on each side, not the second (800 m).
    assert seen[0] == [1] and seen[5] == [4, 6] and seen[n - 1] == [n - 2]
    assert neighbours.members_that_matter(north, east * np.nan, floor, reach) is None
