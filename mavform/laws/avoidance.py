"""Semi-rigid collision avoidance: eq 9-13 of the paper, in NED signs.

Each follower feels a virtual repulsive force from the closest obstacle on
its left and the closest on its right (eq 10, calibrated by eq 11). The forces
pass through the inverse mechanical impedance ``1 / (K_I s^2 + K_D s + K_E)``
(eq 12-13), discretised exactly (zero-order hold of its state-space form), and
become a speed increment ``v_v >= 0`` and a turn-rate increment ``omega_v``
that turns the follower AWAY from the nearer side (a right-hand obstacle gives
``omega_v < 0``). Eq 9 then adds them to the PI commands.

The paper gives no scaling from force to m/s and rad/s; ``output_scale``
multiplies both increments (a design parameter, see README.md, "Outer loop").
Arrays carry one entry per follower; obstacles are passed as arrays too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mavform.laws import neighbours

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class ImpedanceConfig:
    """Mechanical impedance ``Phi(s) = K_I s^2 + K_D s + K_E`` (Table I)."""

    k_i: float = 0.1
    """Inertia term K_I (Table I's "KI")."""
    k_d: float = 0.2
    """Damping term K_D (Table I's "KB")."""
    k_e: float = 1.0
    """Stiffness term K_E (Table I's "KK")."""


AvoidanceLaw = Literal["paper", "protected"]
"""``paper``: eq 9-13 alone, followers only, as printed. ``protected`` (the
default): every UAV, the leader included, runs eq 9-13 damped and scaled per
channel with the side of each obstacle held, under a look-ahead safety filter
(:mod:`mavform.laws.protected`)."""

AVOIDANCE_LAWS: tuple[str, ...] = ("paper", "protected")
"""The values of ``[avoidance] law``."""


@dataclass(frozen=True)
class AvoidanceConfig:
    """Parameters of the semi-rigid avoidance (eq 9-13, Table I) and of the protected law."""

    enabled: bool = True
    """Whether avoidance acts at all (``--no-avoidance`` turns it off)."""
    law: AvoidanceLaw = "protected"
    """Which avoidance flies: ``paper`` (eq 9-13 alone) or ``protected`` (the default)."""
    alpha: float = 2.0
    """Exponent of the force law (eq 10)."""
    d_max_m: float = 100.0
    """Distance below which an obstacle repels, m (eq 10)."""
    d_min_m: float = 50.0
    """Distance at which the force reaches f_max, m (eq 11)."""
    f_max: float = 2.5
    """Force at d_min (eq 11)."""
    impedance: ImpedanceConfig = field(default_factory=ImpedanceConfig)
    """The impedance filter Phi (eq 12-13)."""
    output_scale: float = 1.5
    """Force units -> m/s for v_v and rad/s for omega_v (the paper is silent)."""
    active_threshold: float = 1e-3
    """Filtered outputs below this (force units) count as inactive."""
    # --- the protected law only (the paper is silent on all of these) ---
    speed_scale_mps: float = 0.0
    """Protected: v_v per unit of filtered force, m/s (eq 12)."""
    turn_scale_rps: float = 0.12
    """Protected: omega_v per unit of filtered force, rad/s (eq 13)."""
    damping_ratio: float = 1.0
    """Protected: damping of Phi^-1; K_D = 2 zeta sqrt(K_I K_E) replaces Table I's K_D."""
    core_members: bool = False
    """Protected: whether the core (eq 10-13) repels formation members too (the paper's
    choice) or only traffic. Off: members are left to the look-ahead, which predicts
    their motion; the core's balance against the formation law can hold two members
    that must swap sides beside each other, off their slots, indefinitely."""
    side_hold_m: float = 20.0
    """Protected: an obstacle keeps the side it entered d_max on until beyond d_max + this, m."""
    margin_m: float = 10.0
    """Protected: the look-ahead keeps d_min + margin_m predicted, m."""
    horizon_s: float = 30.0
    """Protected: how far ahead the look-ahead predicts encounters, s."""
    member_horizon_s: float = 10.0
    """Protected: how far ahead encounters with formation members are predicted, s."""
    bank_limit_deg: float = 30.0
    """Protected: bank limit of every command (the avoidance turn and the rejoin), deg."""
    rejoin_intercept_deg: float = 30.0
    """Protected: the PI's lateral correction is bounded to v_L sin(this), deg (eq 8)."""
    rejoin_turn_rate_dps: float = 10.0
    """Protected: the PI's turn-rate command (not the avoidance's) is bounded to this, deg/s."""
    slot_rate_ratio: float = 0.5
    """Protected: the leader's turn fed forward moves a slot at most this x v_L, m/s per m/s."""
    preview_s: float = 1.0
    """Protected: the nominal heading is where the nominal turn rate points in this time, s."""
    reaction_s: float = 0.5
    """Protected: straight flight the look-ahead allows before a turn starts, s."""
    leader_return_gain: float = 0.1
    """Protected: the leader turns back to its planned heading at this rate per rad, 1/s."""
    traffic_max_speed_mps: float = 100.0
    """Protected: reported traffic velocities above this are not believed, m/s."""
    traffic_coast_s: float = 5.0
    """Protected: a traffic track is dead-reckoned this long after its last report, s."""
    fault_trim_hold_s: float = 2.0
    """Protected: a follower whose actuator fault is reported flies the leader's nominal
    (trim) speed this long while its MRAC accommodates the fault, s (0: off). Away from
    trim the MRAC's normalised adaptation is slower and a 25 deg stuck aileron can depart
    (docs/outer-loop.md, "A faulty follower flies its trim speed for 2 s")."""

    @property
    def force_gain(self) -> float:
        """Calibration ``c = F_max / (d_max - d_min)^alpha`` (eq 11)."""
        return float(self.f_max / (self.d_max_m - self.d_min_m) ** self.alpha)

    @property
    def protected_impedance(self) -> ImpedanceConfig:
        """Phi with the protected law's damping: ``K_D = 2 zeta sqrt(K_I K_E)``."""
        imp = self.impedance
        k_d = 2.0 * self.damping_ratio * math.sqrt(imp.k_i * imp.k_e)
        return ImpedanceConfig(k_i=imp.k_i, k_d=k_d, k_e=imp.k_e)


def repulsive_force(distance_m: ArrayLike, config: AvoidanceConfig) -> FloatArray:
    """Eq 10: ``F = c (d_max - d)^alpha`` for ``d < d_max``, else 0 (d >= 0)."""
    d = np.asarray(distance_m, dtype=float)
    gap = np.clip(config.d_max_m - d, 0.0, None)
    return np.where(d < config.d_max_m, config.force_gain * gap**config.alpha, 0.0)


@dataclass(frozen=True)
class SideSelection:
    """Closest obstacle on each side of every follower (eq 10's d_o)."""

    left_m: FloatArray
    """Distance to the closest left obstacle, m (inf when none)."""
    left_index: IntArray
    """Its column in the obstacle arrays (-1 when none)."""
    right_m: FloatArray
    """Distance to the closest right obstacle, m (inf when none)."""
    right_index: IntArray
    """Its column in the obstacle arrays (-1 when none)."""
    closest_m: FloatArray
    """Distance to the closest obstacle on either side, m (inf when none)."""


def closest_left_right(
    north_m: ArrayLike,
    east_m: ArrayLike,
    heading_rad: ArrayLike,
    obstacle_north_m: ArrayLike,
    obstacle_east_m: ArrayLike,
    exclude: ArrayLike | None = None,
    within_m: float | None = None,
) -> SideSelection:
    """Closest obstacle left and right of each follower's heading.

    An obstacle is on the right when its bearing relative to the heading is in
    [0, pi) (NED: clockwise positive), on the left otherwise. ``exclude`` is an
    (n, m) mask of pairs to ignore (a UAV never avoids itself). With
    ``within_m`` only obstacles closer than that get a side (farther ones count
    as none; ``closest_m`` still covers all): the bearings, the costly part,
    are then computed for the near pairs only. Avoidance passes d_max, beyond
    which eq 10 gives no force.
    """
    n_x = np.atleast_1d(np.asarray(north_m, dtype=float))
    e_x = np.atleast_1d(np.asarray(east_m, dtype=float))
    psi = np.atleast_1d(np.asarray(heading_rad, dtype=float))
    o_n = np.atleast_1d(np.asarray(obstacle_north_m, dtype=float))
    o_e = np.atleast_1d(np.asarray(obstacle_east_m, dtype=float))
    n, m = n_x.size, o_n.size
    if m == 0:
        inf = np.full(n, np.inf)
        none = np.full(n, -1, dtype=np.int64)
        return SideSelection(inf, none, inf.copy(), none.copy(), inf.copy())
    if within_m is not None and n * m >= neighbours.INDEX_MIN_PAIRS:
        mask = None if exclude is None else np.asarray(exclude, dtype=bool)
        return SideSelection(
            *neighbours.closest_sides_indexed(n_x, e_x, psi, o_n, o_e, mask, within_m)
        )
    dn = o_n[None, :] - n_x[:, None]
    de = o_e[None, :] - e_x[:, None]
    dist = np.hypot(dn, de)
    valid = np.isfinite(dist)
    if exclude is not None:
        valid &= ~np.asarray(exclude, dtype=bool)
    if within_m is None:
        bearing = (np.arctan2(de, dn) - psi[:, None] + np.pi) % (2.0 * np.pi) - np.pi
        right = bearing >= 0.0
        d_right = np.where(valid & right, dist, np.inf)
        d_left = np.where(valid & ~right, dist, np.inf)
        closest = np.minimum(d_right, d_left).min(axis=1)
    else:
        closest = np.where(valid, dist, np.inf).min(axis=1)
        r, c = np.nonzero(valid & (dist < within_m))
        d_near = dist[r, c]
        bearing = (np.arctan2(de[r, c], dn[r, c]) - psi[r] + np.pi) % (2.0 * np.pi) - np.pi
        right = bearing >= 0.0
        d_right = np.full((n, m), np.inf)
        d_left = np.full((n, m), np.inf)
        d_right[r[right], c[right]] = d_near[right]
        d_left[r[~right], c[~right]] = d_near[~right]
    i_right = np.argmin(d_right, axis=1)
    i_left = np.argmin(d_left, axis=1)
    rows = np.arange(n)
    right_m = d_right[rows, i_right]
    left_m = d_left[rows, i_left]
    return SideSelection(
        left_m=left_m,
        left_index=np.where(np.isfinite(left_m), i_left, -1).astype(np.int64),
        right_m=right_m,
        right_index=np.where(np.isfinite(right_m), i_right, -1).astype(np.int64),
        closest_m=closest,
    )


ZohFloats = tuple[float, float, float, float, float, float]
"""One Phi^-1 channel's ZOH ``(a00, a01, a10, a11, b0, b1)`` as floats."""


def zoh_floats(ad: FloatArray, bd: FloatArray) -> ZohFloats:
    """One Phi^-1 channel's ZOH ``(a00, a01, a10, a11, b0, b1)`` as floats, for the scalar
    kernels (:func:`impedance_zoh` gives the arrays)."""
    return (
        float(ad[0, 0]),
        float(ad[0, 1]),
        float(ad[1, 0]),
        float(ad[1, 1]),
        float(bd[0]),
        float(bd[1]),
    )


def impedance_step(
    x: list[float],
    f_l: float,
    f_r: float,
    zoh: ZohFloats,
) -> tuple[float, float, float, float]:
    """One exact-ZOH step of the four Phi^-1 channels of eq 12-13, for the scalar kernels.

    ``x`` = ``[y_l, y_l', y_r, y_r', y_2, y_2', y_3, y_3']`` is updated in place:
    the left and right channels filter the forces ``f_l``, ``f_r``; channel 2
    (v_v, eq 13) filters ``f_l sin(y_l) + f_r sin(y_r)`` and channel 3 (omega_v)
    ``f_l - f_r``, each through ``zoh`` (:func:`zoh_floats`). Returns
    ``(y_2, y_2', y_3, y_3')``. The paper law's kernel and the protected law's
    share it (the same float operations in the same order, so the same bits).
    """
    a00, a01, a10, a11, b0, b1 = zoh
    y0 = x[0] * a00 + x[1] * a01 + f_l * b0
    y0d = x[0] * a10 + x[1] * a11 + f_l * b1
    y1 = x[2] * a00 + x[3] * a01 + f_r * b0
    y1d = x[2] * a10 + x[3] * a11 + f_r * b1
    u2 = f_l * math.sin(y0) + f_r * math.sin(y1)
    u3 = f_l - f_r
    y2 = x[4] * a00 + x[5] * a01 + u2 * b0
    y2d = x[4] * a10 + x[5] * a11 + u2 * b1
    y3 = x[6] * a00 + x[7] * a01 + u3 * b0
    y3d = x[6] * a10 + x[7] * a11 + u3 * b1
    x[:] = (y0, y0d, y1, y1d, y2, y2d, y3, y3d)
    return y2, y2d, y3, y3d


IMPEDANCE_KIND = "impedance-zoh/1"
"""The precomputed table's kind of :func:`impedance_zoh`: ``expm`` of the augmented matrix."""


def impedance_augmented(impedance: ImpedanceConfig, dt_s: float) -> FloatArray:
    """``[[A, B], [0, 0]] dt`` of ``Phi^-1``: the matrix whose ``expm`` is the exact ZOH."""
    a = np.array([[0.0, 1.0], [-impedance.k_e / impedance.k_i, -impedance.k_d / impedance.k_i]])
    b = np.array([0.0, 1.0 / impedance.k_i])
    aug = np.zeros((3, 3))
    aug[:2, :2] = a * dt_s
    aug[:2, 2] = b * dt_s
    return aug


def impedance_phi(
    impedance: ImpedanceConfig, dt_s: float, *, precomputed: bool = True
) -> FloatArray:
    """``expm`` of :func:`impedance_augmented` (3 x 3).

    ``precomputed``: a result in :mod:`mavlayer.precomputed`'s table (the bundled
    impedances at the tick rates, the same bits) is read from it, without scipy.
    """
    aug = impedance_augmented(impedance, dt_s)
    if precomputed:
        from mavlayer.precomputed import lookup

        found = lookup(IMPEDANCE_KIND, (aug,))
        if found is not None:
            return found[0]
    # Imported here, not with the module: scipy.linalg costs about 0.25 s of start-up,
    # and ``mavform run`` imports this module (the scenario loader does) before it
    # starts the vehicles; the design then runs while they start (runner.run_scenario).
    import scipy.linalg

    phi: FloatArray = scipy.linalg.expm(aug)
    return phi


def impedance_zoh(
    impedance: ImpedanceConfig, dt_s: float, *, precomputed: bool = True
) -> tuple[FloatArray, FloatArray]:
    """Exact zero-order-hold ``(Ad, Bd)`` of ``Phi^-1 = 1 / (K_I s^2 + K_D s + K_E)``.

    State ``[y, y']``, output ``y``: ``K_I y'' + K_D y' + K_E y = u``. Views of
    :func:`impedance_phi` (``precomputed`` as there).
    """
    phi = impedance_phi(impedance, dt_s, precomputed=precomputed)
    return phi[:2, :2], phi[:2, 2]


class ImpedanceFilter:
    """A bank of ``Phi^-1`` filters, one per entry of ``shape`` (eq 12-13).

    The input sampled at the end of a step is held over that step (exact ZOH),
    so the output responds in the same tick without an extra sample of delay.
    """

    def __init__(self, impedance: ImpedanceConfig, shape: int | tuple[int, ...]) -> None:
        self.impedance = impedance
        self.state = np.zeros((*np.atleast_1d(shape).tolist(), 2))
        """Filter states ``[y, y']`` per channel."""
        self._cache: dict[float, tuple[FloatArray, FloatArray]] = {}

    def reset(self) -> None:
        """Return every channel to rest."""
        self.state[:] = 0.0

    @property
    def output(self) -> FloatArray:
        """Current outputs ``y`` per channel."""
        return self.state[..., 0]

    def matrices(self, dt_s: float) -> tuple[FloatArray, FloatArray]:
        """The ZOH ``(Ad, Bd)`` for ``dt_s`` (cached per step length)."""
        key = round(float(dt_s), 9)  # tick times differ by float rounding only
        if key not in self._cache:
            self._cache[key] = impedance_zoh(self.impedance, key)
        return self._cache[key]

    def step(self, u: ArrayLike, dt_s: float) -> FloatArray:
        """Advance by ``dt_s`` with input ``u`` held; return the new outputs."""
        ad, bd = self.matrices(dt_s)
        u_arr = np.asarray(u, dtype=float)
        self.state = self.state @ ad.T + u_arr[..., None] * bd
        return self.state[..., 0].copy()


@dataclass(frozen=True)
class AvoidanceOutput:
    """One tick of avoidance for every follower (arrays of shape (n,))."""

    speed_mps: FloatArray
    """Speed increment v_v >= 0, m/s (eq 13)."""
    turn_rate_rps: FloatArray
    """Turn-rate increment omega_v, rad/s, away from the nearer obstacle (eq 13)."""
    active: BoolArray
    """A force acts or the filtered increments have not yet died out."""
    against_index: IntArray
    """Column of the obstacle avoided (the closer side; last one while fading), -1 none."""
    closest_m: FloatArray
    """Distance to the closest obstacle considered, m (inf when none)."""
    force_left: FloatArray
    """F_L this tick (eq 10)."""
    force_right: FloatArray
    """F_R this tick (eq 10)."""


class Avoidance:
    """Eq 9-13 for ``n`` followers: explicit filter state, a ``step`` per tick."""

    def __init__(self, config: AvoidanceConfig, n: int) -> None:
        self.config = config
        self.n = int(n)
        # channels: psi_cL, psi_cR, v_v, omega_v
        self.filters = ImpedanceFilter(config.impedance, (self.n, 4))

    def step(
        self,
        dt_s: float,
        north_m: ArrayLike,
        east_m: ArrayLike,
        heading_rad: ArrayLike,
        obstacle_north_m: ArrayLike,
        obstacle_east_m: ArrayLike,
        exclude: ArrayLike | None = None,
    ) -> AvoidanceOutput:
        """Forces from the obstacles now, filtered, as (v_v, omega_v) increments.

        ``against_index`` is a column of the obstacle arrays of this call, -1
        when nothing is within d_max (the increments may still be fading out).
        """
        cfg = self.config
        sel = closest_left_right(
            north_m, east_m, heading_rad, obstacle_north_m, obstacle_east_m, exclude, cfg.d_max_m
        )
        f_l = repulsive_force(sel.left_m, cfg)
        f_r = repulsive_force(sel.right_m, cfg)
        if not cfg.enabled:
            f_l = np.zeros_like(f_l)
            f_r = np.zeros_like(f_r)
        fl = self.filters
        # eq 12: psi_cL, psi_cR first; they feed v_v through their sines.
        psi_in = np.stack([f_l, f_r], axis=1)
        u = np.zeros((self.n, 4))
        u[:, :2] = psi_in
        # The v_v input uses psi_c after this step's update (same tick).
        ad, bd = fl.matrices(dt_s)
        psi_next = (fl.state[:, :2, :] @ ad.T + psi_in[..., None] * bd)[..., 0]
        u[:, 2] = f_l * np.sin(psi_next[:, 0]) + f_r * np.sin(psi_next[:, 1])
        # eq 13 in NED: a left obstacle turns right (+), a right one left (-).
        u[:, 3] = f_l - f_r
        y = fl.step(u, dt_s)
        v_v = cfg.output_scale * np.maximum(y[:, 2], 0.0)
        w_v = cfg.output_scale * y[:, 3]
        in_range = (f_l > 0.0) | (f_r > 0.0)
        # The tail counts while any filter state (output or its rate) is alive,
        # so an oscillating output crossing zero does not split an episode.
        imp = cfg.impedance
        omega_n = math.sqrt(imp.k_e / imp.k_i)
        st = fl.state[:, 2:, :]
        amplitude = np.sqrt(st[..., 0] ** 2 + (st[..., 1] / omega_n) ** 2)
        tail = np.max(amplitude, axis=1) > cfg.active_threshold
        active = in_range | tail
        # Sides are known within d_max only; the nearer one is in range when any is.
        closer_right = sel.right_m <= sel.left_m
        nearest = np.where(closer_right, sel.right_index, sel.left_index)
        closest = sel.closest_m
        return AvoidanceOutput(
            speed_mps=v_v,
            turn_rate_rps=w_v,
            active=np.asarray(active, dtype=bool),
            against_index=np.where(in_range, nearest, -1).astype(np.int64),
            closest_m=closest,
            force_left=f_l,
            force_right=f_r,
        )
