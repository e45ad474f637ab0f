"""Neighbour queries among many UAVs and obstacles through a spatial index (scipy cKDTree).

:func:`mavform.laws.avoidance.closest_left_right` needs, for each of ``n``
followers and ``m`` obstacles (the other UAVs and the traffic), the closest
obstacle on each side of the heading within ``d_max`` and the closest one
overall. Written densely that is ``n x m`` distances every tick: 62,000 at 250
UAVs, about 17 ms a tick on this machine under load, the largest single cost
of the outer loop at that size. :func:`closest_sides_indexed` gives the same
answer from a k-d tree over the obstacles: ``O((n + m) log m)`` plus the near
pairs, which a formation spaced wider than ``d_max`` hardly has.

**Same bits.** The tree only proposes candidates (with a relative slack of
1e-9 on every radius, far above the last-bit difference between its distance
and ``numpy.hypot``); every distance kept is recomputed exactly as the dense
code does (``hypot`` of the same differences), bearings are the same
expression, and ties go to the lowest column as ``argmin`` does. So the
result is element for element the dense one; tested on random fields
including exact ties and invalid rows (tests/unit/test_neighbours.py).
``avoidance.closest_left_right`` switches to it at :data:`INDEX_MIN_PAIRS`
pairs; the bundled three-vehicle scenarios never reach it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

INDEX_MIN_PAIRS = 20000
"""``n * m`` from which the indexed query is used (about 140 UAVs; measured at load 16:
100 followers 1.75 ms a tick indexed against 1.54 dense, 249 followers 15.7 against 19.5)."""

_SLACK = 1e-9
"""Relative widening of every tree radius so no exact candidate is missed."""

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def closest_sides_indexed(
    n_x: FloatArray,
    e_x: FloatArray,
    psi: FloatArray,
    o_n: FloatArray,
    o_e: FloatArray,
    exclude: NDArray[np.bool_] | None,
    within_m: float,
) -> tuple[FloatArray, IntArray, FloatArray, IntArray, FloatArray]:
    """``(left_m, left_index, right_m, right_index, closest_m)`` as the dense selection.

    Arguments are 1-D float arrays (followers ``n_x, e_x, psi``; obstacles
    ``o_n, o_e``), ``exclude`` an optional (n, m) mask of pairs to ignore.
    Sides are found within ``within_m`` (strictly closer), ``closest_m`` over
    every valid obstacle (inf when none).
    """
    n = n_x.size
    left_m = np.full(n, np.inf)
    right_m = np.full(n, np.inf)
    left_i = np.full(n, -1, dtype=np.int64)
    right_i = np.full(n, -1, dtype=np.int64)
    closest = np.full(n, np.inf)
    col_ok = np.isfinite(o_n) & np.isfinite(o_e)
    cols = np.flatnonzero(col_ok)
    rows = np.flatnonzero(np.isfinite(n_x) & np.isfinite(e_x))
    if cols.size == 0 or rows.size == 0:
        return left_m, left_i, right_m, right_i, closest
    # scipy.spatial is imported on first use (about 0.1 s of start-up that small
    # fleets, which never reach INDEX_MIN_PAIRS, never need).
    from scipy.spatial import cKDTree

    tree = cKDTree(np.column_stack((o_n[cols], o_e[cols])))
    pts = np.column_stack((n_x[rows], e_x[rows]))

    def exact(r: IntArray, c: IntArray) -> FloatArray:
        return np.asarray(np.hypot(o_n[c] - n_x[r], o_e[c] - e_x[r]), dtype=float)

    def valid(r: IntArray, c: IntArray) -> NDArray[np.bool_]:
        keep = np.isfinite(exact(r, c))
        if exclude is not None:
            keep &= ~exclude[r, c]
        return keep

    def widen(radius: FloatArray | float) -> FloatArray:
        return np.asarray(radius, dtype=float) * (1.0 + _SLACK) + _SLACK

    # Closest overall: the k nearest by the tree; the first valid one bounds the answer and
    # every candidate up to that bound (widened) is recomputed exactly. A row whose k-th
    # is still within the bound (ties beyond k) asks the tree for its whole ball.
    excluded_per_row = 0 if exclude is None else int(exclude.sum(axis=1).max(initial=0))
    k = min(cols.size, excluded_per_row + 4)
    dist_k, idx_k = tree.query(pts, k=k)
    dist_k = np.asarray(dist_k, dtype=float).reshape(rows.size, k)
    idx_k = np.minimum(np.asarray(idx_k).reshape(rows.size, k), cols.size - 1)
    cand_r = np.repeat(rows, k)
    cand_c = cols[idx_k.ravel()]
    ok = np.isfinite(dist_k.ravel()) & valid(cand_r, cand_c)
    ok_k = ok.reshape(rows.size, k)
    first = np.where(ok_k.any(axis=1), np.argmax(ok_k, axis=1), -1)
    bound = np.where(first >= 0, dist_k[np.arange(rows.size), np.maximum(first, 0)], np.inf)
    limit = widen(bound)
    within = ok & (dist_k.ravel() <= np.repeat(limit, k))
    r, c = cand_r[within], cand_c[within]
    ambiguous = np.flatnonzero((first >= 0) & (dist_k[:, -1] <= limit) & (k < cols.size))
    if ambiguous.size:
        balls = tree.query_ball_point(pts[ambiguous], limit[ambiguous])
        extra_r = np.repeat(rows[ambiguous], [len(b) for b in balls])
        extra_c = cols[np.fromiter((j for b in balls for j in b), dtype=np.int64)]
        keep = valid(extra_r, extra_c)
        r = np.concatenate([r, extra_r[keep]])
        c = np.concatenate([c, extra_c[keep]])
    np.minimum.at(closest, r, exact(r, c))

    # Sides within d_max: the near pairs only (sparse distance matrix, built in C).
    near_tree = cKDTree(pts)
    sparse = near_tree.sparse_distance_matrix(tree, float(widen(within_m)), output_type="ndarray")
    r = rows[np.asarray(sparse["i"], dtype=np.int64)]
    c = cols[np.asarray(sparse["j"], dtype=np.int64)]
    keep = valid(r, c)
    r, c = r[keep], c[keep]
    d = exact(r, c)
    near = d < within_m
    r, c, d = r[near], c[near], d[near]
    if r.size:
        de = o_e[c] - e_x[r]
        dn = o_n[c] - n_x[r]
        bearing = (np.arctan2(de, dn) - psi[r] + np.pi) % (2.0 * np.pi) - np.pi
        right = bearing >= 0.0
        for side, dist_out, idx_out in ((right, right_m, right_i), (~right, left_m, left_i)):
            rs, cs, ds = r[side], c[side], d[side]
            if not rs.size:
                continue
            order = np.lexsort((cs, ds, rs))  # by row, then distance, then column (argmin's tie)
            rs, cs, ds = rs[order], cs[order], ds[order]
            first = np.ones(rs.size, dtype=bool)
            first[1:] = rs[1:] != rs[:-1]
            dist_out[rs[first]] = ds[first]
            idx_out[rs[first]] = cs[first]
    return left_m, left_i, right_m, right_i, closest


MEMBER_INDEX_MIN = 17
"""Members from which the protected law asks :func:`members_that_matter` which of the
others can change a UAV's command (below it every UAV looks at every other)."""


