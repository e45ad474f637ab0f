"""Look-ahead: the closest point of approach of straight tracks, its horizon and its side."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavform.laws.lookahead import approach, velocity_ned


def test_head_on_collision_course() -> None:
    # Obstacle 500 m ahead closing at 25 m/s on the same line: CPA 0 m in 20 s.
    a = approach(500.0, 0.0, -25.0, 0.0)
    assert float(a.t_cpa_s) == pytest.approx(20.0)
    assert float(a.d_cpa_m) == pytest.approx(0.0, abs=1e-9)
    assert float(a.side) == 0.0


def test_offset_pass_and_its_side() -> None:
    # Ahead and 30 m to the right, coming straight down: passes the right side at 30 m.
    right = approach(400.0, 30.0, -20.0, 0.0)
    assert float(right.d_cpa_m) == pytest.approx(30.0)
    assert float(right.t_cpa_s) == pytest.approx(20.0)
    assert float(right.side) == 1.0  # its bearing increases: down the right side
    left = approach(400.0, -30.0, -20.0, 0.0)
    assert float(left.side) == -1.0


def test_diverging_and_still_obstacles_are_closest_now() -> None:
    behind = approach(-100.0, 0.0, -5.0, 0.0)  # behind and moving away
    assert float(behind.t_cpa_s) == 0.0 and float(behind.d_cpa_m) == pytest.approx(100.0)
    still = approach(80.0, 60.0, 0.0, 0.0)  # no relative motion
    assert float(still.t_cpa_s) == 0.0 and float(still.d_cpa_m) == pytest.approx(100.0)


def test_horizon_truncates_continuously() -> None:
    # CPA in 40 s; a 30 s horizon sees only 10 s x 10 m/s short of it.
    a = approach(400.0, 20.0, -10.0, 0.0, horizon_s=30.0)
    assert float(a.d_cpa_m) == pytest.approx(20.0)
    assert float(a.d_horizon_m) == pytest.approx(math.hypot(100.0, 20.0))
    # Continuous in the horizon: no jump as the CPA enters it.
    hs = np.linspace(39.0, 41.0, 201)
    d = approach(400.0, 20.0, -10.0, 0.0, horizon_s=hs).d_horizon_m
    assert np.max(np.abs(np.diff(d))) < 0.2


def test_arrays_broadcast_and_velocity_convention() -> None:
    vn, ve = velocity_ned(10.0, np.array([0.0, math.pi / 2]))
    assert vn == pytest.approx([10.0, 0.0], abs=1e-12)
    assert ve == pytest.approx([0.0, 10.0], abs=1e-12)
    a = approach(np.array([100.0, 200.0]), 0.0, -10.0, 0.0)
    assert a.t_cpa_s == pytest.approx([10.0, 20.0])
