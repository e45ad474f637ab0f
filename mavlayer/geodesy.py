"""Local NED around a home point <-> WGS-84 latitude, longitude, altitude.

A topocentric frame (pyproj ``+proj=topocentric`` on the WGS-84 ellipsoid,
geocentric in between): exact on the ellipsoid, not a flat-earth
approximation, and vectorised over numpy arrays. Altitudes are ellipsoidal
(WGS-84) heights in metres; down is minus the topocentric "up".
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pyproj import Transformer


class LocalFrame:
    """North-east-down metres around ``(home_lat_deg, home_lon_deg, home_alt_m)``."""

    def __init__(self, home_lat_deg: float, home_lon_deg: float, home_alt_m: float) -> None:
        if not all(math.isfinite(v) for v in (home_lat_deg, home_lon_deg, home_alt_m)):
            raise ValueError("home coordinates must be finite")
        if not -90.0 <= home_lat_deg <= 90.0 or not -180.0 <= home_lon_deg <= 180.0:
            raise ValueError(f"home ({home_lat_deg}, {home_lon_deg}) out of range")
        self.home_lat_deg = float(home_lat_deg)
        self.home_lon_deg = float(home_lon_deg)
        self.home_alt_m = float(home_alt_m)
        pipeline = (
            "+proj=pipeline +step +proj=axisswap +order=2,1 +step +proj=unitconvert "
            "+xy_in=deg +xy_out=rad +step +proj=cart +ellps=WGS84 "
            f"+step +proj=topocentric +ellps=WGS84 +lat_0={self.home_lat_deg!r} "
            f"+lon_0={self.home_lon_deg!r} +h_0={self.home_alt_m!r}"
        )
        self._to_enu = Transformer.from_pipeline(pipeline)

    def to_geodetic(
        self, north_m: ArrayLike, east_m: ArrayLike, down_m: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """NED metres -> (lat_deg, lon_deg, alt_m)."""
        n, e, d = (np.asarray(v, dtype=float) for v in (north_m, east_m, down_m))
        lat, lon, alt = self._to_enu.transform(e, n, -d, direction="INVERSE")
        return (
            np.asarray(lat, dtype=float),
            np.asarray(lon, dtype=float),
            np.asarray(alt, dtype=float),
        )

    def to_local(
        self, lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """(lat_deg, lon_deg, alt_m) -> NED metres (north, east, down)."""
        lat, lon, alt = (np.asarray(v, dtype=float) for v in (lat_deg, lon_deg, alt_m))
        e, n, u = self._to_enu.transform(lat, lon, alt)
        return np.asarray(n, dtype=float), np.asarray(e, dtype=float), -np.asarray(u, dtype=float)