def members_that_matter(
    north_m: FloatArray, east_m: FloatArray, floor_m: FloatArray, reach_m: FloatArray
) -> list[list[int]] | None:
    """For each member ``i``, the other members (increasing index) that can matter to it.

    Member ``j`` is kept when it is within ``max(floor_m[i], d_near[i] + reach_m[i])``
    of ``i`` (widened by the tree's slack and 1 m), ``d_near[i]`` being the
    distance from ``i`` to its nearest other member. The protected law chooses
    ``floor_m`` and ``reach_m`` so that a member beyond that radius can neither
    enter the look-ahead's near set, nor be the closest approach, nor be the
    closest obstacle, nor hold a core side (docs/scale-history.md, "The protected
    law's neighbourhood"). ``None`` when any input is not finite: the caller
    then looks at every member, as below :data:`MEMBER_INDEX_MIN`.
    """
    found = neighbourhoods(north_m, east_m, floor_m, reach_m, nearest=False)
    return None if found is None else found[0]


def neighbourhoods(
    north_m: FloatArray,
    east_m: FloatArray,
    floor_m: FloatArray,
    reach_m: FloatArray,
    *,
    nearest: bool,
) -> tuple[list[list[int]], list[float] | None] | None:
    """:func:`members_that_matter`'s balls and, if ``nearest``, :func:`nearest_member_m`'s
    distances, from one k-d tree and one nearest-neighbour query; None as there."""
    n = north_m.size
    if n < 2:
        return [[] for _ in range(n)], ([math.inf] * n if nearest else None)
    pts = np.column_stack((north_m, east_m))
    if not (np.isfinite(pts).all() and np.isfinite(floor_m).all() and np.isfinite(reach_m).all()):
        return None
    from scipy.spatial import cKDTree

    tree = cKDTree(pts)
    dist, idx = _query_nearest(tree, pts, 3 if nearest else 2)
    d_near = dist[:, 1]
    radius = np.maximum(floor_m, d_near + reach_m) * (1.0 + _SLACK) + _SLACK + 1.0
    balls: list[list[int]] = list(tree.query_ball_point(pts, radius, return_sorted=True))
    for i, ball in enumerate(balls):
        ball.remove(i)  # itself, at distance 0 (always within its radius)
    if not nearest:
        return balls, None
    return balls, _exact_nearest(north_m, east_m, balls, dist, idx)


