"""Exact ZOH discretisation against a fine continuous integration."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from sim_vehicle.dynamics.aircraft import AircraftModel
from sim_vehicle.dynamics.discretize import zoh
from sim_vehicle.dynamics.nominal import design_nominal


def test_zoh_matches_continuous_integration_of_the_stiff_closed_loop() -> None:
    """Held inputs from the nominal loop, compared against an implicit solver."""
    model = AircraftModel()
    dt = 0.01
    ad, bd = zoh(model.a, model.b, dt)
    design = design_nominal(model, dt)
    rng = np.random.default_rng(1)
    x_d = rng.normal(0.0, 0.05, 8)
    x_c = x_d.copy()
    r = np.array([1.0, 0.0, 0.0, 0.3])
    for _ in range(100):
        u = design.k @ x_d + design.n @ r
        x_d = ad @ x_d + bd @ u
        sol = solve_ivp(
            lambda _t, x, u=u: model.a @ x + model.b @ u,
            (0.0, dt),
            x_c,
            method="Radau",
            rtol=1e-11,
            atol=1e-13,
        )
        x_c = sol.y[:, -1]
        # Feed the discrete state back so both see the same held input.
        assert np.allclose(x_c, x_d, rtol=1e-7, atol=1e-9)
        x_c = x_d.copy()


def test_zoh_of_open_loop_over_one_second() -> None:
    model = AircraftModel()
    u = np.array([0.01, 0.1, -0.02, 0.03])
    ad, bd = zoh(model.a, model.b, 1.0)
    x0 = np.zeros(8)
    sol = solve_ivp(
        lambda _t, x: model.a @ x + model.b @ u,
        (0, 1.0),
        x0,
        method="Radau",
        rtol=1e-11,
        atol=1e-13,
    )
    np.testing.assert_allclose(ad @ x0 + bd @ u, sol.y[:, -1], rtol=1e-6, atol=1e-9)


def test_zoh_rejects_bad_step() -> None:
    model = AircraftModel()
    for bad in (0.0, -0.01, float("nan"), float("inf")):
        with pytest.raises(ValueError):
            zoh(model.a, model.b, bad)
