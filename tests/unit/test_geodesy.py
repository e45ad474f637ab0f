"""Local NED <-> WGS-84 around a home point."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from mavlayer.geodesy import (
    Home,
    LinearisedGeodetic,
    LocalFrame,
    flat_earth_geodetic,
    wgs84_geodetic,
)


def test_round_trip_to_a_millimetre() -> None:
    frame = LocalFrame(47.397742, 8.545594, 488.0)
    rng = np.random.default_rng(7)
    n, e, d = rng.uniform(-5000, 5000, (3, 200))
    d = d / 50.0
    lat, lon, alt = frame.to_geodetic(n, e, d)
    n2, e2, d2 = frame.to_local(lat, lon, alt)
    assert np.max(np.abs(n2 - n)) < 1e-3
    assert np.max(np.abs(e2 - e)) < 1e-3
    assert np.max(np.abs(d2 - d)) < 1e-3


def test_home_and_directions() -> None:
    frame = LocalFrame(-33.9, 151.2, 10.0)
    lat, lon, alt = frame.to_geodetic(0.0, 0.0, 0.0)
    assert (float(lat), float(lon), float(alt)) == pytest.approx((-33.9, 151.2, 10.0), abs=1e-9)
    lat, lon, _ = frame.to_geodetic(1000.0, 0.0, 0.0)
    assert float(lat) > -33.9 and float(lat) - -33.9 == pytest.approx(1000 / 110_900, rel=0.01)
    lat, lon, _ = frame.to_geodetic(0.0, 1000.0, 0.0)
    assert float(lon) > 151.2
    _, _, alt = frame.to_geodetic(0.0, 0.0, -25.0)
    assert float(alt) == pytest.approx(35.0, abs=1e-6)


def test_bad_home_rejected() -> None:
    with pytest.raises(ValueError):
        LocalFrame(float("nan"), 0.0, 0.0)
    with pytest.raises(ValueError):
        LocalFrame(91.0, 0.0, 0.0)


def test_linearised_geodetic_stays_within_a_centimetre_of_exact() -> None:
    exact = wgs84_geodetic(47.397742, 8.545594, 488.0)
    fast = LinearisedGeodetic(exact)
    worst = [0.0, 0.0, 0.0]
    for k in range(600):
        t = k * 0.5
        north, east = 3000.0 * math.sin(t / 60.0) + 12.0 * t, 2000.0 * math.cos(t / 45.0)
        down = -20.0 - 5.0 * math.sin(t)
        a, b = exact(north, east, down), fast(north, east, down)
        worst = [max(w, abs(x - y)) for w, x, y in zip(worst, a, b, strict=True)]
    assert worst[0] * 1e7 < 0.5 and worst[1] * 1e7 < 0.5  # below GLOBAL_POSITION_INT's 1e-7 deg
    assert worst[2] < 0.005
    assert fast.relinearisations < 600, "the cache is used"
    nan = fast(math.nan, 0.0, 0.0)
    assert not math.isfinite(nan[0])


def test_scalar_functions_agree_with_the_frame() -> None:
    frame = LocalFrame(47.397742, 8.545594, 488.0)
    exact = wgs84_geodetic(47.397742, 8.545594, 488.0)
    point = (1234.5, -678.9, -55.0)
    lat, lon, alt = frame.to_geodetic(*point)
    assert exact(*point) == (float(lat), float(lon), float(alt))  # the same numbers, as floats
    flat = flat_earth_geodetic(47.397742, 8.545594, 488.0)
    lat_f, lon_f, alt_f = flat(*point)
    # Measured: 1.4 m north, 1.1 m east, 0.16 m up at 1.4 km from home (spherical, first order).
    assert abs(lat_f - float(lat)) * 111_000 < 4.0 and abs(lon_f - float(lon)) * 75_000 < 3.5
    assert alt_f == pytest.approx(float(alt), abs=0.5)


def test_the_point_paths_are_bit_identical_to_the_array_paths() -> None:
    import numpy as np

    from mavlayer.geodesy import LocalFrame

    frame = LocalFrame(47.397742, 8.545594, 488.0)
    rng = np.random.default_rng(3)
    for _ in range(2000):
        lat = 47.397742 + rng.uniform(-0.2, 0.2)
        lon = 8.545594 + rng.uniform(-0.2, 0.2)
        alt = 488.0 + rng.uniform(-100.0, 100.0)
        n, e, d = frame.to_local(lat, lon, alt)
        assert frame.to_local_point(lat, lon, alt) == (float(n), float(e), float(d))
        north, east, down = rng.uniform(-20000.0, 20000.0, 3)
        la, lo, al = frame.to_geodetic(north, east, down)
        assert frame.to_geodetic_point(north, east, down) == (float(la), float(lo), float(al))


_MANY_SIZES = (0, 1, 7, 8, 250)
"""Around GEODETIC_ARRAY_MIN (8: one by one below, arrays from there) and a tick's 250."""


