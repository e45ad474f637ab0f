"""The protected law's nominal pass for the quiet UAVs of a big formation, as arrays: the same bits.

:meth:`mavform.laws.protected.ProtectedLaw._nominal` computes one UAV's
nominal command a tick: the semi-rigid core (eq 10-13), then the PI law of
eq 2 and eq 8 toward its slot. In a big formation flying its slots, almost
every follower is *quiet*: no traffic within ``d_max``, no side held, its
core's impedance at rest, no fault being held at trim, its leader's state
known. For such a follower the core gives its rest outputs (no force, no
increment) and the nominal is the PI law alone. :func:`pi_law` computes that
law for all the quiet followers of a tick at once.

**Same bits.** numpy's ``+ - * /`` and comparisons are IEEE operations, as
Python's floats are, so :func:`pi_law` writes the scalar code's expressions in
the scalar code's order; ``min`` and ``max`` are Python's (the first argument
wins a tie: :func:`py_min`, :func:`py_max`, which also keep a signed zero where
Python does); the cosines and sines are ``math``'s, per element (numpy's may
differ in the last bit). The remainder of ``_wrap`` is numpy's, which is
Python's float ``%`` (``fmod``, then the divisor's sign). So every command is
the scalar one, bit for bit: tests/unit/test_quiet.py checks it against
``ProtectedLaw._pi`` on random states, and the law against itself with and
without this path on whole formations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

_TAU = 2.0 * math.pi


def py_min(a: FloatArray | float, b: FloatArray | float) -> FloatArray:
    """Python's ``min(a, b)`` element by element: ``b`` only where ``b < a``."""
    return np.where(np.less(b, a), b, a)


def py_max(a: FloatArray | float, b: FloatArray | float) -> FloatArray:
    """Python's ``max(a, b)`` element by element: ``b`` only where ``b > a``."""
    return np.where(np.greater(b, a), b, a)


def math_cos(x: FloatArray) -> FloatArray:
    """``math.cos`` of every element (the scalar law's cosine, bit for bit)."""
    return np.fromiter(map(math.cos, x.tolist()), float, x.size)


def math_sin(x: FloatArray) -> FloatArray:
    """``math.sin`` of every element."""
    return np.fromiter(map(math.sin, x.tolist()), float, x.size)


@dataclass(frozen=True)
class PiGains:
    """What eq 8 with the protected law's limits needs (``ProtectedLaw``'s attributes)."""

    k1p: float
    k1i: float
    k2p: float
    k2i: float
    d_m: float
    """Control-point offset d of eq 2, m."""
    slot_rate_mps: float
    """Bound on the leader turn's feed-forward of the slot's motion, m/s."""
    lateral_max_mps: float
    """Bound on the lateral correction (the rejoin intercept), m/s."""
    rejoin_rate_rps: float
    """Bound on the PI's turn rate (with the bank limit's), rad/s."""
    v_lo_mps: float
    v_hi_mps: float


@dataclass(frozen=True)
class PiInputs:
    """One tick's quiet followers, one element each (1-D float arrays of one length)."""

    north_m: FloatArray
    east_m: FloatArray
    heading_rad: FloatArray
    lead_north_m: FloatArray
    lead_east_m: FloatArray
    lead_heading_rad: FloatArray
    lead_speed_mps: FloatArray
    lead_turn_rate_rps: FloatArray
    slot_f_m: FloatArray
    slot_l_m: FloatArray
    int_f: FloatArray
    int_l: FloatArray
    w_max_rps: FloatArray
    """Each follower's coordinated-turn rate at the bank limit, rad/s."""


@dataclass(frozen=True)
class PiOutputs:
    """``ProtectedLaw._pi``'s results for each follower (not yielding)."""

    v_star_mps: FloatArray
    omega_star_rps: FloatArray
    saturated: BoolArray
    e_f_m: FloatArray
    e_l_m: FloatArray


def pi_law(g: PiGains, x: PiInputs) -> PiOutputs:
    """Eq 2 and eq 8 (corrected) with limits for every element: ``ProtectedLaw._pi``'s bits."""
    dx, dy = x.north_m - x.lead_north_m, x.east_m - x.lead_east_m
    ep = x.heading_rad - x.lead_heading_rad
    cl, sl = math_cos(x.lead_heading_rad), math_sin(x.lead_heading_rad)
    dm = g.d_m
    d_f = dx * cl + dy * sl + dm * math_cos(ep)
    d_l = -dx * sl + dy * cl + dm * math_sin(ep)
    e_f, e_l = d_f - x.slot_f_m, d_l - x.slot_l_m
    e_psi = (ep + math.pi) % _TAU - math.pi
    lw = x.lead_turn_rate_rps
    rate = g.slot_rate_mps
    ff_f = py_max(-rate, py_min(rate, -d_l * lw))
    ff_l = py_max(-rate, py_min(rate, d_f * lw))
    a_fb = -(g.k1p * e_f + g.k1i * x.int_f)
    v_lo, v_hi = g.v_lo_mps, g.v_hi_mps
    a_ff = x.lead_speed_mps + ff_f
    a_lim = py_max(v_lo - a_ff, py_min(v_hi - a_ff, a_fb))
    a = a_lim + a_ff
    b_fb = -(g.k2p * e_l + g.k2i * x.int_l)
    lat = g.lateral_max_mps
    b_lim = py_max(-lat, py_min(lat, b_fb))
    b = b_lim + ff_l
    ce, se = math_cos(e_psi), math_sin(e_psi)
    v_raw = ce * a + se * b
    w_raw = (-se * a + ce * b) / dm
    v_pi = py_min(py_max(v_raw, v_lo), v_hi)
    w_lim = py_min(x.w_max_rps, g.rejoin_rate_rps)
    w_pi = py_min(py_max(w_raw, -w_lim), w_lim)
    saturated = (v_pi != v_raw) | (w_pi != w_raw) | (b_lim != b_fb) | (a_lim != a_fb)
    return PiOutputs(v_pi, w_pi, saturated, e_f, e_l)
