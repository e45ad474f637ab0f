"""Local NED around a home point <-> WGS-84 latitude, longitude, altitude.

A topocentric frame (pyproj ``+proj=topocentric`` on the WGS-84 ellipsoid,
geocentric in between): exact on the ellipsoid, not a flat-earth
approximation, and vectorised over numpy arrays. Altitudes are ellipsoidal
(WGS-84) heights in metres; down is minus the topocentric "up".

Besides the vectorised :class:`LocalFrame`, scalar NED -> geodetic functions
(:data:`GeodeticFn`) for callers that convert one point at a time: the
simulated vehicle's telemetry (:func:`wgs84_geodetic`, cached to first order
by :class:`LinearisedGeodetic`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pyproj import Transformer

GeodeticFn = Callable[[float, float, float], tuple[float, float, float]]
"""(north_m, east_m, down_m) -> (lat_deg, lon_deg, alt_m) around a home."""


@dataclass(frozen=True)
class Home:
    """The origin of a local NED frame."""

    lat_deg: float
    """Latitude, WGS-84 degrees."""
    lon_deg: float
    """Longitude, WGS-84 degrees."""
    alt_m: float
    """Altitude, metres."""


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


def wgs84_geodetic(lat0_deg: float, lon0_deg: float, alt0_m: float) -> GeodeticFn:
    """Exact NED -> WGS-84 around a home (:class:`LocalFrame`, one point a call, floats)."""
    frame = LocalFrame(lat0_deg, lon0_deg, alt0_m)

    def to_geodetic(north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
        lat, lon, alt = frame.to_geodetic(north_m, east_m, down_m)
        return float(lat), float(lon), float(alt)

    return to_geodetic


class LinearisedGeodetic:
    """An exact :data:`GeodeticFn`, re-linearised every ``radius_m`` of travel.

    pyproj costs about 15 us a call, once per telemetry snapshot. This
    evaluates ``exact`` at a reference point plus its Jacobian (forward
    differences over ``step_m``) and answers within ``radius_m`` of that
    point to first order. The neglected second-order terms are at most
    ``radius_m**2 / (2 R)``, 0.2 mm at 50 m: fifty times finer than
    GLOBAL_POSITION_INT's 1e-7 deg (1.1 cm). Travelling at 10-20 m/s, it
    re-linearises (four exact calls) every 2.5-5 s.
    """

    def __init__(self, exact: GeodeticFn, radius_m: float = 50.0, step_m: float = 1.0) -> None:
        self._exact = exact
        self._radius2 = radius_m * radius_m
        self._step_m = step_m
        self._ref: tuple[float, float, float] | None = None
        self._base = (0.0, 0.0, 0.0)
        self._jac: tuple[tuple[float, float, float], ...] = ()
        self.relinearisations = 0
        """How many times the reference point moved (four exact calls each)."""

    def __call__(self, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m) of a NED point around home."""
        ref = self._ref
        if ref is not None:
            dn, de, dd = north_m - ref[0], east_m - ref[1], down_m - ref[2]
            if dn * dn + de * de + dd * dd <= self._radius2:
                b, (jn, je, jd) = self._base, self._jac
                return (
                    b[0] + jn[0] * dn + je[0] * de + jd[0] * dd,
                    b[1] + jn[1] * dn + je[1] * de + jd[1] * dd,
                    b[2] + jn[2] * dn + je[2] * de + jd[2] * dd,
                )
        base = self._exact(north_m, east_m, down_m)
        if not all(math.isfinite(v) for v in (north_m, east_m, down_m, *base)):
            return base  # never linearise around a diverged state
        h = self._step_m
        cols: list[tuple[float, float, float]] = []
        for dn, de, dd in ((h, 0.0, 0.0), (0.0, h, 0.0), (0.0, 0.0, h)):
            lat, lon, alt = self._exact(north_m + dn, east_m + de, down_m + dd)
            cols.append(((lat - base[0]) / h, (lon - base[1]) / h, (alt - base[2]) / h))
        self._ref, self._base, self._jac = (north_m, east_m, down_m), base, tuple(cols)
        self.relinearisations += 1
        return base


def flat_earth_geodetic(lat0_deg: float, lon0_deg: float, alt0_m: float) -> GeodeticFn:
    """A local tangent-plane approximation of NED -> WGS-84 around a home (tests only).

    Spherical (equatorial radius), first order: metres off within a few
    kilometres of home. Production code uses :func:`wgs84_geodetic`.
    """
    radius_m = 6_378_137.0
    cos_lat = math.cos(math.radians(lat0_deg))

    def to_geodetic(north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
        lat = lat0_deg + math.degrees(north_m / radius_m)
        lon = lon0_deg + math.degrees(east_m / (radius_m * max(cos_lat, 1e-9)))
        return lat, lon, alt0_m - down_m

    return to_geodetic
