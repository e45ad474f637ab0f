"""The look-ahead filter's screen: for all UAVs at once, the obstacles that can change a decision.

:meth:`mavform.laws.safety.SafetyFilter.step` looks, per UAV, at every
obstacle it is given: the closest predicted approach at the current velocity
over all of them (a diagnostic: ``cpa_m``, ``t_cpa_s``, ``against``), and for
each obstacle that could come within ``d_safe`` inside its horizon (the near
set) the nominal command's predicted separation, ``_separation_one``. In a
dense formation that is tens of near members per UAV, each a few microseconds
of Python, every tick.

:func:`screen` computes the same quantities for every (UAV, obstacle) pair of
a tick as numpy arrays and keeps, per UAV, only the obstacles whose exact
(scalar) value could matter:

- the closest approach: every obstacle within :data:`EPS_M` of the smallest;
- the near test: every obstacle within :data:`EPS_M` of its threshold;
- the nominal check: every near obstacle whose predicted separation under the
  nominal is not at least ``d_safe + EPS_M`` (those could be engaged), and every
  obstacle a side is held on.

What it leaves out can change nothing: it is not the closest approach, not
engaged, and holds no side; whether a UAV has any near obstacle at all (which
decides whether its held sides are reset) is returned with the list, and so is
whether the UAV is clear: it holds no side and none of its obstacles could be
engaged or is within :data:`EPS_M` of the near test. A clear UAV's decision is
the nominal with the closest approach, and the law flies it with
:meth:`~mavform.laws.safety.SafetyFilter.clear_look_ahead`, without the filter's
near tests (in a formation holding its slots, every UAV is clear). The
filter then runs its own scalar code on what is kept, in the order given, so
its decision is the same bits as with every obstacle (numpy's ``hypot`` and
trigonometry may differ from ``math``'s in the last bit, far below
:data:`EPS_M`). Tested against every obstacle in tests/unit/test_protected_index.py.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mavform.laws.quiet import py_max, py_min
from mavform.laws.safety import FilterObstacle, SafetyConfig
from mavlayer.flight import coordinated_turn_rate_rps_scalar
from mavlayer.records import fast_init

FloatArray = NDArray[np.float64]

EPS_M = 1e-6
"""How close to a decision boundary (m) a screened value must be to be recomputed exactly."""


@dataclass(frozen=True)
class ObstacleTable:
    """A tick's obstacles (members, then traffic) as arrays, shared by every UAV's screen."""

    obstacles: Sequence[FilterObstacle]
    north_m: FloatArray
    east_m: FloatArray
    north_mps: FloatArray
    east_mps: FloatArray
    horizon_s: FloatArray
    """The engagement horizon of each: ``member_horizon_s`` or ``horizon_s``."""

    @classmethod
    def of(cls, config: SafetyConfig, obstacles: Sequence[FilterObstacle]) -> ObstacleTable:
        """The table of ``obstacles`` (one pass over them)."""
        n = len(obstacles)
        member = np.fromiter((o.member for o in obstacles), bool, n)
        return cls(
            obstacles,
            np.fromiter((o.north_m for o in obstacles), float, n),
            np.fromiter((o.east_m for o in obstacles), float, n),
            np.fromiter((o.north_mps for o in obstacles), float, n),
            np.fromiter((o.east_mps for o in obstacles), float, n),
            np.where(member, config.member_horizon_s, config.horizon_s),
        )


@fast_init
@dataclass(frozen=True)
class ScreenItem:
    """One UAV's inputs to the filter this tick (those of ``SafetyFilter.step``)."""

    uav: Hashable
    north_m: float
    east_m: float
    heading_rad: float
    speed_mps: float
    nominal_speed_mps: float
    nominal_turn_rate_rps: float
    speed_band_mps: tuple[float, float]
    rows: Sequence[int]
    """Its obstacles: rows of the tick's :class:`ObstacleTable`, in the filter's order."""


Screened = tuple[list[FilterObstacle], bool, bool] | None
"""Per UAV: the obstacles kept, whether any obstacle is near, and whether the UAV is
clear (it holds no side, and no obstacle can be engaged or lies within :data:`EPS_M`
of the near test: the filter's decision is the nominal,
:meth:`~mavform.laws.safety.SafetyFilter.clear_look_ahead`); None: not screened (a
value is not finite), the filter takes every obstacle."""


def _own_nominal(cfg: SafetyConfig, items: Sequence[ScreenItem]) -> tuple[list[int], FloatArray]:
    """The screened items (those with obstacles and finite scalars) and their scalars.

    Per row: north, east, psi, speed, w_max, preview, v_nom, v_hi, as
    ``SafetyFilter.step`` computes them (the same IEEE operations, Python's ``min``
    and ``max`` ties: :mod:`mavform.laws.quiet`), for every item at once.
    """
    raw = np.array(
        [
            (
                it.north_m,
                it.east_m,
                it.heading_rad,
                it.speed_mps,
                it.nominal_speed_mps,
                it.nominal_turn_rate_rps,
                it.speed_band_mps[0],
                it.speed_band_mps[1],
            )
            for it in items
        ],
        dtype=float,
    ).reshape(len(items), 8)
    north, east, psi, speed, v_nom_in, w_nom_in, v_lo, v_hi = raw.T
    w_max = coordinated_turn_rate_rps_scalar(speed, cfg.bank_limit_rad, min_speed_mps=0.1)
    half_pi = math.pi / 2
    preview = py_max(-half_pi, py_min(half_pi, w_nom_in * cfg.preview_s))
    v_nom = py_min(py_max(v_nom_in, v_lo), v_hi)
    vals = np.column_stack((north, east, psi, speed, w_max, preview, v_nom, v_hi))
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(vals).all(axis=1) & ~(w_max <= 0.0)
    rows = [i for i in np.flatnonzero(ok).tolist() if items[i].rows]
    return rows, vals[rows]