def _assert_many_is_points(
    point: Callable[[float, float, float], tuple[float, float, float]],
    many: Callable[[list[float], list[float], list[float]], tuple[list[float], ...]],
    a: list[float],
    b: list[float],
    c: list[float],
) -> None:
    """``many(a, b, c)`` gives, column by column, ``point`` of each triple: the same floats."""
    points = [point(x, y, z) for x, y, z in zip(a, b, c, strict=True)]
    x, y, z = many(a, b, c)
    assert list(zip(x, y, z, strict=True)) == points
    assert all(type(v) is float for v in x + y + z)


def test_many_points_at_once_are_the_point_paths_bits() -> None:
    from mavform.link.local_frame import GEODETIC_ARRAY_MIN, ScenarioFrame

    assert GEODETIC_ARRAY_MIN in _MANY_SIZES
    frame = ScenarioFrame(Home(47.397742, 8.545594, 488.0))
    rng = np.random.default_rng(5)
    for n in _MANY_SIZES:
        north, east, down = (rng.uniform(-20000.0, 20000.0, n).tolist() for _ in range(3))
        _assert_many_is_points(frame.to_geodetic, frame.to_geodetic_many, north, east, down)


def test_many_geodetic_points_to_ned_at_once_are_the_point_paths_bits() -> None:
    from mavform.link.local_frame import ScenarioFrame

    frame = ScenarioFrame(Home(47.397742, 8.545594, 488.0))
    rng = np.random.default_rng(6)
    for n in _MANY_SIZES:
        lat = (47.397742 + rng.uniform(-0.3, 0.3, n)).tolist()
        lon = (8.545594 + rng.uniform(-0.3, 0.3, n)).tolist()
        alt = (488.0 + rng.uniform(-300.0, 300.0, n)).tolist()
        _assert_many_is_points(frame.to_ned, frame.to_ned_many, lat, lon, alt)


def test_only_a_latitude_past_the_poles_converts_to_a_non_finite_position() -> None:
    # What VehicleTelemetry.on_position refuses up front (|lat| > 90 deg) is exactly
    # what the conversion would make non-finite, over GLOBAL_POSITION_INT's int32 range.
    from mavform.link.local_frame import ScenarioFrame

    frame = ScenarioFrame(Home(47.397742, 8.545594, 488.0))
    rng = np.random.default_rng(7)
    edges = [(90.0, 8.0, 0.0), (-90.0, 8.0, 0.0), (90.0000001, 8.0, 0.0), (47.0, 214.7, 0.0)]
    draws = rng.integers(-(2**31), 2**31, size=(3000, 3))
    triples = edges + [(a * 1e-7, b * 1e-7, c * 1e-3) for a, b, c in draws.tolist()]
    for lat, lon, alt in triples:
        north, east, down = frame.to_ned(lat, lon, alt)
        assert math.isfinite(north + east + down) == (abs(lat) <= 90.0), (lat, lon, alt)
