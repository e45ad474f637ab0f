"""The autopilot's own navigation: AUTO flies the uploaded flight plan, RTL flies home.

:class:`Navigator` turns a vehicle's flight plan (:mod:`sim_vehicle.endpoint.mission`)
and position into the (speed, turn rate) of the fleet's velocity command,
on the vehicle's own guidance (:mod:`sim_vehicle.dynamics.guidance`), every
inner step while the vehicle is in AUTO (PX4's AUTO.MISSION, ArduPlane's AUTO):

- a positional item (NAV_WAYPOINT, NAV_TAKEOFF: the vehicle is airborne) is a
  leg from the previous one (or from where the vehicle was when the item
  became current), followed by :func:`~sim_vehicle.dynamics.guidance.line_turn_rate_rps`;
  it is reached within its acceptance radius (param2, at least
  :data:`MIN_ACCEPTANCE_M`) or once the vehicle is past the leg's end; a
  MISSION_ITEM_REACHED is broadcast and the next item becomes current
  (MISSION_CURRENT);
- NAV_LOITER_UNLIM circles its position for ever (param3 the radius, its sign
  the direction; 0: NAV_LOITER_RAD); NAV_LOITER_TIME for param1 s,
  NAV_LOITER_TURNS for param1 turns; NAV_LAND circles its position (the model
  has no ground); DO_CHANGE_SPEED sets the speed (param2, m/s, within the
  airspeed limits; -1 keeps it); NAV_RETURN_TO_LAUNCH switches to RTL;
- after the last item PX4 loiters at the last position (MISSION_CURRENT
  mission_state COMPLETE, still in AUTO.MISSION), ArduPlane switches to RTL
  ("Mission complete, changing mode to RTL", as its exit_mission_callback does).

Both are navigated every :data:`NAV_PERIOD_MS` of simulation time. RTL
(both dialects) circles home at NAV_LOITER_RAD with
:func:`~sim_vehicle.dynamics.guidance.loiter_turn_rate_rps`: far from home that
field points at it, so the one law flies home and loiters there. Pure.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink2

from mavlayer.flight import coordinated_turn_rate_rps_scalar
from mavlayer.geodesy import LocalFrame
from sim_vehicle.dynamics.guidance import leg_passed, line_turn_rate_rps, loiter_turn_rate_rps
from sim_vehicle.endpoint import mission_items as mi
from sim_vehicle.endpoint.mission import MissionProtocol
from sim_vehicle.endpoint.ports import HostView
from sim_vehicle.endpoint.vehicle_endpoint import VehicleEndpoint

MIN_ACCEPTANCE_M = 10.0
"""Acceptance radius of a waypoint at least this, m (a fixed-wing cannot hit 1 m)."""
MIN_LOITER_RADIUS_M = 10.0
"""A loiter item's radius at least this, m (NAV_LOITER_RAD's lower bound)."""
NAV_PERIOD_MS = 50
"""AUTO and (PX4) RTL are navigated at 20 Hz of simulation time, not at every inner step:
ArduPlane navigates at 10 Hz and steers at 50 Hz, and a fleet command costs a vehicle about
30 us (tools/bench_gcs.py); the command holds between updates."""


class Navigator:
    """AUTO and RTL navigation of every hosted vehicle (see the module docstring)."""

    def __init__(
        self,
        host: HostView,
        missions: MissionProtocol,
        return_to_launch: Callable[[VehicleEndpoint, str], None],
        finish_in_rtl: bool,
    ) -> None:
        self._host = host
        self.missions = missions
        self._rtl = return_to_launch
        self._finish_in_rtl = finish_in_rtl

    # ------------------------------------------------------------ the plan

    def _points(self, ep: VehicleEndpoint) -> list[tuple[float, float] | None]:
        """Each flight-plan item's (north, east), computed once per uploaded plan."""
        nav, plans = ep.nav, ep.mission
        plan_id = plans.ids[mi.MISSION]
        if nav.plan_id != plan_id:
            ident = ep.identity
            frame = LocalFrame(ident.home_lat_deg, ident.home_lon_deg, ident.home_alt_m)
            points: list[tuple[float, float] | None] = []
            for item in plans.items(mi.MISSION):
                if item.command in mi.POSITION_COMMANDS:
                    north, east, _down = frame.to_local(
                        item.lat_deg, item.lon_deg, ident.home_alt_m
                    )
                    points.append((float(north), float(east)))
                else:
                    points.append(None)
            nav.points_m = points
            nav.plan_id = plan_id
        return nav.points_m

    def can_start(self, ep: VehicleEndpoint) -> bool:
        """Whether there is a flight plan to fly (beyond ArduPlane's home item)."""
        return len(ep.mission.items(mi.MISSION)) > self.missions.flown_from()

    def start(self, ep: VehicleEndpoint, first: int | None = None) -> None:
        """Enter AUTO: fly from item ``first`` (None: the current one) from where it is."""
        plans, nav = ep.mission, ep.nav
        lo = self.missions.flown_from()
        if first is not None and lo <= first < len(plans.items(mi.MISSION)):
            plans.current = first
        elif plans.state == mavlink2.MISSION_STATE_COMPLETE or plans.current < lo:
            plans.current = lo  # a finished plan is flown again from its start
        plans.state = mavlink2.MISSION_STATE_ACTIVE
        nav.leg_start_m = None
        nav.loiter_centre_m = None
        nav.loiter_until_ms = None
        self.missions.send_current(ep)

    def pause(self, ep: VehicleEndpoint) -> None:
        """Leave AUTO: the plan keeps its current item (MISSION_CURRENT says paused)."""
        if ep.mission.state == mavlink2.MISSION_STATE_ACTIVE:
            ep.mission.state = mavlink2.MISSION_STATE_PAUSED
        self.missions.send_current(ep)

    # ----------------------------------------------------------- per step

    @staticmethod
    def due(ep: VehicleEndpoint, now_ms: int) -> bool:
        """Whether ``ep``'s navigation is due at ``now_ms`` (then the next is scheduled)."""
        nav = ep.nav
        if now_ms < nav.next_ms:
            return False
        nav.next_ms = now_ms + NAV_PERIOD_MS
        return True

    def _speed(self, ep: VehicleEndpoint) -> float:
        lo, hi = ep.params.get("FW_AIRSPD_MIN"), ep.params.get("FW_AIRSPD_MAX")
        speed = ep.nav.speed_mps
        if not math.isfinite(speed):
            speed = ep.params.get("FW_AIRSPD_TRIM")
        return min(max(speed, lo), hi)

    def _limit(self, ep: VehicleEndpoint, speed: float, rate: float) -> tuple[float, float]:
        max_bank = math.radians(ep.params.get("FW_R_LIM"))
        max_rate = float(coordinated_turn_rate_rps_scalar(speed, max_bank))
        return speed, min(max(rate, -max_rate), max_rate)

    def _circle(self, ep: VehicleEndpoint, speed: float) -> tuple[float, float]:
        fleet, i, nav = self._host.fleet, ep.index, ep.nav
        assert nav.loiter_centre_m is not None
        radius = (
            nav.loiter_radius_m if nav.loiter_radius_m > 0.0 else ep.params.get("NAV_LOITER_RAD")
        )
        rate = loiter_turn_rate_rps(
            float(fleet.north_m[i]),
            float(fleet.east_m[i]),
            float(fleet.heading_rad[i]),
            nav.loiter_centre_m,
            radius,
            speed,
            nav.loiter_direction,
        )
        return self._limit(ep, speed, rate)

    def return_home(self, ep: VehicleEndpoint) -> tuple[float, float]:
        """RTL's command: join and hold the NAV_LOITER_RAD circle round home (0, 0)."""
        nav = ep.nav
        nav.loiter_centre_m, nav.loiter_radius_m, nav.loiter_direction = (0.0, 0.0), 0.0, 1
        trim = ep.params.get("FW_AIRSPD_TRIM")
        return self._circle(ep, trim)

    def auto(self, ep: VehicleEndpoint) -> tuple[float, float]:
        """AUTO's command now: the current item flown (items that complete now are done)."""
        plans, nav = ep.mission, ep.nav
        fleet, i = self._host.fleet, ep.index
        points = self._points(ep)
        items = plans.items(mi.MISSION)
        north, east = float(fleet.north_m[i]), float(fleet.east_m[i])
        for _ in range(len(items) + 1):  # non-flying items complete at once
            if plans.state == mavlink2.MISSION_STATE_COMPLETE or plans.current >= len(items):
                return self._finished(ep, points)
            item, seq = items[plans.current], plans.current
            if item.command == mi.DO_CHANGE_SPEED:
                if _param(item, 1) > 0.0:
                    nav.speed_mps = min(_param(item, 1), 1e3)
                self._advance(ep, seq, reached=False)
                continue
            if item.command == mi.NAV_RETURN_TO_LAUNCH:
                self._advance(ep, seq, reached=True)
                plans.state = mavlink2.MISSION_STATE_COMPLETE
                self._rtl(ep, "mission")
                return self.return_home(ep)
            point = points[seq]
            if point is None:  # not flown here: skip it
                self._advance(ep, seq, reached=False)
                continue
            if nav.loiter_centre_m is not None:  # a loiter item being flown
                now = self._host.time_ms
                if nav.loiter_until_ms is not None and now >= nav.loiter_until_ms:
                    nav.loiter_centre_m = None
                    nav.loiter_until_ms = None
                    nav.leg_start_m = point
                    self._advance(ep, seq, reached=False)
                    continue
                return self._circle(ep, self._speed(ep))
            start = nav.leg_start_m if nav.leg_start_m is not None else (north, east)
            nav.leg_start_m = start
            acceptance = (
                max(_param(item, 1), MIN_ACCEPTANCE_M)
                if item.command == (mi.NAV_WAYPOINT)
                else MIN_ACCEPTANCE_M
            )
            near = math.hypot(north - point[0], east - point[1]) <= acceptance
            if near or leg_passed(north, east, start, point):
                ep.send_fields(_reached_fields(seq))
                if item.command in (mi.NAV_WAYPOINT, mi.NAV_TAKEOFF):
                    nav.leg_start_m = point
                    self._advance(ep, seq, reached=False)
                    continue
                self._start_loiter(ep, item, point)
                return self._circle(ep, self._speed(ep))
            rate = line_turn_rate_rps(north, east, float(fleet.heading_rad[i]), start, point)
            return self._limit(ep, self._speed(ep), rate)
        return self._finished(ep, points)

    def _start_loiter(
        self, ep: VehicleEndpoint, item: mi.MissionItem, point: tuple[float, float]
    ) -> None:
        nav = ep.nav
        nav.loiter_centre_m = point
        radius = min(max(_param(item, 2), -1e5), 1e5) if item.command != mi.NAV_LAND else 0.0
        nav.loiter_radius_m = max(abs(radius), MIN_LOITER_RADIUS_M) if radius else 0.0
        nav.loiter_direction = -1 if radius < 0.0 else 1
        now = self._host.time_ms
        if item.command == mi.NAV_LOITER_TIME:
            nav.loiter_until_ms = now + round(min(max(_param(item, 0), 0.0), 1e7) * 1000.0)
        elif item.command == mi.NAV_LOITER_TURNS:
            r = nav.loiter_radius_m or ep.params.get("NAV_LOITER_RAD")
            lap_s = math.tau * r / self._speed(ep)
            nav.loiter_until_ms = now + round(min(max(_param(item, 0), 0.0), 1e5) * lap_s * 1000.0)
        else:
            nav.loiter_until_ms = None  # unlimited (and LAND: no ground to land on)

    def _advance(self, ep: VehicleEndpoint, seq: int, *, reached: bool) -> None:
        plans = ep.mission
        if reached:
            ep.send_fields(_reached_fields(seq))
        plans.current = seq + 1
        if plans.current >= len(plans.items(mi.MISSION)):
            plans.current = seq  # MISSION_CURRENT stays on the last item
            plans.state = mavlink2.MISSION_STATE_COMPLETE
        self.missions.send_current(ep)

    def _finished(
        self, ep: VehicleEndpoint, points: list[tuple[float, float] | None]
    ) -> tuple[float, float]:
        nav, plans = ep.nav, ep.mission
        if plans.state != mavlink2.MISSION_STATE_COMPLETE:
            plans.state = mavlink2.MISSION_STATE_COMPLETE
            self.missions.send_current(ep)
        if self._finish_in_rtl:
            ep.send_text(mavlink2.MAV_SEVERITY_INFO, "Mission complete, changing mode to RTL")
            self._rtl(ep, "mission complete")
            return self.return_home(ep)
        if nav.loiter_centre_m is None:
            last = next((p for p in reversed(points) if p is not None), None)
            if last is None:
                fleet, i = self._host.fleet, ep.index
                last = (float(fleet.north_m[i]), float(fleet.east_m[i]))
            nav.loiter_centre_m, nav.loiter_radius_m, nav.loiter_direction = last, 0.0, 1
            nav.loiter_until_ms = None
        return self._circle(ep, self._speed(ep))


def _param(item: mi.MissionItem, k: int) -> float:
    """param k+1 of ``item``; 0 when it is not a finite number (MAVLink's NaN = unset)."""
    value = item.params[k]
    return value if math.isfinite(value) else 0.0


def _reached_fields(seq: int) -> tuple[type, tuple[int]]:
    return mavlink2.MAVLink_mission_item_reached_message, (seq,)
