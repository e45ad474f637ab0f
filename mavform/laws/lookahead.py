"""Look-ahead: the closest point of approach (CPA) of two straight, constant-velocity tracks.

With the obstacle's position relative to the UAV ``r`` and its velocity
relative to the UAV ``w`` (both NED, metres and m/s), the distance at time
``t`` ahead is ``|r + w t|``. Its minimum over ``t >= 0`` is at

    t_cpa = max(0, -(r . w) / (w . w))        d_cpa = |r + w t_cpa|

(``t_cpa = 0`` when the two are already diverging or do not move relative to
each other). Over a bounded horizon ``H`` the closest distance is
``|r + w min(t_cpa, H)|``: continuous in every input, which the safety filter
(:mod:`mavform.laws.safety`) relies on to choose headings without jumps.

The side an obstacle passes on is the sign of the cross product ``r x w``
(``r_n w_e - r_e w_n``): positive when its bearing from the UAV increases
(it moves clockwise around the UAV, NED), so one that comes from ahead
passes down the UAV's right side. Every function takes scalars or numpy arrays that broadcast.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mavlayer.records import fast_init

FloatArray = NDArray[np.float64]

STILL_MPS2 = 1e-12
"""``|w|^2`` below this counts as no relative motion (t_cpa = 0), (m/s)^2."""


@fast_init
@dataclass(frozen=True)
class Approach:
    """Closest point of approach of each pair (arrays broadcast from the inputs)."""

    t_cpa_s: FloatArray
    """Time to the closest point of approach, s (0 when diverging or still)."""
    d_cpa_m: FloatArray
    """Distance at it, m (the current distance when diverging or still)."""
    d_horizon_m: FloatArray
    """Closest distance within the horizon, m (``d_cpa`` if ``t_cpa <= H``)."""
    side: FloatArray
    """``sign(r x w)``: +1 the obstacle moves clockwise around the UAV, -1 not, 0 on a line."""


def approach(
    rel_north_m: ArrayLike,
    rel_east_m: ArrayLike,
    rel_north_mps: ArrayLike,
    rel_east_mps: ArrayLike,
    horizon_s: float = np.inf,
) -> Approach:
    """CPA of obstacles at ``r`` (relative position) moving at ``w`` (relative velocity)."""
    rn = np.asarray(rel_north_m, dtype=float)
    re = np.asarray(rel_east_m, dtype=float)
    wn = np.asarray(rel_north_mps, dtype=float)
    we = np.asarray(rel_east_mps, dtype=float)
    t, side = approach_time_side(rn, re, wn, we)
    d = np.hypot(rn + wn * t, re + we * t)
    th = np.minimum(t, horizon_s)
    dh = np.hypot(rn + wn * th, re + we * th)
    return Approach(t_cpa_s=t, d_cpa_m=d, d_horizon_m=dh, side=side)


def approach_time_side(
    rn: FloatArray, re: FloatArray, wn: FloatArray, we: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """:func:`approach`'s ``t_cpa_s`` and ``side`` alone, on float arrays (no distances):
    the safety filter's candidate grid needs only these."""
    ww = wn * wn + we * we
    rw = rn * wn + re * we
    moving = ww > STILL_MPS2
    t = np.maximum(np.where(moving, -rw / np.where(moving, ww, 1.0), 0.0), 0.0)
    return t, np.sign(rn * we - re * wn)


def velocity_ned(speed_mps: ArrayLike, heading_rad: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """``(north, east)`` velocity of a UAV flying ``speed_mps`` on ``heading_rad`` (eq 1)."""
    v = np.asarray(speed_mps, dtype=float)
    psi = np.asarray(heading_rad, dtype=float)
    return v * np.cos(psi), v * np.sin(psi)
