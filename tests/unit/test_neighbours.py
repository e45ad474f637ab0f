"""Unit tests of mavform.laws.neighbours: the indexed selection is the dense one, bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavform.laws import avoidance, neighbours


def _dense(monkeypatch: pytest.MonkeyPatch, *args: object) -> avoidance.SideSelection:
    monkeypatch.setattr(neighbours, "INDEX_MIN_PAIRS", 10**12)
    try:
        return avoidance.closest_left_right(*args)  # type: ignore[arg-type]
    finally:
        monkeypatch.undo()


def _same(a: avoidance.SideSelection, b: avoidance.SideSelection) -> None:
    for field in ("left_m", "left_index", "right_m", "right_index", "closest_m"):
        x, y = getattr(a, field), getattr(b, field)
        assert x.dtype == y.dtype, field
        assert np.array_equal(x, y), field  # exact: no tolerance


@pytest.mark.parametrize("seed", range(12))
def test_indexed_equals_dense_on_random_fields(monkeypatch: pytest.MonkeyPatch, seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(60, 260))
    spread = float(rng.choice([300.0, 1500.0, 4000.0]))
    north = rng.uniform(-spread, spread, n)
    east = rng.uniform(-spread, spread, n)
    if seed % 3 == 0:  # an exact grid: many equal distances (ties)
        side = int(np.ceil(np.sqrt(n)))
        north = 120.0 * (np.arange(n) // side).astype(float)
        east = 120.0 * (np.arange(n) % side).astype(float)
    heading = rng.uniform(-np.pi, np.pi, n)
    north[rng.integers(0, n, 3)] = np.nan  # followers not heard yet
    traffic = rng.uniform(-spread, spread, (4, 2))
    o_n = np.concatenate([north, traffic[:, 0]])
    o_e = np.concatenate([east, traffic[:, 1]])
    o_n[np.isnan(o_n)] = 0.0  # obstacles are always known; the UAV columns as the controller
    exclude = np.zeros((n, o_n.size), dtype=bool)
    exclude[np.arange(n), np.arange(n)] = True  # never avoid yourself
    for d_max in (100.0, 150.0):
        args = (north, east, heading, o_n, o_e, exclude, d_max)
        dense = _dense(monkeypatch, *args)
        monkeypatch.setattr(neighbours, "INDEX_MIN_PAIRS", 1)  # the indexed query, always
        _same(avoidance.closest_left_right(*args), dense)
        monkeypatch.undo()


def test_no_valid_obstacle_gives_infinity_and_minus_one(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(neighbours, "INDEX_MIN_PAIRS", 1)
    n = 80
    north = np.zeros(n)
    east = np.arange(n) * 1000.0
    exclude = np.ones((n, n), dtype=bool)
    sel = avoidance.closest_left_right(north, east, np.zeros(n), north, east, exclude, 100.0)
    assert np.all(np.isinf(sel.closest_m)) and np.all(sel.left_index == -1)
    assert np.all(sel.right_index == -1)


def test_a_close_pair_is_found_on_the_right_sides(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(neighbours, "INDEX_MIN_PAIRS", 1)
    n = 70
    north = np.arange(n) * 500.0
    east = np.zeros(n)
    east[1] = 0.0
    north[1] = 40.0  # 40 m ahead of vehicle 0
    exclude = np.eye(n, dtype=bool)
    sel = avoidance.closest_left_right(north, east, np.zeros(n), north, east, exclude, 100.0)
    assert sel.closest_m[0] == 40.0 and sel.closest_m[1] == 40.0
    # dead ahead is bearing 0: the right side ([0, pi)); vehicle 1 sees 0 behind: the left.
    assert (sel.right_index[0], sel.left_index[1]) == (1, 0)


def _nearest_by_loop(north: np.ndarray, east: np.ndarray) -> list[float]:
    """What the core's loop over every other member gives (math.hypot of the differences)."""
    n_l, e_l = north.tolist(), east.tolist()
    out = []
    for i in range(len(n_l)):
        best = math.inf
        for j in range(len(n_l)):
            if j != i:
                best = min(best, math.hypot(n_l[j] - n_l[i], e_l[j] - e_l[i]))
        out.append(best)
    return out


@pytest.mark.parametrize("seed", range(6))
def test_nearest_member_is_the_loop_over_every_member_bit_for_bit(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 80))
    if seed % 2:
        # A lattice: exact ties between several nearest members, and duplicates.
        north = rng.integers(-4, 5, n).astype(float) * 37.5
        east = rng.integers(-4, 5, n).astype(float) * 37.5
    else:
        north = rng.normal(0.0, 300.0, n) + 1e6 * (seed == 4)  # far from home: last bits
        east = rng.normal(0.0, 300.0, n)
    balls = neighbours.members_that_matter(north, east, np.full(n, 50.0), np.full(n, 10.0))
    assert balls is not None
    assert neighbours.nearest_member_m(north, east, balls) == _nearest_by_loop(north, east)


