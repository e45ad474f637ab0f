"""Outer loop: the leader-follower PI law of eq 8 (corrected) with anti-windup.

The law inverts ``M = [[cos e, -D sin e], [sin e, D cos e]]`` (determinant D,
so the control point D must be positive) so that each error obeys
``e' = -kP e - kI int e`` (docs/equations.md, "Outer loop"). Commands are limited to
a speed band and to the turn rate a bank limit allows at the current speed
(coordinated turn ``omega = g tan(phi) / v``). The integrators use conditional
integration: they hold while a command saturates or avoidance acts, which keeps
them from winding up during a manoeuvre (the paper is silent; docs/equations.md
notes tens of seconds of recovery without it).

State is explicit (one integrator pair per follower, numpy arrays) and is
advanced by :meth:`FormationLaw.step`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mavlayer.errors import MavformError
from mavlayer.flight import coordinated_turn_rate_rps_scalar

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

"""Standard gravity, m/s^2 (coordinated turn)."""


class FormationLawError(MavformError, ValueError):
    """Raised for an impossible outer-loop configuration."""


@dataclass(frozen=True)
class OuterLoopConfig:
    """Gains, control point and command limits of the PI law (eq 8)."""

    k1p: float = 0.2
    """Forward proportional gain k1P, 1/s."""
    k1i: float = 0.005
    """Forward integral gain k1I, 1/s^2."""
    k2p: float = 0.2
    """Lateral proportional gain k2P, 1/s."""
    k2i: float = 0.005
    """Lateral integral gain k2I, 1/s^2."""
    control_point_m: float = 10.0
    """Distance D of the control point ahead of the centre of mass, m (> 0)."""
    speed_min_ratio: float = 0.5
    """Lowest speed command as a multiple of the leader's nominal speed."""
    speed_max_ratio: float = 2.0
    """Highest speed command as a multiple of the leader's nominal speed."""
    speed_min_mps: float | None = None
    """Absolute lowest speed command, m/s; overrides the ratio when set."""
    speed_max_mps: float | None = None
    """Absolute highest speed command, m/s; overrides the ratio when set."""
    bank_limit_deg: float = 60.0
    """Bank limit that bounds the turn-rate command at the current speed, deg."""
    rate_hz: float = 20.0
    """Manager (outer-loop) rate, Hz."""
    anti_windup: bool = True
    """Hold the integrators while a command saturates or avoidance acts."""

    def speed_limits_mps(self, leader_speed_mps: float) -> tuple[float, float]:
        """The speed band ``(min, max)`` for a leader flying ``leader_speed_mps``."""
        lo = (
            self.speed_min_mps
            if self.speed_min_mps is not None
            else self.speed_min_ratio * leader_speed_mps
        )
        hi = (
            self.speed_max_mps
            if self.speed_max_mps is not None
            else self.speed_max_ratio * leader_speed_mps
        )
        return float(lo), float(hi)


def max_turn_rate_rps(speed_mps: ArrayLike, bank_limit_rad: float) -> FloatArray:
    """Turn rate a coordinated turn at ``bank_limit_rad`` gives at ``speed_mps``."""
    v = np.asarray(speed_mps, dtype=float)
    return np.asarray(coordinated_turn_rate_rps_scalar(v, bank_limit_rad, min_speed_mps=0.1))


def pi_command(
    e_f_m: ArrayLike,
    e_l_m: ArrayLike,
    int_e_f_ms: ArrayLike,
    int_e_l_ms: ArrayLike,
    d_f_m: ArrayLike,
    d_l_m: ArrayLike,
    heading_error_rad: ArrayLike,
    leader_speed_mps: ArrayLike,
    leader_turn_rate_rps: ArrayLike,
    config: OuterLoopConfig,
) -> tuple[FloatArray, FloatArray]:
    """Unlimited ``(v*, omega*)`` of eq 8 (corrected, docs/equations.md)::

    [v*, omega*] = M^-1 [ -(k1P e_f + k1I int e_f) + v_L - d_l omega_L ;
                          -(k2P e_l + k2I int e_l) + d_f omega_L ]
    """
    e_psi = np.asarray(heading_error_rad, dtype=float)
    w_l = np.asarray(leader_turn_rate_rps, dtype=float)
    a = (
        -(config.k1p * np.asarray(e_f_m, dtype=float) + config.k1i * np.asarray(int_e_f_ms))
        + np.asarray(leader_speed_mps, dtype=float)
        - np.asarray(d_l_m, dtype=float) * w_l
    )
    b = (
        -(config.k2p * np.asarray(e_l_m, dtype=float) + config.k2i * np.asarray(int_e_l_ms))
        + np.asarray(d_f_m, dtype=float) * w_l
    )
    c, s = np.cos(e_psi), np.sin(e_psi)
    d = config.control_point_m
    return c * a + s * b, (-s * a + c * b) / d


