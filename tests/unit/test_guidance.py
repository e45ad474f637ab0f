"""Setpoint -> reference r, limits, NaN rejection."""

from __future__ import annotations

import numpy as np
import pytest

from sim_vehicle.dynamics.guidance import (
    GuidanceLimits,
    attitude_reference,
    prefilter_coefficient,
    velocity_reference,
)

LIM = GuidanceLimits(10.0, 9.80665, 5.0, 20.0, np.deg2rad(60.0))


def test_coordinated_turn_bank() -> None:
    r = velocity_reference(LIM, 12.0, 0.2)
    assert r[0] == pytest.approx(2.0)
    assert r[3] == pytest.approx(np.arctan(12.0 * 0.2 / 9.80665))
    assert r[1] == 0 and r[2] == 0


def test_limits_apply_batched() -> None:
    r = velocity_reference(LIM, np.array([1.0, 50.0, 10.0]), np.array([0.0, 0.0, -5.0]))
    np.testing.assert_allclose(r[:, 0], [-5.0, 10.0, 0.0])
    assert r[2, 3] == pytest.approx(-np.deg2rad(60.0))
    r = attitude_reference(LIM, np.array([2.0, -0.1]), np.array([10.0, 10.0]))
    np.testing.assert_allclose(r[:, 3], [np.deg2rad(60.0), -0.1])


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_rejected(bad: float) -> None:
    with pytest.raises(ValueError):
        velocity_reference(LIM, bad, 0.0)
    with pytest.raises(ValueError):
        velocity_reference(LIM, 10.0, bad)
    with pytest.raises(ValueError):
        attitude_reference(LIM, bad, 10.0)


def test_prefilter_coefficient() -> None:
    assert prefilter_coefficient(0.0, 0.01) == 0.0
    assert 0 < prefilter_coefficient(0.1, 0.01) < 1
    with pytest.raises(ValueError):
        prefilter_coefficient(-1.0, 0.01)


def test_the_scalar_velocity_reference_is_bit_identical_to_the_array_one() -> None:
    from sim_vehicle.dynamics.guidance import velocity_reference_scalar

    limits = LIM
    rng = np.random.default_rng(0)
    speeds = np.concatenate([rng.uniform(-5.0, 40.0, 2000), [0.0, 10.0, 1e9]])
    rates = np.concatenate([rng.uniform(-2.0, 2.0, 2000), [0.0, -0.0, 3.0]])
    for v, w in zip(speeds, rates, strict=True):
        r = velocity_reference(limits, float(v), float(w))
        assert velocity_reference_scalar(limits, float(v), float(w)) == (r[0], r[3])
    with pytest.raises(ValueError, match="finite"):
        velocity_reference_scalar(limits, float("nan"), 0.0)
