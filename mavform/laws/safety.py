"""The protected law's safety layer: a look-ahead filter on each UAV's (v, omega) command.

It sits on top of the formation law and the semi-rigid avoidance (eq 8-13),
which give a nominal command; it changes that command only when the
manoeuvre the nominal command would fly comes inside ``d_safe`` (d_min plus a
margin) of an obstacle within the horizon. Obstacles are straight-line
tracks at constant velocity: the traffic (:mod:`mavform.laws.traffic`) and
the other formation members (their velocity estimated from their positions;
a shorter horizon, since a member that rejoins its slot does not fly straight).

A candidate command is a new heading ``psi + delta`` and a speed from the
band. It is flown as a pilot would fly it: a reaction time straight ahead, a
coordinated turn at the manoeuvre bank limit to the new heading, then
straight at the new speed. Its predicted separation from obstacle ``j`` is
the smallest distance from the end of the reaction time to the horizon
(:mod:`mavform.laws.lookahead` for the straight part, samples for the turn).
Among the candidates that keep ``d_safe`` from every obstacle the filter is
engaged with, it flies the one closest to the nominal (least heading change,
then least speed change, a slight preference for turning right as the rules
of the air ask head-on); the heading is refined to the boundary by bisection,
so the command does not step between grid points. When none keeps ``d_safe``
(an obstacle already inside it, or reported too late) it flies the one with
the largest predicted separation.

Most near obstacles need no look-ahead: a formation member holding its slot
stays far outside d_safe whatever the nominal command does within its bounds.
The manoeuvre departs from flying on at the current velocity by at most
``|v_nom - v| + |v| |preview|`` metres per second, so the separation it is
predicted to keep is at least the closest approach at the current velocity
minus that drift times the horizon; an obstacle whose bound clears d_safe and
on which no side is held cannot be engaged, and is left out of the look-ahead
(:attr:`SafetyFilter.bound_skip`; the commands are the same bits, tested).

No chatter: when an encounter starts the filter chooses the side each
obstacle will pass on and holds it until that obstacle is behind (diverging
and outside d_safe for both the current and the nominal velocity). The
output is the nominal command itself whenever the nominal is safe, and
otherwise a turn-rate command ``(psi_c - psi) / preview_s`` limited by the
bank limit, which equals the nominal at the boundary: the command is
continuous when the filter lets go.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Hashable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mavform.laws.lookahead import approach_time_side
from mavlayer.flight import coordinated_turn_rate_rps_scalar
from mavlayer.records import fast_init

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


SEARCH_FIRST = 128
"""Candidates predicted first in an engaged search, cheapest bound first (then twice as
many, and so on: :meth:`SafetyFilter._search`). Of the 724 of a 2 deg grid at four speeds,
paper-s1's 331 searches needed 59-123 (p50 87) and threat-crossing's 838 needed up to 105."""

BOUND_EPS_M = 1e-6
"""Margin (m) above d_safe at which the look-ahead's lower bound leaves an obstacle out
(:meth:`SafetyFilter.step`): far above the bound's rounding, far below any decision."""


