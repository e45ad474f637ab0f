"""MRAC (eq 14-18) under stuck actuators, against the fixed-gain baseline."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_vehicle.dynamics.aircraft import AircraftModel
from sim_vehicle.dynamics.fleet import Fleet, InitialState, VehicleConfig
from sim_vehicle.dynamics.mrac import BatchedMrac, MracConfig
from sim_vehicle.dynamics.nominal import design_nominal


def _stuck_run(adaptive: bool, actuator: int, stuck_deg: float, seconds: float = 60.0):
    """Wings-level at trim, the actuator stuck from t = 1 s: bank error history etc."""
    fleet = Fleet(VehicleConfig(), [InitialState()])
    fleet.set_adaptive(0, adaptive)
    n = int(seconds / fleet.dt_s)
    bank = np.zeros(n)
    heading = np.zeros(n)
    biggest = 0.0
    gains = 0.0
    for k in range(n):
        if k == int(1.0 / fleet.dt_s):
            fleet.inject_fault(0, actuator, math.radians(stuck_deg))
        fleet.step()
        bank[k] = fleet.bank_rad[0]
        heading[k] = fleet.heading_rad[0]
        biggest = max(biggest, float(np.max(np.abs(fleet.state[0]))))
        gains = max(gains, float(fleet.mrac_gain_norm[0]))
    return fleet, bank, np.unwrap(heading), biggest, gains


def test_stuck_aileron_mrac_tracks_bank_baseline_departs() -> None:
    """Aileron stuck at 20 deg from t = 1 s, wings-level reference, 60 s.

    Measured: MRAC RMS bank error 1.46 deg, steady bias 1.46 deg, all states
    bounded; the fixed-gain baseline's bank heads for about 73 deg and
    leaves the envelope (> 80 deg) within about 2 s.
    """
    fleet, bank, _heading, biggest, gains = _stuck_run(True, 2, 20.0)
    assert not fleet.departed[0]
    rms_mrac = float(np.sqrt(np.mean(bank**2)))
    assert math.degrees(rms_mrac) < 2.5
    assert math.degrees(float(np.max(np.abs(bank[-1000:])))) < 2.5
    assert biggest < 2.0 and np.isfinite(gains)
    assert gains <= 2.0 * VehicleConfig().mrac_max_deviation + 1e-9

    base, bank_b, _heading_b, _, _ = _stuck_run(False, 2, 20.0, seconds=20.0)
    rms_base = float(np.sqrt(np.mean(bank_b**2)))
    assert base.departed[0]
    assert rms_base > 20 * rms_mrac  # measured: 77.2 deg against 1.46 deg, 53 times


def test_healthy_mrac_keeps_nominal_gains_and_equals_baseline() -> None:
    runs = []
    for adaptive in (True, False):
        fleet = Fleet(VehicleConfig(), [InitialState()])
        fleet.set_adaptive(0, adaptive)
        for k in range(2000):
            if k % 400 == 0:
                fleet.command_velocity(0, 10.0 + (k // 400) % 3, 0.05 * ((k // 400) % 2))
            fleet.step()
        runs.append(fleet)
    assert runs[0].mrac_gain_norm[0] < 1e-9
    np.testing.assert_allclose(runs[0].state, runs[1].state, atol=1e-9)


def test_gains_stay_bounded_over_a_long_run() -> None:
    """600 s with varied references, a healthy, a stuck-aileron and a stuck-rudder vehicle."""
    cfg = VehicleConfig()
    fleet = Fleet(cfg, [InitialState(), InitialState(), InitialState()])
    rng = np.random.default_rng(3)
    fleet.inject_fault(1, 2, math.radians(20.0))
    fleet.inject_fault(2, 3, math.radians(10.0))
    worst = np.zeros(3)
    steps_per_cmd = 500
    for k in range(int(600.0 / fleet.dt_s)):
        if k % steps_per_cmd == 0:
            fleet.command_velocity_all(rng.uniform(6.0, 18.0, 3), rng.uniform(-0.3, 0.3, 3))
        fleet.step()
        if k % 50 == 0:
            worst = np.maximum(worst, fleet.mrac_gain_norm)
    assert np.all(np.isfinite(fleet.state))
    # Per-row projection: |Theta - Theta0|_F <= 2 * max_deviation (4 rows).
    assert np.all(worst <= 2.0 * cfg.mrac_max_deviation + 1e-9)
    assert not fleet.departed[1]
    # Attitudes and rates stay small (state 0 is the commanded speed change).
    assert np.max(np.abs(fleet.state[:2, 1:])) < 1.0
    assert np.all(np.abs(fleet.airspeed_mps - 12.0) < 6.5)


def test_projection_and_dead_zone_in_isolation() -> None:
    design = design_nominal(AircraftModel(), 0.01)
    mrac = BatchedMrac(design, MracConfig(gamma=1e6, max_deviation=0.5, dead_zone=0.0), 2)
    mrac.adaptive[1] = False
    x = np.full((2, 8), 0.3)
    r = np.ones((2, 4))
    for _ in range(20):
        mrac.step(x, r)
    dev = mrac.theta - mrac.theta0
    assert np.all(np.linalg.norm(dev[0], axis=1) <= 0.5 + 1e-12)
    assert np.linalg.norm(dev[0]) > 0.1
    assert np.all(dev[1] == 0.0)
    dz = BatchedMrac(design, MracConfig(gamma=20.0, dead_zone=1e3), 1)
    for _ in range(20):
        dz.step(x[:1], r[:1])
    assert np.all(dz.theta == dz.theta0)


def test_config_validation() -> None:
    with pytest.raises(ValueError):
        MracConfig(gamma=-1.0)
    with pytest.raises(ValueError):
        MracConfig(max_deviation=float("nan"))
