"""Unicycle kinematics with a coordinated turn (eq 1), batched over vehicles.

``x' = v cos psi``, ``y' = v sin psi``, ``psi' = omega`` with
``v = V_trim + u`` (state 0 of the aircraft model) and the coordinated turn
``omega = g tan(phi) / v``. Altitude is constant (the formation is 2-D).

Integration over one inner step: the speed and turn rate are taken as the
mean of their values at the start and end of the step (second order) and the
position moves along the exact circular arc for that constant pair: chord
``v dt sinc(omega dt / 2)`` in the direction ``psi + omega dt / 2``.

The ``*_scalar`` functions are the same formulas on Python floats, for small
fleets where numpy's per-call overhead dominates; they evaluate the same
operations in the same order (``np.sinc`` included), so they agree with the
array forms to the last bit or two of the libm sin/cos/tan.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from mavlayer.flight import coordinated_turn_rate_rps, coordinated_turn_rate_rps_scalar


def turn_rate_rps(
    speed_mps: NDArray[np.float64],
    bank_rad: NDArray[np.float64],
    gravity_mps2: float,
    min_speed_mps: float,
) -> NDArray[np.float64]:
    """Coordinated-turn rate g tan(phi) / v (eq 1); v is floored at ``min_speed_mps``."""
    return coordinated_turn_rate_rps(
        speed_mps, bank_rad, min_speed_mps=min_speed_mps, gravity_mps2=gravity_mps2
    )


def turn_rate_scalar(
    speed_mps: float, bank_rad: float, gravity_mps2: float, min_speed_mps: float
) -> float:
    """:func:`turn_rate_rps` for one vehicle, on floats."""
    return float(
        coordinated_turn_rate_rps_scalar(
            speed_mps, bank_rad, min_speed_mps=min_speed_mps, gravity_mps2=gravity_mps2
        )
    )


def advance_arc(
    north_m: NDArray[np.float64],
    east_m: NDArray[np.float64],
    heading_rad: NDArray[np.float64],
    speed_mps: NDArray[np.float64],
    omega_rps: NDArray[np.float64],
    dt_s: float,
    moving: NDArray[np.bool_] | None = None,
) -> None:
    """Advance positions and headings in place along exact arcs (eq 1).

    ``speed_mps`` and ``omega_rps`` are the step's (mean) speed and turn rate.
    Vehicles with ``moving`` False stay where they are.
    """
    half = 0.5 * omega_rps * dt_s
    chord = speed_mps * dt_s * np.sinc(half / np.pi)
    direction = heading_rad + half
    dn = chord * np.cos(direction)
    de = chord * np.sin(direction)
    dpsi = omega_rps * dt_s
    if moving is not None:
        dn = np.where(moving, dn, 0.0)
        de = np.where(moving, de, 0.0)
        dpsi = np.where(moving, dpsi, 0.0)
    north_m += dn
    east_m += de
    heading_rad += dpsi
    # Keep heading in [-pi, pi) (no precision loss on long runs); only values
    # that left the interval are touched, so the others stay bit-exact.
    wrap_heading(heading_rad)


def wrap_heading(heading_rad: NDArray[np.float64]) -> None:
    """Wrap headings into [-pi, pi) in place, touching only values outside it."""
    outside = (heading_rad >= np.pi) | (heading_rad < -np.pi)
    if outside.any():
        heading_rad[outside] = np.mod(heading_rad[outside] + np.pi, 2.0 * np.pi) - np.pi


def advance_arc_scalar(
    north_m: float,
    east_m: float,
    heading_rad: float,
    speed_mps: float,
    omega_rps: float,
    dt_s: float,
) -> tuple[float, float, float]:
    """:func:`advance_arc` for one moving vehicle: new (north_m, east_m, heading_rad)."""
    half = 0.5 * omega_rps * dt_s
    # np.sinc(x) = sin(pi x) / (pi x), with x = 0 replaced by 1e-20.
    x = half / math.pi
    y = math.pi * (x if x != 0.0 else 1.0e-20)
    chord = speed_mps * dt_s * (math.sin(y) / y)
    direction = heading_rad + half
    heading = heading_rad + omega_rps * dt_s
    if not -math.pi <= heading < math.pi:
        heading = (heading + math.pi) % (2.0 * math.pi) - math.pi
    return north_m + chord * math.cos(direction), east_m + chord * math.sin(direction), heading
