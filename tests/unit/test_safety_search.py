"""The filter's engaged search (SafetyFilter._search): the whole grid's choice, bit for bit.

An engaged UAV chooses among 724 candidates (a 2 deg heading grid at up to
four speeds). The search predicts them cheapest lower bound first, a batch at
a time, and stops once an admissible one costs less than every bound left
out. These tests require, on random encounters (traffic and members, held
sides, infeasible ones):

- a candidate's prediction is the same bits whichever others share the call;
- the search returns the whole grid's candidate, feasibility and sides;
- the filter's decisions, tick after tick, equal those of a filter that
  predicts the whole grid every time;
- and the search does predict fewer candidates than the grid in a plain
  head-on encounter (so the saving is not silently lost).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mavform.laws import safety
from mavform.laws.safety import FilterObstacle, SafetyConfig, SafetyFilter, _Geometry

BAND = (8.0, 25.0)


class WholeGrid(SafetyFilter):
    """The search as it was: every candidate predicted, then the cheapest admissible."""

    def _search(
        self,
        g: _Geometry,
        psi: float,
        speed_now: float,
        delta: Any,
        cand_v: Any,
        w_max: float,
        lower: Any,
        held: Any,
    ) -> tuple[int, bool, Any]:
        cfg = self.config
        d_c, side, astern, t_pass = self._separation(g, psi, speed_now, delta, cand_v, w_max)
        cost = (
            lower
            + cfg.stern_weight_rad * astern.sum(axis=1)
            + cfg.duration_weight_rad_per_s * np.minimum(t_pass, 3.0 * cfg.horizon_s).max(axis=1)
        )
        ok = self._admissible(d_c, side, held)
        if ok.any():
            best = int(np.argmin(np.where(ok, cost, np.inf)))
            return best, True, side[best]
        worst = d_c.min(axis=1)
        top = worst >= worst.max() - 1.0
        best = int(np.argmin(np.where(top, cost, np.inf)))
        return best, False, side[best]


near = st.floats(-1500.0, 1500.0, allow_nan=False)
vel = st.floats(-30.0, 30.0, allow_nan=False)


@st.composite
def encounter(draw: Any) -> tuple[tuple[float, ...], list[FilterObstacle]]:
    """A UAV at the origin and 1-4 obstacles near it (most of them engage the filter)."""
    own = (
        draw(st.floats(-math.pi, math.pi)),  # heading
        draw(st.floats(9.0, 24.0)),  # speed
        draw(st.floats(8.0, 25.0)),  # nominal speed
        draw(st.floats(-0.3, 0.3)),  # nominal turn rate
    )
    n = draw(st.integers(1, 4))
    obstacles = [
        FilterObstacle(f"o{j}", draw(near), draw(near), draw(vel), draw(vel), draw(st.booleans()))
        for j in range(n)
    ]
    return own, obstacles


def _geometry(obstacles: list[FilterObstacle], cfg: SafetyConfig) -> _Geometry:
    return _Geometry(
        [o.north_m for o in obstacles],
        [o.east_m for o in obstacles],
        [o.north_mps for o in obstacles],
        [o.east_mps for o in obstacles],
        [cfg.member_horizon_s if o.member else cfg.horizon_s for o in obstacles],
        [cfg.member_horizon_s if o.member else math.inf for o in obstacles],
    )


@settings(max_examples=200, deadline=None)
@given(encounter(), st.randoms(use_true_random=False))
def test_a_candidates_prediction_does_not_depend_on_the_others(case: Any, rnd: Any) -> None:
    (psi, speed, _v_nom, w_nom), obstacles = case
    cfg = SafetyConfig()
    f = SafetyFilter(cfg)
    g = _geometry(obstacles, cfg)
    delta, cand_v, _ = f._candidates(w_nom * cfg.preview_s, speed * 0.9, BAND, speed)
    w_max = 9.81 * math.tan(cfg.bank_limit_rad) / speed
    whole = f._separation(g, psi, speed, delta, cand_v, w_max)
    sub = np.array(sorted(rnd.sample(range(delta.size), rnd.randint(1, 200))))
    part = f._separation(g, psi, speed, delta[sub], cand_v[sub], w_max)
    for a, b in zip(whole, part, strict=True):
        assert a[sub].tobytes() == b.tobytes()


@settings(max_examples=300, deadline=None)
@given(encounter(), st.lists(st.sampled_from([-1.0, 0.0, 1.0]), min_size=4, max_size=4))
def test_the_search_returns_the_whole_grids_choice(case: Any, sides: list[float]) -> None:
    (psi, speed, v_nom, w_nom), obstacles = case
    cfg = SafetyConfig()
    f, whole = SafetyFilter(cfg), WholeGrid(cfg)
    g = _geometry(obstacles, cfg)
    held = np.array(sides[: len(obstacles)])
    preview = max(-math.pi / 2, min(math.pi / 2, w_nom * cfg.preview_s))
    v_nom = min(max(v_nom, BAND[0]), BAND[1])
    delta, cand_v, lower = f._candidates(preview, v_nom, BAND, speed)
    w_max = 9.81 * math.tan(cfg.bank_limit_rad) / speed
    args = (g, psi, speed, delta, cand_v, w_max, lower, held)
    best, feasible, side = f._search(*args)
    best_w, feasible_w, side_w = whole._search(*args)
    assert (best, feasible) == (best_w, feasible_w)
    assert side.tobytes() == side_w.tobytes()


@settings(max_examples=60, deadline=None)
@given(encounter())
def test_the_filters_decisions_are_the_whole_grids_tick_after_tick(case: Any) -> None:
    """Fly the UAV and the obstacles straight for 40 ticks: the same decisions, held sides."""
    (psi, speed, v_nom, w_nom), obstacles = case
    cfg = SafetyConfig()
    f, whole = SafetyFilter(cfg), WholeGrid(cfg)
    north = east = 0.0
    dt = 0.5
    for k in range(40):
        moved = [
            FilterObstacle(
                o.key,
                o.north_m + o.north_mps * k * dt,
                o.east_m + o.east_mps * k * dt,
                o.north_mps,
                o.east_mps,
                o.member,
            )
            for o in obstacles
        ]
        a = f.step("u", north, east, psi, speed, v_nom, w_nom, BAND, moved)
        b = whole.step("u", north, east, psi, speed, v_nom, w_nom, BAND, moved)
        assert repr(a) == repr(b)
        assert f.sides == whole.sides
        psi += a.turn_rate_rps * dt
        speed = a.speed_mps
        north += speed * math.cos(psi) * dt
        east += speed * math.sin(psi) * dt


def test_a_head_on_search_predicts_fewer_candidates_than_the_grid(monkeypatch: Any) -> None:
    sizes: list[int] = []
    original = SafetyFilter._separation

    def counting(
        self: SafetyFilter, g: _Geometry, psi: float, v: float, delta: Any, *a: Any
    ) -> Any:
        sizes.append(int(np.size(delta)))
        return original(self, g, psi, v, delta, *a)

    monkeypatch.setattr(SafetyFilter, "_separation", counting)
    f = SafetyFilter(SafetyConfig())
    head_on = [FilterObstacle("t", 600.0, 5.0, -15.0, 0.0)]
    d = f.step("u", 0.0, 0.0, 0.0, 15.0, 15.0, 0.0, BAND, head_on)
    assert d.active and d.feasible
    assert sizes == [safety.SEARCH_FIRST]  # one batch, not the grid's 724
