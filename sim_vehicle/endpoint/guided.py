"""ArduPlane's GUIDED dialect as the simulated vehicle emulates it (``--autopilot ardupilot``).

The counterpart of :mod:`sim_vehicle.endpoint.offboard` for a vehicle that
presents itself as ArduPlane (4.7-dev, read from its source and checked
against its SITL; docs/mavlink-profile.md "ArduPlane dialect"):

- modes are ArduPlane's numbers (:class:`mavlayer.modes.PlaneMode`); the
  vehicle starts in CRUISE (straight and level at AIRSPEED_CRUISE: no pilot
  input), and MAV_CMD_DO_SET_MODE (custom mode in param2) answers FAILED for a
  mode it does not emulate, UNSUPPORTED without the custom-mode flag;
- external control only in GUIDED: SET_ATTITUDE_TARGET is read as ArduPlane
  reads it (the type mask inverted; roll forced when the attitude or the roll
  rate is "used") and forces the roll, clamped to ROLL_LIMIT_DEG, for
  :data:`FORCED_ATTITUDE_MS` of simulation time; then GUIDED falls back to
  circling its guided point (where GUIDED was entered, or DO_REPOSITION's);
  pitch and throttle targets are accepted and not flown (the model is planar,
  the airspeed comes from the speed commands). Outside GUIDED both setpoint
  messages are ignored, as ArduPlane does; SET_POSITION_TARGET_LOCAL_NED is
  taken only as a MAV_FRAME_LOCAL_OFFSET_NED altitude move (a STATUSTEXT; the
  planar model keeps its height);
- MAV_CMD_GUIDED_CHANGE_SPEED (param1 airspeed type, param2 m/s; FAILED
  outside GUIDED or outside AIRSPEED_MIN..MAX, DENIED for another speed
  type), _HEADING (heading hold with the command's lateral acceleration
  limit) and _ALTITUDE (accepted in GUIDED, not flown); DO_CHANGE_SPEED in
  GUIDED; DO_REPOSITION (COMMAND_INT, degE7) circles a point; NAV_LOITER_UNLIM
  and NAV_RETURN_TO_LAUNCH switch mode;
- arming is accepted in the air; disarming in flight needs the force value
  21196 in param2 (FAILED otherwise), as ArduPlane wants;
- the GCS failsafe of FS_GCS_ENABL: no HEARTBEAT from sysid 255 for
  FS_SHORT_TIMEOUT, then FS_LONG_TIMEOUT, triggers FS_SHORT_ACTN and
  FS_LONG_ACTN (in GUIDED the defaults change nothing; 1 = CIRCLE / RTL, 2 =
  FBWA) with ArduPlane's STATUSTEXTs.

LOITER, RTL and GUIDED's fallback circle a centre at WP_LOITER_RAD by a
vector field (:func:`loiter_turn_rate_rps`); CIRCLE banks a third of the roll
limit; the manual and stabilised modes fly wings level. Pure: simulation
time only.
"""

from __future__ import annotations

import logging
import math

from pymavlink.dialects.v20 import common as mavlink2

from mavlayer.flight import GRAVITY_MPS2, coordinated_turn_rate_rps_scalar
from mavlayer.geodesy import LocalFrame
from mavlayer.modes import PlaneMode
from mavlayer.profile import GCS_SYSID
from mavlayer.udp import Address
from sim_vehicle.dynamics.guidance import (
    COURSE_GAIN_PER_S,
    loiter_turn_rate_rps,
    wrap_pi,
)
from sim_vehicle.endpoint.mission import MissionProtocol
from sim_vehicle.endpoint.navigator import Navigator
from sim_vehicle.endpoint.ports import ACCEPTED, DENIED, UNSUPPORTED, HostView
from sim_vehicle.endpoint.vehicle_endpoint import Message, VehicleEndpoint

logger = logging.getLogger(__name__)

