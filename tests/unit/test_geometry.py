"""Eq 2 (corrected) distances and errors; eq 3/7 error dynamics vs a numerical derivative."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavform.laws.geometry import error_rates, formation_distances, formation_errors, wrap_angle_rad

D = 10.0


def test_follower_behind_and_to_the_right_of_a_north_leader() -> None:
    d_f, d_l = formation_distances(-100.0, 30.0, 0.0, 0.0, 0.0, 0.0, D)
    assert d_f == pytest.approx(-100.0 + D)
    assert d_l == pytest.approx(30.0)


def test_lateral_distance_positive_to_the_right_of_an_east_leader() -> None:
    # Leader flies east; a follower south of it is on its right.
    d_f, d_l = formation_distances(-50.0, 0.0, math.pi / 2, 0.0, 0.0, math.pi / 2, D)
    assert d_l == pytest.approx(50.0)
    assert d_f == pytest.approx(D)


def test_paper_start_positions_give_only_the_control_point_offset() -> None:
    # docs/equations.md: a non-zero D puts an initial forward error of D into the paper's starts.
    d_f, d_l = formation_distances(
        np.array([-100.0, -100.0]), np.array([-100.0, 100.0]), 0.0, 0.0, 0.0, 0.0, D
    )
    e_f, e_l = formation_errors(d_f, d_l, [-100.0, -100.0], [-100.0, 100.0])
    np.testing.assert_allclose(e_f, [D, D])
    np.testing.assert_allclose(e_l, [0.0, 0.0], atol=1e-12)


def _advance(n: float, e: float, psi: float, v: float, w: float, dt: float):
    """Exact unicycle arc (eq 1)."""
    if abs(w) < 1e-12:
        return n + v * dt * math.cos(psi), e + v * dt * math.sin(psi), psi
    return (
        n + v / w * (math.sin(psi + w * dt) - math.sin(psi)),
        e + v / w * (math.cos(psi) - math.cos(psi + w * dt)),
        psi + w * dt,
    )


@pytest.mark.parametrize("seed", range(20))
def test_error_dynamics_match_a_numerical_derivative(seed: int) -> None:
    rng = np.random.default_rng(seed)
    xl, yl, xi, yi = rng.uniform(-300, 300, 4)
    psl, psi = rng.uniform(-math.pi, math.pi, 2)
    vl, vi = rng.uniform(5, 25, 2)
    wl, wi = rng.uniform(-0.3, 0.3, 2)
    h = 1e-5

    def dist(t: float) -> tuple[float, float]:
        a = _advance(xi, yi, psi, vi, wi, t)
        b = _advance(xl, yl, psl, vl, wl, t)
        d_f, d_l = formation_distances(a[0], a[1], a[2], b[0], b[1], b[2], D)
        return float(d_f), float(d_l)

    (f1, l1), (f0, l0) = dist(h), dist(-h)
    num_f, num_l = (f1 - f0) / (2 * h), (l1 - l0) / (2 * h)
    d_f, d_l = dist(0.0)
    ef_dot, el_dot = error_rates(d_f, d_l, psi - psl, vi, wi, vl, wl, D)
    assert float(ef_dot) == pytest.approx(num_f, abs=1e-5)
    assert float(el_dot) == pytest.approx(num_l, abs=1e-5)


def test_wrap_angle_range() -> None:
    a = wrap_angle_rad(np.linspace(-20, 20, 401))
    assert np.all(a >= -math.pi) and np.all(a < math.pi)
    np.testing.assert_allclose(np.sin(a), np.sin(np.linspace(-20, 20, 401)), atol=1e-12)