@dataclass(frozen=True)
class PIOutput:
    """One tick of the PI law for every follower (arrays of shape (n,))."""

    speed_mps: FloatArray
    """Limited speed command v*, m/s."""
    turn_rate_rps: FloatArray
    """Limited turn-rate command omega*, rad/s."""
    saturated: BoolArray
    """Whether either command hit its limit this tick."""


class FormationLaw:
    """The PI law of eq 8 for ``n`` followers with explicit integrator state."""

    def __init__(self, config: OuterLoopConfig, n: int) -> None:
        if not (config.control_point_m > 0.0 and math.isfinite(config.control_point_m)):
            raise FormationLawError(
                f"control_point_m: must be positive (M has determinant D), got "
                f"{config.control_point_m}"
            )
        self.config = config
        self.n = int(n)
        self.int_e_f_ms = np.zeros(self.n)
        """Integral of e_f, m s, one per follower."""
        self.int_e_l_ms = np.zeros(self.n)
        """Integral of e_l, m s, one per follower."""

    def reset(self, mask: ArrayLike | None = None) -> None:
        """Zero the integrators of the followers in ``mask`` (all when None)."""
        if mask is None:
            self.int_e_f_ms[:] = 0.0
            self.int_e_l_ms[:] = 0.0
        else:
            m = np.asarray(mask, dtype=bool)
            self.int_e_f_ms[m] = 0.0
            self.int_e_l_ms[m] = 0.0

    def step(
        self,
        dt_s: float,
        e_f_m: ArrayLike,
        e_l_m: ArrayLike,
        d_f_m: ArrayLike,
        d_l_m: ArrayLike,
        heading_error_rad: ArrayLike,
        leader_speed_mps: ArrayLike,
        leader_turn_rate_rps: ArrayLike,
        speed_now_mps: ArrayLike,
        speed_limits_mps: tuple[ArrayLike, ArrayLike],
        hold: ArrayLike | None = None,
    ) -> PIOutput:
        """Commands from the current integrators, then integrate the errors over ``dt_s``.

        ``speed_limits_mps`` is the ``(min, max)`` band, ``speed_now_mps`` the
        follower's current speed (it sets the turn-rate limit from the bank
        limit). ``hold`` marks followers whose integrators must not move this
        tick (avoidance active); with ``anti_windup`` saturated ones hold too.
        """
        cfg = self.config
        v_raw, w_raw = pi_command(
            e_f_m,
            e_l_m,
            self.int_e_f_ms,
            self.int_e_l_ms,
            d_f_m,
            d_l_m,
            heading_error_rad,
            leader_speed_mps,
            leader_turn_rate_rps,
            cfg,
        )
        v_lo, v_hi = speed_limits_mps
        v_cmd = np.clip(v_raw, v_lo, v_hi)
        w_max = max_turn_rate_rps(speed_now_mps, math.radians(cfg.bank_limit_deg))
        w_cmd = np.clip(w_raw, -w_max, w_max)
        saturated = (v_cmd != v_raw) | (w_cmd != w_raw)
        integrate = np.ones(self.n, dtype=bool)
        if cfg.anti_windup:
            integrate &= ~saturated
            if hold is not None:
                integrate &= ~np.asarray(hold, dtype=bool)
        e_f = np.asarray(e_f_m, dtype=float)
        e_l = np.asarray(e_l_m, dtype=float)
        self.int_e_f_ms = np.where(integrate, self.int_e_f_ms + e_f * dt_s, self.int_e_f_ms)
        self.int_e_l_ms = np.where(integrate, self.int_e_l_ms + e_l * dt_s, self.int_e_l_ms)
        return PIOutput(
            speed_mps=np.asarray(v_cmd, dtype=float),
            turn_rate_rps=np.asarray(w_cmd, dtype=float),
            saturated=np.asarray(saturated, dtype=bool),
        )
