"""Eq 5 stuck actuators and actuator limits."""

from __future__ import annotations

import numpy as np
import pytest

from sim_vehicle.dynamics.faults import ActuatorLimits, apply_limits_and_faults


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


def test_unfaulted_shortcut_is_the_same() -> None:
    """``faulted=False`` (no stuck actuator anywhere) skips the masked copy only."""
    rng = np.random.default_rng(2)
    lower = np.array([-0.4, -0.5, -0.4, -0.4])
    v = rng.uniform(-1.0, 1.0, (5, 4))
    mask = np.zeros((5, 4), dtype=bool)
    stuck = rng.uniform(-1.0, 1.0, (5, 4))
    outs = []
    for faulted in (True, False):
        limited, actual = np.zeros_like(v), np.zeros_like(v)
        apply_limits_and_faults(v, lower, -lower, mask, stuck, limited, actual, faulted)
        outs.append((limited, actual))
    np.testing.assert_array_equal(outs[0][0], np.clip(v, lower, -lower))
    np.testing.assert_array_equal(outs[0][1], outs[1][1])
    np.testing.assert_array_equal(outs[1][0], outs[1][1])
