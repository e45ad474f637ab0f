"""Eq 9-13 avoidance: force law and calibration, side selection, impedance filter, turn away."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal

from mavform.laws.avoidance import (
    Avoidance,
    AvoidanceConfig,
    ImpedanceConfig,
    ImpedanceFilter,
    closest_left_right,
    repulsive_force,
)

CFG = AvoidanceConfig()


def test_calibration_matches_table_one() -> None:
    assert CFG.force_gain == pytest.approx(1e-3)


def test_force_law_values() -> None:
    f = repulsive_force([150.0, 100.0, 75.0, 50.0, 20.0, 0.0], CFG)
    np.testing.assert_allclose(f, [0.0, 0.0, 1e-3 * 25.0**2, 2.5, 1e-3 * 80.0**2, 10.0])
    # Monotone: closer means a stronger push.
    d = np.linspace(0.0, 120.0, 241)
    assert np.all(np.diff(repulsive_force(d, CFG)) <= 0.0)


def test_closest_left_and_right_selection() -> None:
    # Follower at the origin heading north: east (+y) is its right.
    obs_n = np.array([10.0, 10.0, 50.0, -30.0])
    obs_e = np.array([5.0, -3.0, 50.0, -1.0])
    sel = closest_left_right(0.0, 0.0, 0.0, obs_n, obs_e)
    assert sel.right_index[0] == 0 and sel.right_m[0] == pytest.approx(math.hypot(10, 5))
    assert sel.left_index[0] == 1 and sel.left_m[0] == pytest.approx(math.hypot(10, 3))
    # Heading east: north (+x) is on the left, south on the right.
    sel = closest_left_right(0.0, 0.0, math.pi / 2, np.array([20.0, -40.0]), np.array([0.0, 0.0]))
    assert sel.left_index[0] == 0 and sel.right_index[0] == 1


def test_exclusion_and_empty_obstacles() -> None:
    sel = closest_left_right([0.0], [0.0], [0.0], [0.0, 10.0], [0.0, 1.0], exclude=[[True, False]])
    assert sel.right_index[0] == 1 and sel.left_index[0] == -1 and math.isinf(sel.left_m[0])
    empty = closest_left_right([0.0, 1.0], [0.0, 1.0], [0.0, 0.0], [], [])
    assert np.all(empty.left_index == -1) and np.all(np.isinf(empty.right_m))


def test_impedance_filter_is_exact_at_the_samples() -> None:
    imp = ImpedanceConfig()
    dt = 0.05
    flt = ImpedanceFilter(imp, 1)
    ys = np.array([flt.step([1.0], dt)[0] for _ in range(200)])
    t = dt * np.arange(0, 201)  # scipy starts the step at t[0]
    _, y_ref = scipy.signal.step(([1.0], [imp.k_i, imp.k_d, imp.k_e]), T=t)
    np.testing.assert_allclose(ys, y_ref[1:], atol=1e-9)
    assert ys[-1] == pytest.approx(1.0 / imp.k_e, abs=1e-3)  # DC gain 1/K_E


def _fly(obstacle_east_m: float, steps: int = 40, **cfg):
    av = Avoidance(AvoidanceConfig(**cfg), 1)
    outs = [av.step(0.05, [0.0], [0.0], [0.0], [60.0], [obstacle_east_m]) for _ in range(steps)]
    return outs


@pytest.mark.parametrize("side", [+1.0, -1.0])
def test_turns_away_from_the_obstacle_on_either_side(side: float) -> None:
    outs = _fly(side * 20.0)
    w = np.array([o.turn_rate_rps[0] for o in outs])
    # A right-hand obstacle (east, +) gives a left (negative) turn, and vice versa.
    assert np.all(np.sign(w[w != 0.0]) == -side)
    assert abs(w[-1]) > 0.1
    assert all(o.active[0] and o.against_index[0] == 0 for o in outs)
    assert all(o.speed_mps[0] >= 0.0 for o in outs)
    assert max(o.speed_mps[0] for o in outs) > 0.0


def test_output_scale_multiplies_the_increments() -> None:
    a = _fly(20.0, output_scale=1.0)[-1]
    b = _fly(20.0, output_scale=2.0)[-1]
    assert b.turn_rate_rps[0] == pytest.approx(2.0 * a.turn_rate_rps[0])
    assert b.speed_mps[0] == pytest.approx(2.0 * a.speed_mps[0])


def test_no_force_outside_d_max_and_disabled_does_nothing() -> None:
    far = _fly(200.0)
    assert not any(o.active[0] for o in far) and far[-1].turn_rate_rps[0] == 0.0
    off = _fly(20.0, enabled=False)
    assert all(o.turn_rate_rps[0] == 0.0 and not o.active[0] for o in off)


def test_activity_fades_after_the_obstacle_leaves() -> None:
    av = Avoidance(CFG, 1)
    for _ in range(20):
        av.step(0.05, [0.0], [0.0], [0.0], [60.0], [20.0])
    tail = [av.step(0.05, [0.0], [0.0], [0.0], [600.0], [20.0]) for _ in range(400)]
    assert tail[0].active[0] and tail[0].against_index[0] == -1  # still fading, nothing in range
    assert not tail[-1].active[0]
    assert abs(tail[-1].turn_rate_rps[0]) < 1e-3


def test_sides_within_a_radius_match_the_full_selection() -> None:
    rng = np.random.default_rng(3)
    n_x, e_x = rng.uniform(-300, 300, 40), rng.uniform(-300, 300, 40)
    psi = rng.uniform(-math.pi, math.pi, 40)
    o_n, o_e = rng.uniform(-300, 300, 45), rng.uniform(-300, 300, 45)
    o_n[3] = math.nan
    exclude = rng.random((40, 45)) < 0.1
    full = closest_left_right(n_x, e_x, psi, o_n, o_e, exclude)
    near = closest_left_right(n_x, e_x, psi, o_n, o_e, exclude, within_m=100.0)
    for side in ("left", "right"):
        d_full, d_near = getattr(full, f"{side}_m"), getattr(near, f"{side}_m")
        i_full, i_near = getattr(full, f"{side}_index"), getattr(near, f"{side}_index")
        inside = d_full < 100.0
        assert inside.any() and (~inside).any()
        assert np.array_equal(d_near[inside], d_full[inside])
        assert np.array_equal(i_near[inside], i_full[inside])
        assert np.all(np.isinf(d_near[~inside])) and np.all(i_near[~inside] == -1)
    assert np.array_equal(near.closest_m, np.minimum(full.left_m, full.right_m))
    assert np.array_equal(full.closest_m, near.closest_m)