FAILED: int = mavlink2.MAV_RESULT_FAILED
"""MAV_RESULT_FAILED: what ArduPlane answers for a command it cannot carry out now."""
FORCED_ATTITUDE_MS = 3000
"""ArduPlane holds a SET_ATTITUDE_TARGET this long (mode_guided.cpp, fixed, no parameter)."""
FORCE_DISARM_MAGIC = 21196.0
"""COMPONENT_ARM_DISARM param2 that forces a disarm in flight."""
START_MODE = PlaneMode.CRUISE
"""The mode an emulated ArduPlane starts in (airborne, straight and level)."""
EMULATED_MODES = frozenset(
    (
        PlaneMode.MANUAL,
        PlaneMode.CIRCLE,
        PlaneMode.STABILIZE,
        PlaneMode.TRAINING,
        PlaneMode.ACRO,
        PlaneMode.FBWA,
        PlaneMode.FBWB,
        PlaneMode.CRUISE,
        PlaneMode.RTL,
        PlaneMode.LOITER,
        PlaneMode.GUIDED,
        PlaneMode.AUTO,
    )
)
"""Modes DO_SET_MODE may select (the rest need a runway or VTOL motors; AUTO a mission)."""
CIRCLING_MODES = frozenset((PlaneMode.GUIDED, PlaneMode.LOITER, PlaneMode.RTL))
"""Modes that circle a centre (GUIDED's point, where LOITER began, home)."""
NAVIGATED_MODES = CIRCLING_MODES | {PlaneMode.AUTO}
"""Modes whose command follows the vehicle's position (the circling ones at every inner
step, AUTO at the navigator's rate)."""
FAILSAFE_CONTINUE_MODES = frozenset((PlaneMode.AUTO, PlaneMode.GUIDED, PlaneMode.LOITER))
"""Modes in which ArduPlane's default failsafe actions (0) change nothing."""
GCS_FAILSAFE_TYPE = 3
"""ArduPlane's failsafe_state FAILSAFE_GCS (the ``type=`` of its failsafe texts)."""
GCS_FAILSAFE_REASON = 5
"""ArduPlane's ModeReason::GCS_FAILSAFE (the ``reason=`` of its failsafe texts)."""


