"""A clear UAV's command (SafetyFilter.clear_look_ahead): the same bits as the filter's step.

From ``neighbours.MEMBER_INDEX_MIN`` members the screen (mavform.laws.screen)
marks each UAV that holds no side and has no obstacle that could be engaged;
the protected law then flies its nominal with the closest approach of
``clear_look_ahead`` instead of the filter's whole step. These tests
require the same commands and diagnostics, bit for bit, both ways, on dense
formations with encounters and traffic, and the same closest approach as the
step on random geometry.
"""

from __future__ import annotations

import math
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavform.laws.controller import FormationController
from mavform.laws.safety import FilterObstacle, SafetyConfig, SafetyFilter
from mavform.scenario.loader import Scenario
from tests.unit.test_protected_index import dense_grid
from tools.bench_controller import closed_loop

coord = st.floats(-3000.0, 3000.0, allow_nan=False)
vel = st.floats(-30.0, 30.0, allow_nan=False)


@st.composite
def geometry(draw: Any) -> tuple[tuple[float, ...], list[FilterObstacle]]:
    own = (
        draw(coord),
        draw(coord),
        draw(st.floats(-math.pi, math.pi)),
        draw(st.floats(0.0, 30.0)),
        draw(st.floats(8.0, 25.0)),
        draw(st.floats(-0.3, 0.3)),
    )
    n = draw(st.integers(0, 6))
    obstacles = [
        FilterObstacle(f"o{j}", draw(coord), draw(coord), draw(vel), draw(vel), draw(st.booleans()))
        for j in range(n)
    ]
    return own, obstacles


@settings(max_examples=300, deadline=None)
@given(geometry())
def test_the_closest_approach_is_the_steps(case: tuple[tuple[float, ...], list[FilterObstacle]]):
    (north, east, psi, speed, v_nom, w_nom), obstacles = case
    cfg = SafetyConfig()
    stepped = SafetyFilter(cfg).step(
        "u", north, east, psi, speed, v_nom, w_nom, (8.0, 25.0), obstacles
    )
    cpa = SafetyFilter(cfg).clear_look_ahead(north, east, psi, speed, obstacles)
    # The look-ahead at the current velocity is the step's whatever it decides.
    assert repr(cpa) == repr((stepped.cpa_m, stepped.t_cpa_s))


def _fly(scenario: Scenario, clear_batch: bool, ticks: int) -> tuple[list[str], int, int]:
    """Every tick's commands and diagnostics; the clear decisions taken; engaged UAV-ticks."""
    ctl = FormationController(scenario)
    law = ctl._protected
    assert law is not None
    law.clear_batch = clear_batch
    taken = 0
    inner = law.safety.clear_look_ahead

    def counted(*args: Any) -> Any:
        nonlocal taken
        taken += 1
        return inner(*args)

    law.safety.clear_look_ahead = counted  # type: ignore[method-assign]
    record: list[str] = []
    engaged = 0
    for out in closed_loop(scenario, ticks, ctl):
        record.append(repr((sorted(out.commands.items()), sorted(out.avoidance.items()))))
        record.append(repr(out.diagnostics))
        engaged += sum(a.filter_active for a in out.avoidance.values())
    return record, taken, engaged


@pytest.mark.parametrize(
    ("spacing_m", "seed", "clear_min", "engaged_min"),
    [(45.0, 1, 0, 3000), (80.0, 2, 800, 2000), (140.0, 3, 3000, 100)],
)
def test_clear_uavs_get_the_commands_of_the_whole_filter(
    spacing_m: float, seed: int, clear_min: int, engaged_min: int
) -> None:
    sc = dense_grid(29, spacing_m, jitter_m=0.4 * spacing_m, seed=seed)
    whole, none, engaged = _fly(sc, clear_batch=False, ticks=120)
    cleared, taken, _ = _fly(sc, clear_batch=True, ticks=120)
    assert none == 0
    # Measured over 120 ticks of 30 UAVs (3600 UAV-ticks): 3, 989 and 3403 clear decisions,
    # 3592, 2403 and 130 engaged UAV-ticks at 45, 80 and 140 m. Dense, almost no UAV is
    # clear, and a UAV wrongly found clear would change a command; sparse, most are.
    assert engaged > engaged_min
    assert clear_min <= taken < 30 * 120
    for k, (a, b) in enumerate(zip(whole, cleared, strict=True)):
        assert a == b, f"record {k} differs"
