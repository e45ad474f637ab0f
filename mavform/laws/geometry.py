"""Leader-follower geometry: eq 2 (corrected) and the error dynamics of eq 3/7.

Conventions are those of docs/equations.md: x = north, y = east, heading from north
toward east, positive turn rate to the right. The follower's control point D
lies ``control_point_m`` ahead of its centre of mass. Every function accepts
scalars or numpy arrays of equal shape (one entry per follower).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def wrap_angle_rad(angle_rad: ArrayLike) -> FloatArray:
    """Wrap an angle into [-pi, pi)."""
    a = np.asarray(angle_rad, dtype=float)
    return (a + np.pi) % (2.0 * np.pi) - np.pi


_TAU = 2.0 * math.pi


def wrap_angle_scalar_rad(angle_rad: float) -> float:
    """:func:`wrap_angle_rad` of one float, bit for bit (Python's ``%`` on floats is
    numpy's remainder), without numpy's per-call cost."""
    return (angle_rad + math.pi) % _TAU - math.pi


def formation_distances(
    north_m: ArrayLike,
    east_m: ArrayLike,
    heading_rad: ArrayLike,
    leader_north_m: ArrayLike,
    leader_east_m: ArrayLike,
    leader_heading_rad: ArrayLike,
    control_point_m: float,
) -> tuple[FloatArray, FloatArray]:
    """Forward and lateral distance ``(d_f, d_l)`` of the control point (eq 2, corrected).

    ``d_f > 0`` ahead of the leader, ``d_l > 0`` to its right::

        d_f =  dx cos psi_L + dy sin psi_L + D cos e_psi
        d_l = -dx sin psi_L + dy cos psi_L + D sin e_psi
    """
    dx = np.asarray(north_m, dtype=float) - np.asarray(leader_north_m, dtype=float)
    dy = np.asarray(east_m, dtype=float) - np.asarray(leader_east_m, dtype=float)
    psi_l = np.asarray(leader_heading_rad, dtype=float)
    e_psi = np.asarray(heading_rad, dtype=float) - psi_l
    c, s = np.cos(psi_l), np.sin(psi_l)
    d_f = dx * c + dy * s + control_point_m * np.cos(e_psi)
    d_l = -dx * s + dy * c + control_point_m * np.sin(e_psi)
    return d_f, d_l


def formation_errors(
    d_f_m: ArrayLike, d_l_m: ArrayLike, slot_forward_m: ArrayLike, slot_lateral_m: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Formation errors ``e_f = d_f - d_f^d`` and ``e_l = d_l - d_l^d`` (eq 2)."""
    e_f = np.asarray(d_f_m, dtype=float) - np.asarray(slot_forward_m, dtype=float)
    e_l = np.asarray(d_l_m, dtype=float) - np.asarray(slot_lateral_m, dtype=float)
    return e_f, e_l


def error_rates(
    d_f_m: ArrayLike,
    d_l_m: ArrayLike,
    heading_error_rad: ArrayLike,
    speed_mps: ArrayLike,
    turn_rate_rps: ArrayLike,
    leader_speed_mps: ArrayLike,
    leader_turn_rate_rps: ArrayLike,
    control_point_m: float,
) -> tuple[FloatArray, FloatArray]:
    """Time derivatives ``(e_f', e_l')`` of the formation errors (eq 3/7, corrected).

    With a constant slot these equal ``(d_f', d_l')``::

        e_f' = -v_L + d_l omega_L + v_i cos e_psi - D omega_i sin e_psi
        e_l' =      - d_f omega_L + v_i sin e_psi + D omega_i cos e_psi
    """
    d_f = np.asarray(d_f_m, dtype=float)
    d_l = np.asarray(d_l_m, dtype=float)
    e_psi = np.asarray(heading_error_rad, dtype=float)
    v = np.asarray(speed_mps, dtype=float)
    w = np.asarray(turn_rate_rps, dtype=float)
    v_l = np.asarray(leader_speed_mps, dtype=float)
    w_l = np.asarray(leader_turn_rate_rps, dtype=float)
    c, s = np.cos(e_psi), np.sin(e_psi)
    e_f_dot = -v_l + d_l * w_l + v * c - control_point_m * w * s
    e_l_dot = -d_f * w_l + v * s + control_point_m * w * c
    return e_f_dot, e_l_dot