class Guided:
    """ArduPlane's modes, GUIDED setpoints and GCS failsafe for every hosted vehicle.

    About twenty methods, one job (ArduPlane's flight control as the manager and
    common GCSs meet it): one handler per message or command it emulates
    (``on_*`` and ``cmd_*``, the entries of the dispatch and command tables), the
    mode switch, and the setpoint-timeout and GCS failsafes they share state with."""

    def __init__(self, host: HostView, missions: MissionProtocol | None = None) -> None:
        self._host = host
        self.missions = missions if missions is not None else MissionProtocol(host, "ardupilot")
        self.navigator = Navigator(host, self.missions, self.return_to_launch, finish_in_rtl=True)

    # ------------------------------------------------------------- setpoints

    def on_position_target(self, ep: VehicleEndpoint, msg: Message, _addr: Address) -> None:
        """SET_POSITION_TARGET_LOCAL_NED: only a LOCAL_OFFSET_NED altitude move in GUIDED."""
        if ep.mode is not PlaneMode.GUIDED or (
            int(msg.coordinate_frame) != mavlink2.MAV_FRAME_LOCAL_OFFSET_NED
        ):
            ep.counters.ignored_messages += 1
            return
        z = float(msg.z)
        if not math.isfinite(z):
            ep.counters.setpoints_rejected += 1
            return
        # ArduPlane: "just do altitude for now"; the planar model keeps its height.
        alt = -float(self._host.fleet.down_m[ep.index]) - z
        ep.send_text(mavlink2.MAV_SEVERITY_INFO, f"Change alt to {alt:.1f}")

    def on_attitude_target(self, ep: VehicleEndpoint, msg: Message, _addr: Address) -> None:
        """SET_ATTITUDE_TARGET in GUIDED, read as ArduPlane reads its (inverted) type mask."""
        if ep.mode is not PlaneMode.GUIDED:
            ep.counters.ignored_messages += 1
            return
        used = (int(msg.type_mask) ^ 0xFF) & 0b1000_0111  # attitude and body-rate bits, "used"
        if not used & 0b1000_0001:
            ep.counters.setpoints_accepted += 1  # pitch, yaw or throttle only: not flown here
            return
        w, x, y, z = (float(v) for v in msg.q)
        if not all(math.isfinite(v) for v in (w, x, y, z)):
            ep.counters.setpoints_rejected += 1
            return
        roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        limit = math.radians(ep.params.get("FW_R_LIM"))
        ep.guided.forced_roll_rad = min(max(roll, -limit), limit)
        ep.guided.forced_roll_ms = self._host.time_ms
        ep.counters.setpoints_accepted += 1
        self.command_for_mode(ep)

    # -------------------------------------------------------------- per step

    def on_gcs_heartbeat(self, ep: VehicleEndpoint, msg: Message) -> None:
        """A HEARTBEAT: from the GCS (sysid 255) it feeds the GCS failsafe."""
        if msg.get_srcSystem() == GCS_SYSID:
            ep.guided.last_gcs_heartbeat_ms = self._host.time_ms

    def check_setpoint_timeout(self, ep: VehicleEndpoint, now_ms: int) -> None:
        """Every inner step: the forced roll's 3 s, the GCS failsafe, navigation."""
        g = ep.guided
        if g.forced_roll_ms is not None and now_ms - g.forced_roll_ms >= FORCED_ATTITUDE_MS:
            g.forced_roll_ms = None  # back to GUIDED's own navigation
            if ep.mode is PlaneMode.GUIDED:
                self._start_circle(ep)
        self._check_gcs_failsafe(ep, now_ms)
        if ep.mode in CIRCLING_MODES or (
            ep.mode is PlaneMode.AUTO and self.navigator.due(ep, now_ms)
        ):
            self.command_for_mode(ep)

    def next_check_ms(self, ep: VehicleEndpoint, now_ms: int) -> int:
        """Every step: the circling modes are commanded at each one."""
        return now_ms

    def _check_gcs_failsafe(self, ep: VehicleEndpoint, now_ms: int) -> None:
        g = ep.guided
        if ep.params.get("FS_GCS_ENABL") < 0.5 or g.last_gcs_heartbeat_ms is None:
            return
        silent_s = (now_ms - g.last_gcs_heartbeat_ms) / 1000.0
        if g.failsafe_stage and silent_s < ep.params.get("FS_SHORT_TIMEOUT"):
            word = "Short" if g.failsafe_stage == 1 else "Long"
            g.failsafe_stage = 0
            ep.send_text(
                mavlink2.MAV_SEVERITY_WARNING,
                f"Failsafe. {word} event off: reason={GCS_FAILSAFE_REASON}",
            )
            return
        if not ep.armed:
            return
        if g.failsafe_stage == 0 and silent_s > ep.params.get("FS_SHORT_TIMEOUT"):
            g.failsafe_stage = 1
            self._failsafe_event(ep, "Short", _short_action(ep))
        if g.failsafe_stage == 1 and silent_s > ep.params.get("FS_LONG_TIMEOUT"):
            g.failsafe_stage = 2
            self._failsafe_event(ep, "Long", _long_action(ep))

    def _failsafe_event(self, ep: VehicleEndpoint, word: str, mode: PlaneMode | None) -> None:
        ep.counters.failsafes += 1
        ep.send_text(
            mavlink2.MAV_SEVERITY_WARNING,
            f"Failsafe. {word} event on: type={GCS_FAILSAFE_TYPE}/reason={GCS_FAILSAFE_REASON}",
        )
        if mode is not None:
            self.set_mode(ep, mode, "failsafe")

    # ----------------------------------------------------------------- modes

    def _start_circle(self, ep: VehicleEndpoint) -> None:
        f, i = self._host.fleet, ep.index
        if ep.mode is PlaneMode.RTL:
            ep.guided.centre_m = (0.0, 0.0)  # home
        else:
            ep.guided.centre_m = (float(f.north_m[i]), float(f.east_m[i]))

    def set_mode(self, ep: VehicleEndpoint, mode: PlaneMode, why: str) -> None:
        """Switch to ``mode`` (ArduPlane's "Mode X" text, a HEARTBEAT, the new command)."""
        if mode is ep.mode:
            return
        if ep.mode is PlaneMode.AUTO:
            self.navigator.pause(ep)
        ep.mode = mode
        if mode is PlaneMode.AUTO:
            self.navigator.start(ep)
        g = ep.guided
        g.target_heading_rad = None
        if mode is PlaneMode.GUIDED:
            g.forced_roll_ms = None
            ep.target_speed_mps = math.nan  # GUIDED starts at AIRSPEED_CRUISE
        if mode in CIRCLING_MODES:
            self._start_circle(ep)
        logger.info("vehicle %d: mode %s (%s)", ep.sysid, mode.name, why)
        ep.announce_state()
        self.command_for_mode(ep)

    def _speed(self, ep: VehicleEndpoint) -> float:
        lo, hi = ep.params.get("FW_AIRSPD_MIN"), ep.params.get("FW_AIRSPD_MAX")
        speed = ep.target_speed_mps
        if ep.mode is not PlaneMode.GUIDED or not math.isfinite(speed):
            speed = ep.params.get("FW_AIRSPD_TRIM")
        return min(max(speed, lo), hi)

    def command_for_mode(self, ep: VehicleEndpoint) -> None:
        """Give the fleet vehicle ``ep.index`` the command of its mode and setpoints."""
        fleet, i, g = self._host.fleet, ep.index, ep.guided
        speed = self._speed(ep)
        roll_limit = math.radians(ep.params.get("FW_R_LIM"))
        mode = ep.mode
        if mode is PlaneMode.GUIDED and g.forced_roll_ms is not None:
            fleet.command_attitude(i, g.forced_roll_rad, speed)
            return
        if mode is PlaneMode.CIRCLE:
            fleet.command_attitude(i, roll_limit / 3.0, speed)
            return
        if mode is PlaneMode.AUTO:
            fleet.command_velocity(i, *self.navigator.auto(ep))
            return
        max_rate = float(coordinated_turn_rate_rps_scalar(speed, roll_limit))
        course = float(fleet.heading_rad[i])
        rate = 0.0
        if mode is PlaneMode.GUIDED and g.target_heading_rad is not None:
            bank = min(roll_limit, g.heading_bank_rad)
            max_rate = float(coordinated_turn_rate_rps_scalar(speed, bank))
            rate = COURSE_GAIN_PER_S * wrap_pi(g.target_heading_rad - course)
        elif mode in CIRCLING_MODES:
            if g.centre_m is None:
                self._start_circle(ep)
            assert g.centre_m is not None
            north, east = float(fleet.north_m[i]), float(fleet.east_m[i])
            radius = ep.params.get("NAV_LOITER_RAD")
            rate = loiter_turn_rate_rps(north, east, course, g.centre_m, radius, speed)
        fleet.command_velocity(i, speed, min(max(rate, -max_rate), max_rate))

    # -------------------------------------------------------------- commands

    def cmd_arm(self, ep: VehicleEndpoint, p: list[float], _out: list[Message]) -> int:
        """COMPONENT_ARM_DISARM: arm in the air; disarm in flight only with the force value."""
        if p[0] == 1.0:
            if not ep.armed:
                ep.armed = True
                ep.send_text(mavlink2.MAV_SEVERITY_INFO, "Throttle armed")
                ep.announce_state()
            return ACCEPTED
        if p[0] == 0.0:
            if p[1] != FORCE_DISARM_MAGIC:
                return FAILED  # flying: ArduPlane refuses an unforced disarm
            if ep.armed:
                ep.armed = False
                ep.send_text(mavlink2.MAV_SEVERITY_INFO, "Throttle disarmed")
                ep.announce_state()
            return ACCEPTED
        return DENIED

    def cmd_set_mode(self, ep: VehicleEndpoint, p: list[float], _out: list[Message]) -> int:
        """DO_SET_MODE: param1 with the custom-mode flag, param2 ArduPlane's mode number."""
        if not all(math.isfinite(v) for v in p[:2]):
            return DENIED
        if not int(p[0]) & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return UNSUPPORTED
        mode = PlaneMode.from_custom_mode(int(p[1]))
        if mode is None or mode not in EMULATED_MODES:
            return FAILED
        if mode is PlaneMode.AUTO and not self.navigator.can_start(ep):
            return FAILED  # ArduPlane would end the empty mission at once
        self.set_mode(ep, mode, "commanded")
        return ACCEPTED

    def cmd_change_speed(self, ep: VehicleEndpoint, p: list[float], _out: list[Message]) -> int:
        """MAV_CMD_DO_CHANGE_SPEED: in GUIDED, param2 the airspeed (-1 or 0: no change)."""
        if ep.mode is not PlaneMode.GUIDED:
            return FAILED
        speed = p[1]
        if speed in (-1.0, 0.0) or int(p[0]) != mavlink2.SPEED_TYPE_AIRSPEED:
            return ACCEPTED
        return self._set_airspeed(ep, speed)

    def _set_airspeed(self, ep: VehicleEndpoint, speed: float) -> int:
        lo, hi = ep.params.get("FW_AIRSPD_MIN"), ep.params.get("FW_AIRSPD_MAX")
        if not (math.isfinite(speed) and lo <= speed <= hi):
            return FAILED
        ep.target_speed_mps = speed
        self.command_for_mode(ep)
        return ACCEPTED

    def cmd_guided_change_speed(
        self, ep: VehicleEndpoint, p: list[float], _out: list[Message]
    ) -> int:
        """MAV_CMD_GUIDED_CHANGE_SPEED: GUIDED only, airspeed type only, within the limits."""
        if ep.mode is not PlaneMode.GUIDED:
            return FAILED
        if not math.isfinite(p[0]) or int(p[0]) != mavlink2.SPEED_TYPE_AIRSPEED:
            return DENIED
        return self._set_airspeed(ep, p[1])

    def cmd_guided_change_heading(
        self, ep: VehicleEndpoint, p: list[float], _out: list[Message]
    ) -> int:
        """MAV_CMD_GUIDED_CHANGE_HEADING: param1 type, param2 deg in [0, 360), param3 m/s^2."""
        if ep.mode is not PlaneMode.GUIDED:
            return FAILED
        if not all(math.isfinite(v) for v in p[:3]) or not 0.0 <= p[1] < 360.0:
            return DENIED
        kind = int(p[0])
        if kind == mavlink2.HEADING_TYPE_DEFAULT:
            ep.guided.target_heading_rad = None
            self.command_for_mode(ep)
            return ACCEPTED
        if kind not in (mavlink2.HEADING_TYPE_COURSE_OVER_GROUND, mavlink2.HEADING_TYPE_HEADING):
            return DENIED
        ep.guided.target_heading_rad = wrap_pi(math.radians(p[1]))
        ep.guided.heading_bank_rad = math.atan(max(p[2], 0.05) / GRAVITY_MPS2)
        ep.guided.forced_roll_ms = None
        self.command_for_mode(ep)
        return ACCEPTED

    def cmd_guided_change_altitude(
        self, ep: VehicleEndpoint, p: list[float], _out: list[Message]
    ) -> int:
        """MAV_CMD_GUIDED_CHANGE_ALTITUDE: accepted in GUIDED (z not -1 or 0), not flown."""
        if ep.mode is not PlaneMode.GUIDED:
            return FAILED
        if not math.isfinite(p[6]) or p[6] in (-1.0, 0.0):
            return DENIED
        return ACCEPTED

    def cmd_reposition(self, ep: VehicleEndpoint, p: list[float], _out: list[Message]) -> int:
        """MAV_CMD_DO_REPOSITION (COMMAND_INT, x/y degE7): circle there in GUIDED."""
        lat, lon = p[4] * 1e-7, p[5] * 1e-7
        if not (math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90 and abs(lon) <= 180):
            return DENIED
        flags = int(p[1]) if math.isfinite(p[1]) else 0
        change_mode = bool(flags & mavlink2.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE)
        if not change_mode and ep.mode is not PlaneMode.GUIDED:
            return FAILED
        ident = ep.identity
        frame = LocalFrame(ident.home_lat_deg, ident.home_lon_deg, ident.home_alt_m)
        north, east, _down = frame.to_local(lat, lon, ident.home_alt_m)
        self.set_mode(ep, PlaneMode.GUIDED, "reposition")
        ep.guided.centre_m = (float(north), float(east))
        ep.guided.target_heading_rad = None
        self.command_for_mode(ep)
        return ACCEPTED

    def cmd_loiter_unlimited(self, ep: VehicleEndpoint, _p: list[float], _o: list[Message]) -> int:
        """MAV_CMD_NAV_LOITER_UNLIM: LOITER."""
        self.set_mode(ep, PlaneMode.LOITER, "commanded")
        return ACCEPTED

    def cmd_return_to_launch(self, ep: VehicleEndpoint, _p: list[float], _o: list[Message]) -> int:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH: RTL."""
        self.set_mode(ep, PlaneMode.RTL, "commanded")
        return ACCEPTED

    def return_to_launch(self, ep: VehicleEndpoint, why: str) -> None:
        """Switch to RTL (mission end or RTL item, the battery failsafe)."""
        self.set_mode(ep, PlaneMode.RTL, why)

    def cmd_mission_start(self, ep: VehicleEndpoint, p: list[float], _o: list[Message]) -> int:
        """MAV_CMD_MISSION_START: AUTO from item param1 (0: the current one)."""
        if not self.navigator.can_start(ep):
            return FAILED
        first = int(p[0]) if math.isfinite(p[0]) and p[0] > 0 else None
        if ep.mode is PlaneMode.AUTO:
            self.navigator.start(ep, first)
        else:
            if first is not None:
                self.missions.set_current(ep, first)
            self.set_mode(ep, PlaneMode.AUTO, "mission start")
        self.command_for_mode(ep)
        return ACCEPTED


def _short_action(ep: VehicleEndpoint) -> PlaneMode | None:
    action = int(ep.params.get("FS_SHORT_ACTN"))
    mode = ep.mode
    if action == 0:
        keep = mode in FAILSAFE_CONTINUE_MODES or mode is PlaneMode.CIRCLE
        return None if keep else PlaneMode.CIRCLE
    return {1: PlaneMode.CIRCLE, 2: PlaneMode.FBWA, 4: PlaneMode.FBWB}.get(action)


def _long_action(ep: VehicleEndpoint) -> PlaneMode | None:
    action = int(ep.params.get("FS_LONG_ACTN"))
    if action == 0:
        return None if ep.mode in FAILSAFE_CONTINUE_MODES else PlaneMode.RTL
    if action == 2:
        return PlaneMode.FBWA
    return PlaneMode.RTL  # 1 RTL; parachute, AUTO and AUTOLAND are not emulated: RTL
