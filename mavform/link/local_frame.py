"""The scenario's NED frame one point at a time: exact WGS-84 <-> ECEF <-> NED (pure).

The manager reads one GLOBAL_POSITION_INT or ADSB_VEHICLE at a time and
publishes one state at a time; :class:`ScenarioFrame` converts around the
scenario's :class:`mavlayer.geodesy.Home` on plain floats. The conversion is
written out here (ECEF, then the local tangent plane) rather than taken from
:class:`mavlayer.geodesy.LocalFrame` (pyproj): the two agree to within 5e-13 m
on every bundled scenario, but not to the last bit, and the lockstep outputs
are compared byte for byte (the swap is a separate, deliberate change).
"""

from __future__ import annotations

import math

from mavlayer.geodesy import Home

__all__ = ["Home", "ScenarioFrame"]

_WGS84_A_M = 6378137.0
_WGS84_F = 1.0 / 298.257223563
_WGS84_E2 = _WGS84_F * (2.0 - _WGS84_F)


class ScenarioFrame:
    """Geodetic <-> local NED (north, east, down metres) around ``home``, on floats."""

    def __init__(self, home: Home) -> None:
        self.home = home
        lat = math.radians(home.lat_deg)
        lon = math.radians(home.lon_deg)
        self._sl, self._cl = math.sin(lat), math.cos(lat)
        self._so, self._co = math.sin(lon), math.cos(lon)
        self._origin = _to_ecef(lat, lon, home.alt_m)

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """Geodetic position -> (north_m, east_m, down_m) around home."""
        x, y, z = _to_ecef(math.radians(lat_deg), math.radians(lon_deg), alt_m)
        dx, dy, dz = x - self._origin[0], y - self._origin[1], z - self._origin[2]
        east = -self._so * dx + self._co * dy
        north = -self._sl * self._co * dx - self._sl * self._so * dy + self._cl * dz
        up = self._cl * self._co * dx + self._cl * self._so * dy + self._sl * dz
        return north, east, -up

    def to_geodetic(
        self, north_m: float, east_m: float, down_m: float
    ) -> tuple[float, float, float]:
        """Local NED position -> (lat_deg, lon_deg, alt_m)."""
        up = -down_m
        dx = -self._so * east_m - self._sl * self._co * north_m + self._cl * self._co * up
        dy = self._co * east_m - self._sl * self._so * north_m + self._cl * self._so * up
        dz = self._cl * north_m + self._sl * up
        x, y, z = self._origin[0] + dx, self._origin[1] + dy, self._origin[2] + dz
        lon = math.atan2(y, x)
        p = math.hypot(x, y)
        lat = math.atan2(z, p * (1.0 - _WGS84_E2))
        alt = 0.0
        for _ in range(5):  # converges to < 1 mm in 2-3 iterations near the surface
            s = math.sin(lat)
            n = _WGS84_A_M / math.sqrt(1.0 - _WGS84_E2 * s * s)
            alt = p / math.cos(lat) - n
            lat = math.atan2(z, p * (1.0 - _WGS84_E2 * n / (n + alt)))
        return math.degrees(lat), math.degrees(lon), alt


def _to_ecef(lat_rad: float, lon_rad: float, alt_m: float) -> tuple[float, float, float]:
    s = math.sin(lat_rad)
    n = _WGS84_A_M / math.sqrt(1.0 - _WGS84_E2 * s * s)
    c = math.cos(lat_rad)
    return (
        (n + alt_m) * c * math.cos(lon_rad),
        (n + alt_m) * c * math.sin(lon_rad),
        (n * (1.0 - _WGS84_E2) + alt_m) * s,
    )
