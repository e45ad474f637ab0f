"""Onboard guidance: setpoints to the inner-loop reference r (docs/equations.md).

``r = [u_ref, theta_ref, beta_ref, phi_ref]``: airspeed perturbation from
trim, pitch, sideslip and bank. A velocity setpoint (speed, turn rate) uses
the coordinated turn ``phi_ref = atan(v omega / g)``; the porting profile of
fixed-wing autopilots gives (bank, speed) directly. Pitch and sideslip
references are 0 (constant-altitude, coordinated flight).

A first-order reference prefilter (a choice; the paper is silent) keeps a
step in the setpoint from saturating the surfaces: a 60 deg bank step through
the nominal design asks for 72 deg of aileron unfiltered, 18 deg through a
0.1 s prefilter.

The navigation laws of the autopilot modes that fly to places (loiter,
return, missions) are here too: :func:`loiter_turn_rate_rps` joins and holds
a circle, :func:`line_turn_rate_rps` follows the straight leg between two
waypoints; both give a turn rate for :func:`velocity_reference`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mavlayer.flight import coordinated_bank_rad


@dataclass(frozen=True)
class GuidanceLimits:
    """Limits applied to setpoints before they become a reference."""

    trim_speed_mps: float
    """Trim airspeed V_trim, m/s."""
    gravity_mps2: float
    """Gravity for the coordinated turn, m/s^2."""
    min_speed_mps: float
    """Lowest speed command, m/s."""
    max_speed_mps: float
    """Highest speed command, m/s."""
    max_bank_rad: float
    """Bank command limit, radians (symmetric)."""

    def __post_init__(self) -> None:
        vals = (self.trim_speed_mps, self.gravity_mps2, self.min_speed_mps, self.max_speed_mps)
        if not all(np.isfinite(v) and v > 0 for v in vals):
            raise ValueError("speeds and gravity must be positive and finite")
        if not self.min_speed_mps <= self.max_speed_mps:
            raise ValueError("min_speed_mps must not exceed max_speed_mps")
        if not (0.0 < self.max_bank_rad < np.pi / 2):
            raise ValueError("max_bank_rad must be in (0, pi/2)")


def _check_finite(name: str, value: NDArray[np.float64]) -> None:
    if not np.all(np.isfinite(value)):
        raise ValueError(f"{name} must be finite, got {value}")


def velocity_reference(
    limits: GuidanceLimits,
    speed_mps: NDArray[np.float64] | float,
    turn_rate_rps: NDArray[np.float64] | float,
) -> NDArray[np.float64]:
    """(speed, turn rate) -> r (..., 4): speed limited, phi_ref = atan(v omega / g) limited."""
    speed = np.asarray(speed_mps, dtype=float)
    omega = np.asarray(turn_rate_rps, dtype=float)
    _check_finite("speed_mps", speed)
    _check_finite("turn_rate_rps", omega)
    v = np.clip(speed, limits.min_speed_mps, limits.max_speed_mps)
    # The coordinated turn at the speed that will be flown, then the porting profile's limits.
    bank = coordinated_bank_rad(v, omega, gravity_mps2=limits.gravity_mps2)
    return attitude_reference(limits, bank, v)


def velocity_reference_scalar(
    limits: GuidanceLimits, speed_mps: float, turn_rate_rps: float
) -> tuple[float, float]:
    """:func:`velocity_reference` of one vehicle: ``(r[0], r[3])`` (the other two are 0).

    The same arithmetic in the same order on floats (the clips are exact, the
    bank is numpy's ``arctan`` of the same product), so the reference is
    bit-identical to the array version (tested); about 10x cheaper per call,
    which a host of a hundred vehicles pays a hundred times per tick.
    """
    speed = float(speed_mps)
    omega = float(turn_rate_rps)
    if not math.isfinite(speed):
        raise ValueError(f"speed_mps must be finite, got {speed}")
    if not math.isfinite(omega):
        raise ValueError(f"turn_rate_rps must be finite, got {omega}")
    lo, hi = limits.min_speed_mps, limits.max_speed_mps
    v = min(max(speed, lo), hi)
    bank = float(np.arctan(v * omega / limits.gravity_mps2))
    if not math.isfinite(bank):
        raise ValueError(f"bank_rad must be finite, got {bank}")
    max_bank = limits.max_bank_rad
    return v - limits.trim_speed_mps, min(max(bank, -max_bank), max_bank)


def attitude_reference(
    limits: GuidanceLimits,
    bank_rad: NDArray[np.float64] | float,
    speed_mps: NDArray[np.float64] | float,
) -> NDArray[np.float64]:
    """Porting profile: (bank, speed) -> r (..., 4), both limited."""
    bank = np.asarray(bank_rad, dtype=float)
    speed = np.asarray(speed_mps, dtype=float)
    _check_finite("bank_rad", bank)
    _check_finite("speed_mps", speed)
    v = np.clip(speed, limits.min_speed_mps, limits.max_speed_mps)
    r = np.zeros((*np.broadcast(v, bank).shape, 4))
    r[..., 0] = v - limits.trim_speed_mps
    r[..., 3] = np.clip(bank, -limits.max_bank_rad, limits.max_bank_rad)
    return r


def prefilter_coefficient(time_constant_s: float, dt_s: float) -> float:
    """Discrete pole a of the first-order prefilter r += (1 - a)(r_cmd - r); 0 = no filter."""
    if not (np.isfinite(time_constant_s) and time_constant_s >= 0.0):
        raise ValueError(f"prefilter time constant must be >= 0, got {time_constant_s}")
    return 0.0 if time_constant_s == 0.0 else float(np.exp(-dt_s / time_constant_s))


# --- navigation laws (turn-rate commands for velocity_reference) ------------------------

LOITER_CONVERGENCE = 1.0
"""Vector-field gain k of :func:`loiter_turn_rate_rps` (how sharply it joins the circle)."""
COURSE_GAIN_PER_S = 0.5
"""Turn rate per radian of course error, 1/s (loiter, legs and heading hold)."""
LINE_APPROACH_RAD = math.pi / 3
"""Course of approach to a leg from far off it, rad (chi_inf of the straight-line field)."""
LINE_CONVERGENCE_PER_M = 0.02
"""Gain of the straight-line field, 1/m (at 50 m off the leg it approaches at chi_inf / 2)."""


def wrap_pi(angle_rad: float) -> float:
    """Angle in [-pi, pi)."""
    return (angle_rad + math.pi) % math.tau - math.pi


def loiter_turn_rate_rps(
    north_m: float,
    east_m: float,
    course_rad: float,
    centre_m: tuple[float, float],
    radius_m: float,
    speed_mps: float,
    direction: int = 1,
) -> float:
    """Turn rate that joins and holds a circle of ``radius_m`` round ``centre_m``.

    A vector field: the desired course is the tangent on the circle, turning
    toward the centre (``atan`` of the scaled radial error) off it:
    ``chi_d = gamma + direction (pi/2 + atan(k (d - R) / R))``, ``gamma`` the
    bearing of the vehicle from the centre; the command is the circle's own
    rate ``direction v / R`` near it plus :data:`COURSE_GAIN_PER_S` times the
    course error. ``direction`` +1 is clockwise seen from above (right turns).
    Far from the centre the desired course points at it: the same law flies
    home (RTL) and circles there.
    """
    dn, de = north_m - centre_m[0], east_m - centre_m[1]
    distance = math.hypot(dn, de)
    gamma = math.atan2(de, dn)
    radial = math.atan(LOITER_CONVERGENCE * (distance - radius_m) / radius_m)
    desired = gamma + direction * (0.5 * math.pi + radial)
    feed_forward = direction * speed_mps / radius_m if distance < 2.0 * radius_m else 0.0
    return feed_forward + COURSE_GAIN_PER_S * wrap_pi(desired - course_rad)


def line_turn_rate_rps(
    north_m: float,
    east_m: float,
    course_rad: float,
    start_m: tuple[float, float],
    end_m: tuple[float, float],
) -> float:
    """Turn rate that joins and follows the straight leg from ``start_m`` to ``end_m``.

    The straight-line vector field of fixed-wing path following: with
    ``chi_q`` the leg's course and ``e`` the signed cross-track error (right
    of the leg positive), the desired course is
    ``chi_d = chi_q - chi_inf (2 / pi) atan(k e)`` (:data:`LINE_APPROACH_RAD`,
    :data:`LINE_CONVERGENCE_PER_M`), flown with :data:`COURSE_GAIN_PER_S`
    times the course error. A leg of zero length points at its end.
    """
    leg_n, leg_e = end_m[0] - start_m[0], end_m[1] - start_m[1]
    if math.hypot(leg_n, leg_e) < 1e-6:
        desired = math.atan2(end_m[1] - east_m, end_m[0] - north_m)
    else:
        chi_q = math.atan2(leg_e, leg_n)
        dn, de = north_m - start_m[0], east_m - start_m[1]
        cross_m = -dn * math.sin(chi_q) + de * math.cos(chi_q)
        desired = chi_q - LINE_APPROACH_RAD * (2.0 / math.pi) * math.atan(
            LINE_CONVERGENCE_PER_M * cross_m
        )
    return COURSE_GAIN_PER_S * wrap_pi(desired - course_rad)


def leg_passed(
    north_m: float, east_m: float, start_m: tuple[float, float], end_m: tuple[float, float]
) -> bool:
    """Whether the vehicle is past the leg's end (its along-track distance beyond the leg)."""
    leg_n, leg_e = end_m[0] - start_m[0], end_m[1] - start_m[1]
    length_sq = leg_n * leg_n + leg_e * leg_e
    if length_sq < 1e-12:
        return True
    along = (north_m - start_m[0]) * leg_n + (east_m - start_m[1]) * leg_e
    return along >= length_sq
