"""Eq 1 with the coordinated turn."""

from __future__ import annotations

import numpy as np

from sim_vehicle.kinematics import advance_arc, turn_rate_rps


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
