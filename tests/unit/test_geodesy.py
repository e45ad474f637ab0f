"""Local NED <-> WGS-84 around a home point."""

from __future__ import annotations

import numpy as np
import pytest

from mavlayer.geodesy import LocalFrame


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
