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
"""

from __future__ import annotations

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