def nearest_member_m(
    north_m: FloatArray, east_m: FloatArray, balls: list[list[int]]
) -> list[float]:
    """Each member's distance to its nearest other member, exactly as the core computes it.

    ``math.hypot(north_j - north_i, east_j - east_i)`` for the nearest ``j``
    (inf with no other member). ``balls`` are :func:`members_that_matter`'s,
    which always hold the nearest member. The tree proposes the nearest; only
    when a second member is within the tree's slack of it (a tie, or a last-bit
    difference between the tree's distance and ``hypot``) is the whole ball
    recomputed, so the value is the one a loop over every member gives.
    """
    n = north_m.size
    if n < 2:
        return [math.inf] * n
    from scipy.spatial import cKDTree

    pts = np.column_stack((north_m, east_m))
    dist, idx = _query_nearest(cKDTree(pts), pts, 3)
    return _exact_nearest(north_m, east_m, balls, dist, idx)


def _query_nearest(tree: Any, pts: FloatArray, k_max: int) -> tuple[FloatArray, IntArray]:
    """The tree's ``min(k_max, n)`` nearest of every point (itself first), as (n, k) arrays."""
    n = pts.shape[0]
    k = min(k_max, n)
    dist, idx = tree.query(pts, k=k)
    return np.asarray(dist, dtype=float).reshape(n, k), np.asarray(idx).reshape(n, k)


def _exact_nearest(
    north_m: FloatArray,
    east_m: FloatArray,
    balls: list[list[int]],
    dist: FloatArray,
    idx: IntArray,
) -> list[float]:
    """:func:`nearest_member_m` from the tree's query (``dist, idx``: 2 or 3 nearest)."""
    n, k = dist.shape
    nearest_j = idx[:, 1].tolist()
    limit = dist[:, 1] * (1.0 + _SLACK) + _SLACK
    clear = (dist[:, 2] > limit) if k == 3 else np.ones(n, dtype=bool)
    north, east = north_m.tolist(), east_m.tolist()
    hypot = math.hypot
    out: list[float] = []
    for i, (j, alone) in enumerate(zip(nearest_j, clear.tolist(), strict=True)):
        n_i, e_i = north[i], east[i]
        if alone and j != i:
            out.append(hypot(north[j] - n_i, east[j] - e_i))
            continue
        # min() of the ball's distances, as a loop (half the cost of a generator): the
        # first, then each that is smaller, which is how min() compares.
        ball = balls[i]
        best = hypot(north[ball[0]] - n_i, east[ball[0]] - e_i) if ball else math.inf
        for m in ball[1:]:
            d = hypot(north[m] - n_i, east[m] - e_i)
            if d < best:
                best = d
        out.append(best)
    return out


