"""Eq 5 stuck actuators and actuator limits."""

from __future__ import annotations

import numpy as np
import pytest

from sim_vehicle.faults import ActuatorLimits, apply_limits_and_faults


def test_limits_then_eq5() -> None:
    lower = np.array([-0.4, -0.5, -0.4, -0.4])
    upper = -lower
    v = np.array([[1.0, 0.1, -1.0, 0.2], [0.1, 0.2, 0.3, 0.0]])
    mask = np.array([[False, False, True, False], [False, False, False, False]])
    stuck = np.array([[0.0, 0.0, 0.6, 0.0], [0.0, 0.0, 0.9, 0.0]])
    limited = np.zeros_like(v)
    actual = np.zeros_like(v)
    apply_limits_and_faults(v, lower, upper, mask, stuck, limited, actual)
    np.testing.assert_array_equal(limited, np.clip(v, lower, upper))
    sigma = mask.astype(float)
    np.testing.assert_array_equal(actual, (1 - sigma) * limited + sigma * stuck)
    # A stuck surface may sit beyond the command range.
    assert actual[0, 2] == 0.6


def test_limits_validated() -> None:
    with pytest.raises(ValueError):
        ActuatorLimits(lower=(0.0, 0.0, 0.0, 0.0), upper=(0.0, 1.0, 1.0, 1.0))
    with pytest.raises(ValueError):
        ActuatorLimits(lower=(-1.0, -1.0, float("nan"), -1.0), upper=(1.0, 1.0, 1.0, 1.0))
