"""The scenario's NED frame one point at a time, on :mod:`mavlayer.geodesy` (pyproj).

The manager reads one GLOBAL_POSITION_INT or ADSB_VEHICLE at a time and
publishes one state at a time; :class:`ScenarioFrame` gives
:class:`mavlayer.geodesy.LocalFrame`'s exact WGS-84 topocentric conversion
around the scenario's :class:`~mavlayer.geodesy.Home` as plain floats (pyproj's
point path, about 6 us a point; 30 us through arrays, same bits), and many
points at once through the arrays (a tick's positions, the bus's states).
There is no second geodesy on the ground side.

It replaced a written-out WGS-84 -> ECEF -> NED conversion that agreed with
pyproj to within 5e-13 m on every position of every bundled scenario; that
last-bit difference changes one setpoint's float32 yaw rate by 9.3e-10 rad/s
in paper-s1 and threat-obstacle (vehicle 3, t = 139.6 s), so those two runs'
vehicle-3 tlogs differ in 19 of about 20,000 frames; every timeseries.csv and
events.jsonl is unchanged.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from mavlayer.geodesy import Home, LocalFrame

__all__ = ["GEODETIC_ARRAY_MIN", "Home", "ScenarioFrame"]

GEODETIC_ARRAY_MIN = 8
"""From this many points :meth:`ScenarioFrame.to_geodetic_many` converts them as arrays."""


_Triple = tuple[float, float, float]
_Columns = tuple[list[float], list[float], list[float]]


def _many(
    point: Callable[[float, float, float], _Triple],
    arrays: Callable[[list[float], list[float], list[float]], tuple[Any, Any, Any]],
    a: list[float],
    b: list[float],
    c: list[float],
) -> _Columns:
    """``point`` over each (a, b, c), or ``arrays`` at once from :data:`GEODETIC_ARRAY_MIN`."""
    if len(a) < GEODETIC_ARRAY_MIN:
        points = [point(x, y, z) for x, y, z in zip(a, b, c, strict=True)]
        return [p[0] for p in points], [p[1] for p in points], [p[2] for p in points]
    x, y, z = arrays(a, b, c)
    return x.tolist(), y.tolist(), z.tolist()


class ScenarioFrame:
    """Geodetic <-> local NED (north, east, down metres) around ``home``, on floats."""

    def __init__(self, home: Home) -> None:
        self.home = home
        self._frame = LocalFrame(home.lat_deg, home.lon_deg, home.alt_m)

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """Geodetic position -> (north_m, east_m, down_m) around home."""
        return self._frame.to_local_point(lat_deg, lon_deg, alt_m)

    def to_ned_many(
        self, lat_deg: list[float], lon_deg: list[float], alt_m: list[float]
    ) -> tuple[list[float], list[float], list[float]]:
        """:meth:`to_ned` of many points in one conversion (the same bits each); below
        :data:`GEODETIC_ARRAY_MIN` points one by one."""
        return _many(self.to_ned, self._frame.to_local, lat_deg, lon_deg, alt_m)

    def to_geodetic(
        self, north_m: float, east_m: float, down_m: float
    ) -> tuple[float, float, float]:
        """Local NED position -> (lat_deg, lon_deg, alt_m)."""
        return self._frame.to_geodetic_point(north_m, east_m, down_m)

    def to_geodetic_many(
        self, north_m: list[float], east_m: list[float], down_m: list[float]
    ) -> tuple[list[float], list[float], list[float]]:
        """:meth:`to_geodetic` of many points in one conversion (the same bits each).

        Through the arrays one call costs about 30 us and 0.3 us a point, so
        past a handful of points it is the cheaper way (250 states: under
        0.11 ms against 1.4 ms point by point); below
        :data:`GEODETIC_ARRAY_MIN` the points go one by one.
        """
        return _many(self.to_geodetic, self._frame.to_geodetic, north_m, east_m, down_m)
