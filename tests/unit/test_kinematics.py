"""Eq 1 with the coordinated turn."""

from __future__ import annotations

import math

import numpy as np

from sim_vehicle.dynamics.kinematics import (
    advance_arc,
    advance_arc_scalar,
    turn_rate_rps,
    turn_rate_scalar,
)


def test_constant_turn_closes_the_circle() -> None:
    g, v = 9.80665, 10.0
    bank = np.array([np.deg2rad(30.0), -np.deg2rad(30.0), 0.0])
    omega = turn_rate_rps(np.full(3, v), bank, g, 1.0)
    assert omega[0] > 0 > omega[1] and omega[2] == 0
    period = 2 * np.pi / omega[0]
    steps = 10_000
    dt = period / steps
    n, e, psi = np.zeros(3), np.zeros(3), np.zeros(3)
    for _ in range(steps):
        advance_arc(n, e, psi, np.full(3, v), omega, dt)
    # Exact arcs: back to the start after a full circle; straight line otherwise.
    assert abs(n[0]) < 1e-6 and abs(e[0]) < 1e-6
    assert abs(n[1]) < 1e-6 and abs(e[1]) < 1e-6
    assert n[2] == np.float64(v * period) or abs(n[2] - v * period) < 1e-6
    # A right turn (positive bank) from north goes east first.
    n, e, psi = np.zeros(1), np.zeros(1), np.zeros(1)
    advance_arc(n, e, psi, np.array([v]), omega[:1], 1.0)
    assert e[0] > 0 and psi[0] > 0


def test_heading_wraps_and_frozen_vehicles_do_not_move() -> None:
    n, e, psi = np.zeros(2), np.zeros(2), np.array([3.1, 3.1])
    advance_arc(n, e, psi, np.full(2, 10.0), np.full(2, 0.5), 0.1, np.array([True, False]))
    assert -np.pi <= psi[0] < -3.0
    assert psi[1] == 3.1 and n[1] == 0 and e[1] == 0


def test_scalar_forms_agree_with_the_array_forms() -> None:
    """The float forms (small fleets) compute the same formulas, wrap included."""
    rng = np.random.default_rng(5)
    k = 200
    speed = rng.uniform(1.0, 25.0, k)
    omega = rng.uniform(-1.0, 1.0, k)
    omega[:5] = 0.0  # the sinc's x = 0 case
    heading = rng.uniform(-np.pi, np.pi, k)
    heading[5:10] = np.pi - 1e-3  # wraps forward
    heading[10:15] = -np.pi + 1e-3  # wraps backward
    omega[5:10] = 0.5
    omega[10:15] = -0.5
    north, east = rng.uniform(-500, 500, k), rng.uniform(-500, 500, k)
    bank = rng.uniform(-1.2, 1.2, k)
    w = turn_rate_rps(speed, bank, 9.80665, 2.0)
    n2, e2, h2 = north.copy(), east.copy(), heading.copy()
    advance_arc(n2, e2, h2, speed, omega, 0.1)
    for i in range(k):
        assert turn_rate_scalar(speed[i], bank[i], 9.80665, 2.0) == w[i] or math.isclose(
            turn_rate_scalar(speed[i], bank[i], 9.80665, 2.0), w[i], rel_tol=1e-14
        )
        got = advance_arc_scalar(north[i], east[i], heading[i], speed[i], omega[i], 0.1)
        assert -math.pi <= got[2] < math.pi
        np.testing.assert_allclose(got, (n2[i], e2[i], h2[i]), rtol=0, atol=1e-12)
    assert turn_rate_scalar(0.5, 0.3, 9.80665, 2.0) == 9.80665 * math.tan(0.3) / 2.0