@dataclass(frozen=True)
class SafetyConfig:
    """Parameters of the look-ahead filter (the paper is silent on all of them)."""

    d_safe_m: float = 60.0
    """Predicted separation the filter keeps, m (d_min plus a margin)."""
    horizon_s: float = 30.0
    """How far ahead encounters with traffic are predicted, s."""
    member_horizon_s: float = 10.0
    """How far ahead encounters with formation members are predicted, s."""
    preview_s: float = 1.0
    """Heading the nominal turn-rate command reaches in this time is its 'nominal heading', s.

    Also the time constant of the heading command ``(psi_c - psi) / preview_s``."""
    bank_limit_rad: float = math.radians(30.0)
    """Bank of the avoidance turn (also the filter's command limit), rad."""
    reaction_s: float = 0.5
    """Straight flight before the turn starts (roll-in), s."""
    heading_step_rad: float = math.radians(2.0)
    """Spacing of the candidate headings, rad (refined by bisection)."""
    refine_steps: int = 6
    """Bisection steps that refine the chosen heading toward the nominal."""
    speed_weight_rad_per_mps: float = math.radians(6.0)
    """Cost of 1 m/s of speed increase, in radians of heading change (outrunning an
    obstacle only postpones the encounter)."""
    slow_weight_rad_per_mps: float = math.radians(2.0)
    """Cost of 1 m/s of speed decrease (letting the obstacle pass ahead), rad per m/s."""
    right_bias_rad: float = math.radians(1.0)
    """Extra cost of a left turn (head-on: both turn right)."""
    turn_samples: int = 4
    """Points at which the separation is checked during the turn."""
    stern_weight_rad: float = math.radians(30.0)
    """Cost of passing ahead of an obstacle (it is astern of the UAV at the closest
    approach): crossing traffic is passed behind, as a give-way aircraft does, rad."""
    duration_weight_rad_per_s: float = math.radians(1.0)
    """Cost of each second until the closest approach: of two safe manoeuvres the one
    that lets the obstacle pass sooner (not one that runs alongside it), rad/s."""
    release_margin_m: float = 10.0
    """A held side is released once the nominal keeps d_safe + this (or it is behind), m."""


@fast_init
@dataclass(frozen=True)
class FilterObstacle:
    """One obstacle as the filter sees it (absolute NED)."""

    key: Hashable
    """Stable identity across ticks (e.g. ``uav-3`` or a traffic track ident)."""
    north_m: float
    east_m: float
    north_mps: float
    east_mps: float
    member: bool = False
    """A formation member (predicted over ``member_horizon_s``)."""


@fast_init
@dataclass(frozen=True)
class FilterDecision:
    """The filter's output for one UAV and tick."""

    speed_mps: float
    """Speed command, m/s (the nominal when not active)."""
    turn_rate_rps: float
    """Turn-rate command, rad/s (the nominal when not active)."""
    active: bool
    """Whether the command differs from the nominal."""
    engaged: tuple[Hashable, ...]
    """Keys of the obstacles an encounter is held with."""
    against: Hashable | None
    """The obstacle with the smallest predicted separation (None: nothing near)."""
    cpa_m: float
    """Predicted closest approach within the horizon at the current velocity, m (inf: none)."""
    t_cpa_s: float
    """Time to it, s (nan when none)."""
    feasible: bool
    """False when no candidate keeps d_safe from every engaged obstacle (best effort flown)."""


class _Geometry:
    """One tick's obstacles relative to one UAV, as lists (arrays made when needed)."""

    def __init__(
        self,
        rn: list[float],
        re: list[float],
        on: list[float],
        oe: list[float],
        horizon: list[float],
        resolve: list[float],
    ) -> None:
        self.lists = (rn, re, on, oe, horizon, resolve)
        """Relative position, obstacle velocity; per obstacle the engagement horizon (how
        far ahead a conflict engages the filter, s) and the resolve horizon (how far
        ahead a candidate must keep d_safe, s; inf: to the closest approach)."""
        self._arrays: tuple[FloatArray, ...] | None = None

    @property
    def arrays(self) -> tuple[FloatArray, ...]:
        """The lists as numpy arrays (for the candidate grid)."""
        if self._arrays is None:
            self._arrays = tuple(np.array(x, dtype=float) for x in self.lists)
        return self._arrays

    def take(self, idx: Sequence[int]) -> _Geometry:
        return _Geometry(*([x[i] for i in idx] for x in self.lists))