def screen(
    config: SafetyConfig,
    sides: Mapping[tuple[Hashable, Hashable], float],
    table: ObstacleTable,
    items: Sequence[ScreenItem],
) -> list[Screened]:
    """Per item, the obstacles that can change its filter decision (module docstring)."""
    cfg = config
    out: list[Screened] = [None] * len(items)
    if not items:
        return out
    rows, a = _own_nominal(cfg, items)  # a: (rows, 8) north, east, psi, speed, w_max, ...
    if not rows:
        return out
    k = max(1, cfg.turn_samples)
    t_r = cfg.reaction_s
    counts = np.array([len(items[i].rows) for i in rows])
    idx = np.fromiter(itertools.chain.from_iterable(items[i].rows for i in rows), np.int64)
    p = idx.size
    u = np.repeat(np.arange(len(rows)), counts)
    o_n, o_e = table.north_m[idx], table.east_m[idx]
    o_vn, o_ve = table.north_mps[idx], table.east_mps[idx]
    hz = table.horizon_s[idx]
    n0, e0, psi, speed, w_max, preview, v_nom, v_hi = (a[:, c] for c in range(8))
    # The look-ahead at the current velocity, and the near test (SafetyFilter.step).
    rn, re = o_n - n0[u], o_e - e0[u]
    wn, we = o_vn - (speed * np.cos(psi))[u], o_ve - (speed * np.sin(psi))[u]
    with np.errstate(divide="ignore", invalid="ignore"):
        ww = wn * wn + we * we
        t = np.where(ww > 1e-12, np.maximum(-(rn * wn + re * we) / ww, 0.0), 0.0)
        th = np.minimum(t, hz)
        d = np.hypot(rn + wn * th, re + we * th)
        near_val = np.hypot(rn, re) - (np.hypot(o_vn, o_ve) + v_hi[u]) * hz - cfg.d_safe_m
        # The nominal's predicted separation (SafetyFilter._separation_one, the nominal).
        t_turn = np.abs(preview) / w_max
        t1 = t_r + t_turn
        w = np.where(preview != 0.0, np.copysign(w_max, preview), 0.0)
        straight = w == 0.0
        w_safe = np.where(straight, 1.0, w)
        c0, s0 = np.cos(psi), np.sin(psi)
        base_n, base_e = speed * t_r * c0, speed * t_r * s0
        best = np.full(p, np.inf)
        r2n = r2e = np.zeros(p)
        for s in range(k + 1):
            tt = t_turn * (s / k)
            dn = np.where(
                straight,
                base_n + speed * tt * c0,
                base_n + speed / w_safe * (np.sin(psi + w * tt) - s0),
            )
            de = np.where(
                straight,
                base_e + speed * tt * s0,
                base_e + speed / w_safe * (c0 - np.cos(psi + w * tt)),
            )
            ts = (t_r + tt)[u]
            r2n = rn + o_vn * ts - dn[u]
            r2e = re + o_ve * ts - de[u]
            best = np.minimum(best, np.hypot(r2n, r2e))
        heading = psi + preview
        wn2 = o_vn - (v_nom * np.cos(heading))[u]
        we2 = o_ve - (v_nom * np.sin(heading))[u]
        ww2 = wn2 * wn2 + we2 * we2
        t2 = np.where(ww2 > 1e-12, np.maximum(-(r2n * wn2 + r2e * we2) / ww2, 0.0), 0.0)
        te = np.minimum(t2, np.maximum(hz - t1[u], 0.0))
        d_e = np.minimum(best, np.hypot(r2n + wn2 * te, r2e + we2 * te))
    finite = np.isfinite(d) & np.isfinite(near_val) & np.isfinite(d_e)
    starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
    d_min = np.minimum.reduceat(np.where(finite, d, np.inf), starts)
    surely_near = near_val < -EPS_M
    may_engage = (np.abs(near_val) <= EPS_M) | (surely_near & ~(d_e >= cfg.d_safe_m + EPS_M))
    keep = (d <= d_min[u] + EPS_M) | may_engage
    clear = (~np.logical_or.reduceat(may_engage, starts)).tolist()
    # Every obstacle a side is held on (few: only UAVs in an encounter have any).
    if sides:
        held_by: dict[Hashable, set[Hashable]] = {}
        for uav, key in sides:
            held_by.setdefault(uav, set()).add(key)
        objs = table.obstacles
        for r, i in enumerate(rows):
            held = held_by.get(items[i].uav)
            if held:
                clear[r] = False
                lo = int(starts[r])
                for j, row in enumerate(items[i].rows):
                    if objs[row].key in held:
                        keep[lo + j] = True
    bad = np.logical_or.reduceat(~finite, starts).tolist()
    any_near = np.logical_or.reduceat(surely_near, starts).tolist()
    kept_at = np.flatnonzero(keep)
    bounds = np.searchsorted(kept_at, np.append(starts, p)).tolist()
    kept_rows = idx[kept_at].tolist()
    objs = table.obstacles
    for r, i in enumerate(rows):
        if bad[r]:
            continue  # not screened: the filter sees every obstacle
        out[i] = (
            [objs[j] for j in kept_rows[bounds[r] : bounds[r + 1]]],
            bool(any_near[r]),
            bool(clear[r]),
        )
    return out