def test_nearest_member_of_one_or_none() -> None:
    one = np.array([3.0])
    assert neighbours.nearest_member_m(one, one, [[]]) == [math.inf]
    assert neighbours.nearest_member_m(np.array([]), np.array([]), []) == []
    two_n, two_e = np.array([0.0, 3.0]), np.array([0.0, 4.0])
    assert neighbours.nearest_member_m(two_n, two_e, [[1], [0]]) == [5.0, 5.0]


@pytest.mark.parametrize("trial", range(30))
def test_closest_pair_is_the_exhaustive_one_bit_for_bit(trial: int) -> None:
    rng = np.random.default_rng(5 + trial)
    # Both sides of the switch to the tree, up to the sysid space and beyond.
    edges = [2, neighbours.DENSE_PAIRS_MAX, neighbours.DENSE_PAIRS_MAX + 1]
    n = edges[trial] if trial < len(edges) else int(rng.integers(edges[-1], 300))
    if trial % 3 == 0:  # an exact grid: every nearest distance tied
        pos = [(120.0 * (k // 17), 120.0 * (k % 17)) for k in range(n)]
    else:
        pos = [tuple(p) for p in rng.uniform(-3000.0, 3000.0, (n, 2)).tolist()]
    want = min(
        math.hypot(a[0] - b[0], a[1] - b[1]) for i, a in enumerate(pos) for b in pos[i + 1 :]
    )
    assert neighbours.closest_pair_m(pos) == want


def test_closest_pair_of_fewer_than_two_is_infinite() -> None:
    assert neighbours.closest_pair_m([]) == math.inf
    assert neighbours.closest_pair_m([(0.0, 0.0)]) == math.inf


def test_closest_pair_of_a_crowd_and_of_non_finite_points() -> None:
    crowd = [(5.0, 5.0)] * 250  # every pair at 0 m: 0, without measuring 31,125 pairs
    assert neighbours.closest_pair_m(crowd) == 0.0
    signed = [(120.0 * k, 0.0) for k in range(60)] + [(-0.0, 0.0)]  # -0.0 is 0.0's place
    assert neighbours.closest_pair_m(signed) == 0.0
    pts = [(120.0 * k, 0.0) for k in range(60)]
    pts[5] = (math.nan, 0.0)  # no tree: the loop's value, NaN and all
    want = min(
        math.hypot(a[0] - b[0], a[1] - b[1]) for i, a in enumerate(pts) for b in pts[i + 1 :]
    )
    assert repr(neighbours.closest_pair_m(pts)) == repr(want)


def _nearest_other_by_loop(points: list[tuple[float, float]], count: int) -> list[float]:
    return [
        min(
            (
                math.hypot(p[0] - points[i][0], p[1] - points[i][1])
                for j, p in enumerate(points)
                if j != i
            ),
            default=math.inf,
        )
        for i in range(count)
    ]


@pytest.mark.parametrize("trial", range(24))
def test_nearest_other_is_the_loop_over_every_other_bit_for_bit(trial: int) -> None:
    rng = np.random.default_rng(100 + trial)
    n = int(rng.integers(neighbours.DENSE_PAIRS_MAX - 2, 300))
    if trial % 4 == 0:  # an exact grid: ties everywhere
        pts = [(120.0 * (k // 13), 120.0 * (k % 13)) for k in range(n)]
    else:
        pts = [tuple(p) for p in rng.uniform(-2000.0, 2000.0, (n, 2)).tolist()]
    if trial % 4 == 1:  # two at one place: their nearest is 0
        pts[3] = pts[7]
    count = n if trial % 2 == 0 else int(rng.integers(1, n))  # the rest: traffic
    assert neighbours.nearest_other_m(pts, count) == _nearest_other_by_loop(pts, count)


def test_nearest_other_of_one_and_of_non_finite_points() -> None:
    assert neighbours.nearest_other_m([(1.0, 2.0)], 1) == [math.inf]
    assert neighbours.nearest_other_m([], 0) == []
    pts = [(120.0 * k, 0.0) for k in range(60)]
    pts[5] = (math.nan, 0.0)  # no tree: the loop, NaN and all
    got = neighbours.nearest_other_m(pts, 60)
    want = _nearest_other_by_loop(pts, 60)
    assert [repr(x) for x in got] == [repr(x) for x in want]