class SafetyFilter:
    """Look-ahead filter for any number of UAVs; state = the sides held per (uav, obstacle)."""

    def __init__(self, config: SafetyConfig, *, bound_skip: bool = True) -> None:
        self.config = config
        self.bound_skip = bound_skip
        """Leave out of the nominal look-ahead the near obstacles it provably keeps beyond
        ``d_safe`` (:meth:`step`; False: look at every near one, for the exactness tests)."""
        self.sides: dict[tuple[Hashable, Hashable], float] = {}
        """Side ``sign(r x w)`` each engaged obstacle must pass on, per (uav, obstacle).

        Read it freely; change it only through :meth:`_hold`, :meth:`_release` and
        :meth:`reset`, which keep ``_held_by`` (the obstacles each UAV holds a side
        on), so that a UAV's look-ups cost its own encounters, not the fleet's."""
        self._held_by: dict[Hashable, set[Hashable]] = {}
        self._members: set[Hashable] = set()
        """Keys seen as formation members."""
        n = math.floor(math.pi / config.heading_step_rad)
        offsets = np.arange(-n, n + 1) * config.heading_step_rad
        self._offsets = offsets[np.abs(offsets) < math.pi + 1e-12]
        self._turn_fractions = np.linspace(0.0, 1.0, max(1, config.turn_samples) + 1)
        """Where along the turn its separation is sampled (0 to 1, ``turn_samples`` + 1)."""

    def note_members(self, keys: Iterable[Hashable]) -> None:
        """Record these obstacle keys as formation members (once a tick, before :meth:`step`)."""
        self._members.update(keys)

    def holds(self, uav: Hashable, traffic_only: bool = False) -> bool:
        """Whether ``uav`` is in an encounter (a side held), with traffic only if asked."""
        held = self._held_by.get(uav)
        if not held:
            return False
        if not traffic_only:
            return True
        members = self._members
        return any(key not in members for key in held)

    def holding(self) -> Collection[Hashable]:
        """The UAVs that hold a side on some obstacle (in an encounter)."""
        return self._held_by.keys()

    def reset(self, uav: Hashable | None = None) -> None:
        """Forget held sides (of one UAV, or all)."""
        if uav is None:
            self.sides.clear()
            self._held_by.clear()
            return
        held = self._held_by.pop(uav, None)
        if held:
            for key in held:
                del self.sides[(uav, key)]

    def _hold(self, uav: Hashable, key: Hashable, side: float) -> None:
        """From now on ``uav`` passes obstacle ``key`` on ``side``."""
        self.sides[(uav, key)] = side
        self._held_by.setdefault(uav, set()).add(key)

    def _release(self, uav: Hashable, key: Hashable) -> None:
        """``uav``'s encounter with ``key`` is over."""
        del self.sides[(uav, key)]
        held = self._held_by[uav]
        held.discard(key)
        if not held:
            del self._held_by[uav]

    # --- prediction -------------------------------------------------------------

    def _separation(
        self,
        g: _Geometry,
        psi: float,
        speed_now: float,
        delta: FloatArray,
        speed: FloatArray,
        w_max: float,
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Predicted separation, pass side, 'ahead of it', time to pass: candidates x obstacles.

        ``delta, speed`` are the candidates (heading change, new speed).
        The side is 0 where the obstacle no longer closes after the turn. The
        third array is how far behind the UAV the obstacle is at the closest
        approach (0: abeam or ahead, 1: dead astern): the UAV crosses ahead of it.
        The fourth is the time to the closest approach (0 once diverging), s.
        """
        cfg = self.config
        t_r = cfg.reaction_s
        t_turn = np.abs(delta) / w_max
        t1 = t_r + t_turn  # end of the turn
        turn_dir = np.sign(delta)
        c0, s0 = math.cos(psi), math.sin(psi)
        # (C, k+1) times, from the end of the reaction
        ts = t_r + t_turn[:, None] * self._turn_fractions[None, :]
        tt = ts - t_r
        w = turn_dir[:, None] * w_max
        small = np.abs(w) < 1e-12
        w_safe = np.where(small, 1.0, w)
        ang = w * tt
        own_n = speed_now * t_r * c0 + np.where(
            small, speed_now * tt * c0, speed_now / w_safe * (np.sin(psi + ang) - s0)
        )
        own_e = speed_now * t_r * s0 + np.where(
            small, speed_now * tt * s0, speed_now / w_safe * (c0 - np.cos(psi + ang))
        )
        g_rn, g_re, g_on, g_oe, _, g_resolve = g.arrays
        dn1 = g_rn[None, None, :] + g_on[None, None, :] * ts[..., None] - own_n[..., None]
        de1 = g_re[None, None, :] + g_oe[None, None, :] * ts[..., None] - own_e[..., None]
        d_phase1 = np.hypot(dn1, de1).min(axis=1)  # (C, M)
        r2n, r2e = dn1[:, -1, :], de1[:, -1, :]
        heading = psi + delta
        wn = g_on[None, :] - (speed * np.cos(heading))[:, None]
        we = g_oe[None, :] - (speed * np.sin(heading))[:, None]
        rest = np.maximum(g_resolve[None, :] - t1[:, None], 0.0)
        t_cpa, cpa_side = approach_time_side(r2n, r2e, wn, we)  # after the turn
        closing = t_cpa > 0.0
        t2 = np.minimum(t_cpa, rest)
        d2 = np.hypot(r2n + wn * t2, r2e + we * t2)
        side = np.where(closing, cpa_side, 0.0)
        cn, ce = r2n + wn * t_cpa, r2e + we * t_cpa
        along = cn * np.cos(heading)[:, None] + ce * np.sin(heading)[:, None]
        astern = np.where(
            closing,
            np.minimum(np.maximum(-along / np.maximum(np.hypot(cn, ce), 1.0), 0.0), 1.0),
            0.0,
        )
        t_pass = np.where(closing, t1[:, None] + t_cpa, 0.0)
        return np.minimum(d_phase1, d2), side, astern, t_pass

    def _separation_one(
        self, g: _Geometry, psi: float, speed_now: float, delta: float, speed: float, w_max: float
    ) -> tuple[list[float], list[float], list[float]]:
        """:meth:`_separation` for one candidate, on floats (the every-tick check).

        Returns the separation over the engagement horizon, over the resolve
        horizon, and the pass side.
        """
        cfg = self.config
        t_r = cfg.reaction_s
        sin, cos, hypot = math.sin, math.cos, math.hypot
        t_turn = abs(delta) / w_max
        t1 = t_r + t_turn
        c0, s0 = cos(psi), sin(psi)
        w = math.copysign(w_max, delta) if delta != 0.0 else 0.0
        k = max(1, cfg.turn_samples)
        own: list[tuple[float, float, float]] = []
        base_n, base_e = speed_now * t_r * c0, speed_now * t_r * s0
        for i in range(k + 1):
            tt = t_turn * (i / k)
            if w == 0.0:
                dn, de = base_n + speed_now * tt * c0, base_e + speed_now * tt * s0
            else:
                dn = base_n + speed_now / w * (sin(psi + w * tt) - s0)
                de = base_e + speed_now / w * (c0 - cos(psi + w * tt))
            own.append((t_r + tt, dn, de))
        heading = psi + delta
        vn, ve = speed * cos(heading), speed * sin(heading)
        d_out: list[float] = []
        r_out: list[float] = []
        side_out: list[float] = []
        for rn_j, re_j, on_j, oe_j, hz_j, rs_j in zip(*g.lists, strict=True):
            best = math.inf
            r2n = r2e = 0.0
            for t, dn, de in own:
                r2n = rn_j + on_j * t - dn
                r2e = re_j + oe_j * t - de
                d = hypot(r2n, r2e)
                if d < best:
                    best = d
            wn, we = on_j - vn, oe_j - ve
            ww = wn * wn + we * we
            t2 = max(-(r2n * wn + r2e * we) / ww, 0.0) if ww > 1e-12 else 0.0
            side = 0.0
            if t2 > 0.0:
                cross = r2n * we - r2e * wn
                side = 1.0 if cross > 0.0 else (-1.0 if cross < 0.0 else 0.0)
            te = min(t2, max(hz_j - t1, 0.0))
            d_e = min(best, hypot(r2n + wn * te, r2e + we * te))
            d_out.append(d_e)
            if rs_j == hz_j:  # a member: the two horizons are one (the same value)
                r_out.append(d_e)
            else:
                tr = min(t2, max(rs_j - t1, 0.0))
                r_out.append(min(best, hypot(r2n + wn * tr, r2e + we * tr)))
            side_out.append(side)
        return d_out, r_out, side_out

    def _ok_one(self, d: Sequence[float], side: Sequence[float], held: Sequence[float]) -> bool:
        d_safe = self.config.d_safe_m
        return all(
            dj >= d_safe and (h == 0.0 or s == 0.0 or s == h)
            for dj, s, h in zip(d, side, held, strict=True)
        )

    def _admissible(self, d: FloatArray, side: FloatArray, held: FloatArray) -> BoolArray:
        """Candidates that keep d_safe from every engaged obstacle on its held side."""
        safe = d >= self.config.d_safe_m
        on_side = (held[None, :] == 0.0) | (side == 0.0) | (side == held[None, :])
        return np.asarray(np.all(safe & on_side, axis=1))

    def _candidates(
        self,
        preview: float,
        v_nom: float,
        speed_band_mps: tuple[float, float],
        speed_mps: float,
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The candidate commands ``(delta, speed)`` and each one's cost lower bound.

        Headings ``preview`` plus the grid's offsets, each at the band's ends, the
        nominal and the current speed (clipped to the band, duplicates once); the
        bound is the cost's terms that need no prediction (heading and speed
        change, the right bias): :meth:`_costs` adds the others.
        """
        cfg = self.config
        v_lo, v_hi = speed_band_mps
        speeds = np.unique(np.clip(np.array([v_nom, v_lo, v_hi, speed_mps]), v_lo, v_hi))
        delta_h = preview + self._offsets
        delta = np.repeat(delta_h, speeds.size)
        cand_v = np.tile(speeds, delta_h.size)
        lower: FloatArray = (
            np.abs(delta - preview)
            + cfg.speed_weight_rad_per_mps * np.maximum(cand_v - v_nom, 0.0)
            + cfg.slow_weight_rad_per_mps * np.maximum(v_nom - cand_v, 0.0)
            + cfg.right_bias_rad * (delta < preview)
        )
        return delta, cand_v, lower

    def _costs(self, lower: FloatArray, astern: FloatArray, t_pass: FloatArray) -> FloatArray:
        """Each candidate's cost: ``lower`` (heading and speed change, the right bias) plus
        passing ahead of obstacles and the time until they have passed."""
        cfg = self.config
        cost: FloatArray = (
            lower
            + cfg.stern_weight_rad * astern.sum(axis=1)
            + cfg.duration_weight_rad_per_s * np.minimum(t_pass, 3.0 * cfg.horizon_s).max(axis=1)
        )
        return cost

    def _search(
        self,
        g: _Geometry,
        psi: float,
        speed_now: float,
        delta: FloatArray,
        cand_v: FloatArray,
        w_max: float,
        lower: FloatArray,
        held: FloatArray,
    ) -> tuple[int, bool, FloatArray]:
        """The candidate flown: ``(index, feasible, its pass sides)``.

        The cheapest admissible candidate (the first of equals), else the cheapest
        of those with the largest predicted separation. A candidate's cost is at
        least ``lower`` (the other terms are not negative, and adding them rounds
        no lower), so candidates are predicted cheapest bound first, from
        :data:`SEARCH_FIRST` up, doubling: once an admissible one costs less than
        every bound left out, those cannot be chosen. Each candidate's prediction
        is elementwise, the same bits whichever others share its call
        (tests/unit/test_safety_search.py), so the choice is the one the whole
        grid gives; without an admissible candidate, or with a cost that is not
        a number, the whole grid is predicted.
        """
        n = lower.size
        order = np.argsort(lower, kind="stable")
        size = min(SEARCH_FIRST, n)
        for _ in range(n):
            if size >= n:
                break
            sub = np.sort(order[:size])
            d_c, side, astern, t_pass = self._separation(
                g, psi, speed_now, delta[sub], cand_v[sub], w_max
            )
            cost = self._costs(lower[sub], astern, t_pass)
            ok = self._admissible(d_c, side, held)
            if ok.any():
                cost_ok = cost[ok]
                least = cost_ok.min()
                if np.isfinite(cost_ok).all() and lower[order[size]] > least:
                    best = int(np.flatnonzero(ok & (cost == least))[0])
                    return int(sub[best]), True, side[best]
            size *= 2
        d_c, side, astern, t_pass = self._separation(g, psi, speed_now, delta, cand_v, w_max)
        cost = self._costs(lower, astern, t_pass)
        ok = self._admissible(d_c, side, held)
        feasible = bool(ok.any())
        if feasible:
            best = int(np.argmin(np.where(ok, cost, np.inf)))
        else:
            # Best effort: the largest predicted separation, then the cheapest.
            worst = d_c.min(axis=1)
            top = worst >= worst.max() - 1.0
            best = int(np.argmin(np.where(top, cost, np.inf)))
        return best, feasible, side[best]

    # --- one tick ---------------------------------------------------------------

    def clear_look_ahead(
        self,
        north_m: float,
        east_m: float,
        heading_rad: float,
        speed_mps: float,
        obstacles: Sequence[FilterObstacle],
    ) -> tuple[float, float]:
        """``(cpa_m, t_cpa_s)`` of :meth:`step`, for a UAV known to be clear.

        Clear: it holds no side, and none of ``obstacles`` can be engaged or lies
        within the near test's rounding (:func:`mavform.laws.screen.screen` decides
        it for every UAV at once). :meth:`step` would then change no state and
        return the nominal command, inactive and feasible, engaged with nothing,
        with the closest approach at the current velocity: per obstacle (its
        horizon ``member_horizon_s`` for a member, else ``horizon_s``) the distance
        at the time of closest approach of the relative track, that time clipped
        to ``[0, horizon]``; the smallest of them (``inf``, ``nan`` with none) and
        its time. :meth:`step` computes the same, inline, in its near-test loop (the
        same operations in the same order; tests/unit/test_safety_clear.py).
        """
        cfg = self.config
        h_t, h_m = cfg.horizon_s, cfg.member_horizon_s
        vn0 = speed_mps * math.cos(heading_rad)
        ve0 = speed_mps * math.sin(heading_rad)
        hypot = math.hypot
        cpa_m, t_cpa = math.inf, math.nan
        for o in obstacles:
            rn, re = o.north_m - north_m, o.east_m - east_m
            wn, we = o.north_mps - vn0, o.east_mps - ve0
            ww = wn * wn + we * we
            t = max(-(rn * wn + re * we) / ww, 0.0) if ww > 1e-12 else 0.0
            th = min(t, h_m if o.member else h_t)
            d = hypot(rn + wn * th, re + we * th)
            if d < cpa_m:
                cpa_m, t_cpa = d, th
        return cpa_m, t_cpa

    def step(
        self,
        uav: Hashable,
        north_m: float,
        east_m: float,
        heading_rad: float,
        speed_mps: float,
        nominal_speed_mps: float,
        nominal_turn_rate_rps: float,
        speed_band_mps: tuple[float, float],
        obstacles: Sequence[FilterObstacle],
        live_keys: Collection[Hashable] | None = None,
        near_hint: bool = False,
        members_noted: bool = False,
    ) -> FilterDecision:
        """One UAV's command this tick: the nominal, or the nearest safe one.

        ``live_keys``: every obstacle that exists this tick, when ``obstacles``
        holds only those that can matter (a held side on another is kept);
        default: ``obstacles``' keys. ``near_hint``: an obstacle left out of
        ``obstacles`` is near (:mod:`mavform.laws.screen`), so the UAV's held
        sides are not reset for want of a near one. ``members_noted``: every
        member among ``obstacles`` was given to :meth:`note_members` this tick.
        """
        cfg = self.config
        v_lo, v_hi = speed_band_mps
        w_max = float(
            coordinated_turn_rate_rps_scalar(speed_mps, cfg.bank_limit_rad, min_speed_mps=0.1)
        )
        if not members_noted:
            members = self._members
            for o in obstacles:
                if o.member:
                    members.add(o.key)
        held_by = self._held_by.get(uav)
        if held_by:
            live = {o.key for o in obstacles} if live_keys is None else live_keys
            for key in [key for key in held_by if key not in live]:
                self._release(uav, key)  # its track ended
        if not obstacles:
            return FilterDecision(
                nominal_speed_mps, nominal_turn_rate_rps, False, (), None, math.inf, math.nan, True
            )
        # The look-ahead at the current velocity (for logs and events), on floats.
        vn0 = speed_mps * math.cos(heading_rad)
        ve0 = speed_mps * math.sin(heading_rad)
        h_t, h_m = cfg.horizon_s, cfg.member_horizon_s
        hypot = math.hypot
        cpa_m, t_cpa, j_near = math.inf, math.nan, 0
        rn_l: list[float] = []
        re_l: list[float] = []
        on_l: list[float] = []
        oe_l: list[float] = []
        hz_l: list[float] = []
        rs_l: list[float] = []
        near: list[int] = []
        d_cur: list[float] = []
        v_hi_reach = v_hi
        near_any = near_hint
        preview = max(-math.pi / 2, min(math.pi / 2, nominal_turn_rate_rps * cfg.preview_s))
        v_nom = min(max(nominal_speed_mps, v_lo), v_hi)
        # The nominal manoeuvre (a reaction at the current velocity, a turn by `preview` at
        # the current speed, then straight at v_nom) departs from flying on at the current
        # velocity by at most `drift` m/s times the time: a turn's chord is at most its arc
        # (speed x angle), then |v_nom u' - v u| <= |v_nom - v| + |v| |preview|. So where the
        # turn ends inside the horizon, the separation it is predicted to keep from an
        # obstacle is at least the closest approach at the current velocity over that
        # horizon, minus drift x horizon; at d_safe + EPS_M or more that obstacle cannot be
        # engaged, and one without a held side is left out of the look-ahead (same bits).
        drift = abs(v_nom - speed_mps) + abs(speed_mps) * abs(preview)
        t_turned = cfg.reaction_s + abs(preview) / w_max
        skip = self.bound_skip
        d_clear = cfg.d_safe_m + BOUND_EPS_M
        sides = self.sides
        for j, o in enumerate(obstacles):
            rn, re = o.north_m - north_m, o.east_m - east_m
            on, oe = o.north_mps, o.east_mps
            hz = h_m if o.member else h_t
            # The closest approach at the current velocity: clear_look_ahead's arithmetic,
            # inline here beside the near test (a call per UAV is 3 % of a small fleet's law).
            wn, we = on - vn0, oe - ve0
            ww = wn * wn + we * we
            t = max(-(rn * wn + re * we) / ww, 0.0) if ww > 1e-12 else 0.0
            th = min(t, hz)
            d = hypot(rn + wn * th, re + we * th)
            d_cur.append(d)
            if d < cpa_m:
                cpa_m, t_cpa, j_near = d, th, j
            # Only obstacles that could come within d_safe inside their horizon matter.
            if hypot(rn, re) - (hypot(on, oe) + v_hi_reach) * hz < cfg.d_safe_m:
                near_any = True
                if (
                    skip
                    and t_turned <= hz
                    and d - drift * hz >= d_clear
                    and (uav, o.key) not in sides
                ):
                    continue  # near, but the nominal keeps it beyond d_safe (bound above)
                near.append(j)
                rn_l.append(rn)
                re_l.append(re)
                on_l.append(on)
                oe_l.append(oe)
                hz_l.append(hz)
                # A manoeuvre must resolve a traffic conflict, not postpone it past the horizon.
                rs_l.append(hz if o.member else math.inf)
        against: Hashable | None = obstacles[j_near].key
        inert = FilterDecision(
            nominal_speed_mps, nominal_turn_rate_rps, False, (), against, cpa_m, t_cpa, True
        )
        if not near_any:
            self.reset(uav)
            return inert
        if not near:
            return inert  # the near ones were screened out: none can be engaged
        g = _Geometry(rn_l, re_l, on_l, oe_l, hz_l, rs_l)
        near_keys = [obstacles[j].key for j in near]
        nominal_d, nominal_r, nominal_side = self._separation_one(
            g, heading_rad, speed_mps, preview, v_nom, w_max
        )
        # Release encounters that are over: the obstacle is behind (diverging at the
        # current and the nominal velocity, outside d_safe), or the nominal clears it
        # by the release margin (a hysteresis: it must fall below d_safe to engage again).
        vn_n = v_nom * math.cos(heading_rad + preview)
        ve_n = v_nom * math.sin(heading_rad + preview)
        for j, key in enumerate(near_keys if self.sides else ()):
            pair = (uav, key)
            if pair not in self.sides:
                continue
            if nominal_r[j] >= cfg.d_safe_m + cfg.release_margin_m:
                self._release(uav, key)
                continue
            grn, gre, gon, goe = g.lists[0][j], g.lists[1][j], g.lists[2][j], g.lists[3][j]
            div_now = grn * (gon - vn0) + gre * (goe - ve0) >= 0.0
            div_nom = grn * (gon - vn_n) + gre * (goe - ve_n) >= 0.0
            if div_now and div_nom and math.hypot(grn, gre) > cfg.d_safe_m:
                self._release(uav, key)
        # Engaged: held sides, and whatever the nominal manoeuvre would bring inside d_safe.
        d_safe = cfg.d_safe_m
        if self.sides:
            engaged = [
                j
                for j, key in enumerate(near_keys)
                if (uav, key) in self.sides or nominal_d[j] < d_safe
            ]
        else:
            engaged = [j for j, d in enumerate(nominal_d) if d < d_safe]
        if not engaged:
            return inert
        held = [self.sides.get((uav, near_keys[j]), 0.0) for j in engaged]  # 0: choose now
        engaged_keys = tuple(near_keys[j] for j in engaged)
        # The obstacle avoided: the engaged one predicted closest at the current velocity.
        against = near_keys[min(engaged, key=lambda j: d_cur[near[j]])]
        if self._ok_one([nominal_r[j] for j in engaged], [nominal_side[j] for j in engaged], held):
            return FilterDecision(
                nominal_speed_mps,
                nominal_turn_rate_rps,
                False,
                engaged_keys,
                against,
                cpa_m,
                t_cpa,
                True,
            )
        ge = g.take(engaged)
        held_a = np.array(held, dtype=float)
        delta, cand_v, lower = self._candidates(preview, v_nom, (v_lo, v_hi), speed_mps)
        best, feasible, chosen = self._search(
            ge, heading_rad, speed_mps, delta, cand_v, w_max, lower, held_a
        )
        psi_c, v_c = float(delta[best]), float(cand_v[best])
        chosen_side = chosen.tolist()
        if feasible and psi_c != preview:
            # Refine toward the nominal: the admissible boundary between grid points.
            toward = preview - psi_c
            step = math.copysign(min(cfg.heading_step_rad, abs(toward)), toward)
            good, bad = psi_c, psi_c + step
            for _ in range(cfg.refine_steps):
                mid = 0.5 * (good + bad)
                _, dm, sm = self._separation_one(ge, heading_rad, speed_mps, mid, v_c, w_max)
                if self._ok_one(dm, sm, held):
                    good, chosen_side = mid, sm
                else:
                    bad = mid
            psi_c = good
        for col, j in enumerate(engaged):
            s = float(chosen_side[col])
            if held[col] == 0.0 and s != 0.0:  # a side to hold from now on
                self._hold(uav, near_keys[j], s)
        w_cmd = max(-w_max, min(w_max, psi_c / cfg.preview_s))
        return FilterDecision(
            v_c, float(w_cmd), True, engaged_keys, against, cpa_m, t_cpa, feasible
        )