DENSE_PAIRS_MAX = 32
"""Points up to which the closest pair is found by trying every pair (measured under
load: 20 points 34-60 us a call against 85-126 us through the tree, about equal at 40,
100 points 1.7-2.0 ms against 0.31-0.44 ms)."""


def closest_pair_m(points: Sequence[tuple[float, float]]) -> float:
    """The smallest distance between two of ``points`` ((north, east) m; inf for fewer than 2).

    Every pair (``math.hypot``) up to :data:`DENSE_PAIRS_MAX` points; beyond, a
    k-d tree proposes the pairs within the nearest-neighbour distance (with a
    :data:`_SLACK` relative widening) and those are measured with the same
    ``math.hypot``, so the value is the exhaustive one, bit for bit (tested),
    in about O(n log n); non-finite points take the loop too. metrics.json's UAV
    separation (every row) and the bus's live one (every publish) both come from here.
    """
    n = len(points)
    if n < 2:
        return math.inf
    hypot = math.hypot
    pts = None if n <= DENSE_PAIRS_MAX else np.asarray(points, dtype=float)
    if pts is None or not np.isfinite(pts).all():
        return min(
            hypot(a[0] - b[0], a[1] - b[1]) for i, a in enumerate(points) for b in points[i + 1 :]
        )
    if len(set(points)) < n:
        return 0.0  # two at one place (the tree would propose every pair of a crowd)
    from scipy.spatial import cKDTree

    tree = cKDTree(pts)
    dist, _idx = tree.query(pts, k=2)
    bound = float(np.min(dist[:, 1]))
    pairs = tree.query_pairs(bound * (1.0 + _SLACK) + _SLACK, output_type="ndarray")
    return min(
        hypot(points[a][0] - points[b][0], points[a][1] - points[b][1]) for a, b in pairs.tolist()
    )


def nearest_other_m(points: Sequence[tuple[float, float]], count: int) -> list[float]:
    """For each of ``points[:count]``, the distance to the nearest other of ``points``, m.

    ``math.hypot(other_n - own_n, other_e - own_e)`` minimised over every other
    point (inf with none), as a loop over every pair gives it, bit for bit
    (tested): up to :data:`DENSE_PAIRS_MAX` points that loop; beyond, when every
    coordinate is finite, a k-d tree finds each point's nearest other and the
    points within that distance (with :data:`_SLACK`), and only those are measured.
    The user-law wrapper's closest distance of every follower
    (:class:`mavform.laws.interface.UserLawController`) comes from here.
    """
    n = len(points)
    hypot = math.hypot
    pts = None if n <= DENSE_PAIRS_MAX else np.asarray(points, dtype=float)
    out: list[float] = []
    if pts is None or not np.isfinite(pts).all():
        for i in range(count):
            own_n, own_e = points[i]
            others = (hypot(p[0] - own_n, p[1] - own_e) for j, p in enumerate(points) if j != i)
            out.append(min(others, default=math.inf))
        return out
    from scipy.spatial import cKDTree

    tree = cKDTree(pts)
    dist, _idx = tree.query(pts[:count], k=2)
    radius = dist[:, 1] * (1.0 + _SLACK) + _SLACK
    for i, ball in enumerate(tree.query_ball_point(pts[:count], radius)):
        own_n, own_e = points[i]
        near = (hypot(points[j][0] - own_n, points[j][1] - own_e) for j in ball if j != i)
        out.append(min(near, default=math.inf))
    return out
