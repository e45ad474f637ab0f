"""Flight physics facts both sides use: gravity and the coordinated turn (eq 1).

A fixed-wing turns by banking. In a coordinated turn (no sideslip, level
flight) turn rate and bank are tied by ``psi' = g tan(phi) / v`` (Liu et al.
2015, eq 1 with the inner loop in place; docs/equations.md "Kinematics"), and
the bank that gives a commanded turn rate is ``phi = atan(v omega / g)`` (the
inner-loop coupling). This module is the only place the relation is written.

Each relation comes in two kernels of the same formula: numpy for batched
callers (arrays or numpy scalars) and :mod:`math` for float callers. The two
differ in the last bit for about one value in two hundred (numpy's SIMD
``tan``/``arctan`` against libm's), so each caller keeps the kernel it has
always used; that keeps lockstep runs byte-identical.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

GRAVITY_MPS2 = 9.80665
"""Standard gravity g, m/s^2 (ISO 80000-3)."""

FloatArray = NDArray[np.float64]


def coordinated_turn_rate_rps(
    speed_mps: ArrayLike,
    bank_rad: ArrayLike,
    *,
    min_speed_mps: float | None = None,
    gravity_mps2: float = GRAVITY_MPS2,
) -> FloatArray:
    """Turn rate of a coordinated turn, ``omega = g tan(phi) / v`` (eq 1), rad/s; numpy kernel.

    ``min_speed_mps`` floors the speed (a near-stalled vehicle would otherwise
    turn infinitely fast).
    """
    v: Any = np.maximum(speed_mps, min_speed_mps) if min_speed_mps is not None else speed_mps
    rate: FloatArray = gravity_mps2 * np.tan(bank_rad) / v
    return rate


def coordinated_turn_rate_rps_scalar(
    speed_mps: float | FloatArray,
    bank_rad: float,
    *,
    min_speed_mps: float | None = None,
    gravity_mps2: float = GRAVITY_MPS2,
) -> float | FloatArray:
    """:func:`coordinated_turn_rate_rps` for one bank angle (:mod:`math` ``tan``).

    ``speed_mps`` may still be an array (one bank limit, many speeds).
    """
    v = speed_mps
    if min_speed_mps is not None:
        v = np.maximum(v, min_speed_mps) if isinstance(v, np.ndarray) else max(v, min_speed_mps)
    return gravity_mps2 * math.tan(bank_rad) / v


def coordinated_bank_rad(
    speed_mps: ArrayLike, turn_rate_rps: ArrayLike, *, gravity_mps2: float = GRAVITY_MPS2
) -> FloatArray:
    """Bank of the coordinated turn at ``turn_rate_rps``, ``phi = atan(v omega / g)``; numpy."""
    v = np.asarray(speed_mps, dtype=float)
    return np.arctan(v * np.asarray(turn_rate_rps, dtype=float) / gravity_mps2)  # type: ignore[no-any-return]


def coordinated_bank_rad_scalar(
    speed_mps: float, turn_rate_rps: float, *, gravity_mps2: float = GRAVITY_MPS2
) -> float:
    """:func:`coordinated_bank_rad` on floats (:mod:`math` kernel)."""
    return math.atan(speed_mps * turn_rate_rps / gravity_mps2)
