"""Offboard control: arming, flight modes, setpoints, the setpoint-timeout failsafe.

A GCS flies a vehicle in OFFBOARD with SET_POSITION_TARGET_LOCAL_NED
(velocity and yaw rate: the speed and turn-rate profile) or
SET_ATTITUDE_TARGET (bank and, through MAV_CMD_DO_CHANGE_SPEED, speed: the
attitude profile), docs/mavlink-profile.md. OFFBOARD is entered only armed
and with a fresh setpoint, as in PX4; a setpoint older than COM_OF_LOSS_T
switches to LOITER (the failsafe). :meth:`Offboard.command_for_mode` is the
one place that turns mode, setpoint and limits into the fleet's command:
MANUAL flies wings level at trim, LOITER a right-hand circle of
NAV_LOITER_RAD, OFFBOARD the setpoint clamped to FW_AIRSPD_MIN/MAX and the
coordinated-turn rate of FW_R_LIM (eq 1). The autopilot's own modes:
AUTO.MISSION flies the uploaded flight plan and AUTO.RTL flies home and
loiters (:mod:`sim_vehicle.endpoint.navigator`, navigated every inner step);
a GCS selects them with DO_SET_MODE (main mode 4, sub mode 4 or 5),
MAV_CMD_MISSION_START, MAV_CMD_NAV_RETURN_TO_LAUNCH (the RTL button) and
MAV_CMD_NAV_LOITER_UNLIM (AUTO.LOITER). Pure: simulation time only.
"""

from __future__ import annotations

import logging
import math

from pymavlink.dialects.v20 import common as mavlink2

from mavlayer.flight import coordinated_turn_rate_rps_scalar
from mavlayer.modes import FlightMode
from mavlayer.profile import (
    ACCELERATION_IGNORE,
    BODY_FRAMES,
    POSITION_IGNORE,
    VELOCITY_IGNORE,
    YAW_RATE_IGNORE,
)
from mavlayer.udp import Address
from sim_vehicle.endpoint.mission import MissionProtocol
from sim_vehicle.endpoint.navigator import Navigator
from sim_vehicle.endpoint.ports import ACCEPTED, DENIED, NEVER_MS, HostView
from sim_vehicle.endpoint.vehicle_endpoint import Message, Setpoint, VehicleEndpoint

logger = logging.getLogger(__name__)

MAX_SETPOINT_SPEED_FACTOR = 3.0
"""Setpoint speeds above this times FW_AIRSPD_MAX are refused, not clamped."""
MAX_SETPOINT_TURN_RATE_RPS = math.pi
"""Setpoint turn rates beyond this (180 deg/s) are refused, not clamped."""
REJECT_TEXT_INTERVAL_MS = 1000
"""At most one "Rejected: ..." STATUSTEXT per this much simulation time."""
NAVIGATED_MODES = frozenset((FlightMode.MISSION, FlightMode.RTL))
"""Modes whose command follows the vehicle's position (navigated every inner step)."""


class Offboard:
    """Arming, modes and setpoints of every hosted vehicle, and the fleet commands they give."""

    def __init__(self, host: HostView, missions: MissionProtocol | None = None) -> None:
        self._host = host
        self.missions = missions if missions is not None else MissionProtocol(host, "px4")
        self.navigator = Navigator(host, self.missions, self.return_to_launch, finish_in_rtl=False)

    # ------------------------------------------------------------- setpoints

    def on_position_target(self, ep: VehicleEndpoint, msg: Message, _addr: Address) -> None:
        """SET_POSITION_TARGET_LOCAL_NED: velocity (forward speed) and yaw rate only."""
        mask = int(msg.type_mask)
        frame = int(msg.coordinate_frame)
        uses_vel_rate = (
            mask & (POSITION_IGNORE | ACCELERATION_IGNORE)
            == (POSITION_IGNORE | ACCELERATION_IGNORE)
            and mask & (VELOCITY_IGNORE | YAW_RATE_IGNORE) == 0
        )
        if not uses_vel_rate or frame not in (*BODY_FRAMES, mavlink2.MAV_FRAME_LOCAL_NED):
            self._reject_setpoint(ep, f"unsupported setpoint mask {mask} frame {frame}")
            return
        vx, vy, rate = float(msg.vx), float(msg.vy), float(msg.yaw_rate)
        speed = vx if frame in BODY_FRAMES else math.hypot(vx, vy)
        if not self._setpoint_fields_ok(ep, speed, rate):
            return
        ep.setpoint = Setpoint("velocity", speed, turn_rate_rps=rate, time_ms=self._host.time_ms)
        ep.counters.setpoints_accepted += 1
        if ep.mode is FlightMode.OFFBOARD:
            self.command_for_mode(ep)

    def on_attitude_target(self, ep: VehicleEndpoint, msg: Message, _addr: Address) -> None:
        """SET_ATTITUDE_TARGET: the bank of the quaternion (clamped to FW_R_LIM)."""
        if int(msg.type_mask) & mavlink2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
            self._reject_setpoint(ep, "attitude target without attitude")
            return
        w, x, y, z = (float(v) for v in msg.q)
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        if not (math.isfinite(norm) and 0.9 <= norm <= 1.1):
            self._reject_setpoint(ep, "attitude target quaternion not unit")
            return
        w, x, y, z = w / norm, x / norm, y / norm, z / norm
        bank = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        limit = math.radians(ep.params.get("FW_R_LIM"))
        bank = min(max(bank, -limit), limit)
        speed = ep.target_speed_mps
        if not math.isfinite(speed):
            speed = ep.params.get("FW_AIRSPD_TRIM")
        ep.setpoint = Setpoint("attitude", speed, bank_rad=bank, time_ms=self._host.time_ms)
        ep.counters.setpoints_accepted += 1
        if ep.mode is FlightMode.OFFBOARD:
            self.command_for_mode(ep)

    def _setpoint_fields_ok(self, ep: VehicleEndpoint, speed: float, rate: float) -> bool:
        max_speed = MAX_SETPOINT_SPEED_FACTOR * ep.params.get("FW_AIRSPD_MAX")
        if not (math.isfinite(speed) and 0.0 <= speed <= max_speed):
            self._reject_setpoint(ep, f"setpoint speed {speed:g} m/s refused")
            return False
        if not (math.isfinite(rate) and abs(rate) <= MAX_SETPOINT_TURN_RATE_RPS):
            self._reject_setpoint(ep, f"setpoint turn rate {rate:g} rad/s refused")
            return False
        return True

    def _reject_setpoint(self, ep: VehicleEndpoint, reason: str) -> None:
        ep.counters.setpoints_rejected += 1
        logger.debug("vehicle %d: %s", ep.sysid, reason)
        now_ms = self._host.time_ms
        if now_ms - ep.last_reject_text_ms >= REJECT_TEXT_INTERVAL_MS:
            ep.last_reject_text_ms = now_ms
            ep.send_text(mavlink2.MAV_SEVERITY_WARNING, f"Rejected: {reason}")

    # -------------------------------------------------------------- failsafe

    def on_gcs_heartbeat(self, ep: VehicleEndpoint, msg: Message) -> None:
        """PX4's offboard failsafe is the setpoint timeout only: a GCS heartbeat changes nothing."""

    def _lost_at_ms(self, ep: VehicleEndpoint) -> int:
        """The first time at which OFFBOARD's setpoint is older than COM_OF_LOSS_T."""
        last = ep.setpoint.time_ms if ep.setpoint is not None else -(10**12)
        return last + round(ep.params.get("COM_OF_LOSS_T") * 1000.0) + 1

    def check_setpoint_timeout(self, ep: VehicleEndpoint, now_ms: int) -> None:
        """OFFBOARD without a setpoint for COM_OF_LOSS_T: failsafe to LOITER; AUTO navigation."""
        mode = ep.mode
        if mode is not FlightMode.OFFBOARD:
            # Identity tests: an Enum's hash is Python code, and this runs every inner step.
            navigated = mode is FlightMode.MISSION or mode is FlightMode.RTL
            if navigated and self.navigator.due(ep, now_ms):
                self.command_for_mode(ep)
            return
        if now_ms >= self._lost_at_ms(ep):
            ep.counters.failsafes += 1
            ep.mode = FlightMode.LOITER
            ep.send_text(mavlink2.MAV_SEVERITY_WARNING, "Failsafe: offboard lost, LOITER")
            ep.announce_state()
            self.command_for_mode(ep)

    def next_check_ms(self, ep: VehicleEndpoint, now_ms: int) -> int:
        """When :meth:`check_setpoint_timeout` can next act: OFFBOARD, the first step past
        the setpoint's timeout; MISSION or RTL, the navigator's next time; else never."""
        mode = ep.mode
        if mode is not FlightMode.OFFBOARD:
            if mode is FlightMode.MISSION or mode is FlightMode.RTL:
                return ep.nav.next_ms
            return NEVER_MS
        return self._lost_at_ms(ep)

    # ----------------------------------------------------------------- modes

    def set_mode(self, ep: VehicleEndpoint, mode: FlightMode, why: str) -> None:
        """Switch to ``mode`` (a STATUSTEXT saying ``why``, a HEARTBEAT, the new command)."""
        if mode is ep.mode:
            return
        if ep.mode is FlightMode.MISSION:
            self.navigator.pause(ep)
        ep.mode = mode
        if mode is FlightMode.MISSION:
            self.navigator.start(ep)
        ep.send_text(mavlink2.MAV_SEVERITY_INFO, f"Mode {mode.name} ({why})")
        ep.announce_state()
        self.command_for_mode(ep)

    def command_for_mode(self, ep: VehicleEndpoint) -> None:
        """Give the fleet vehicle ``ep.index`` the command of its mode, setpoint and limits."""
        fleet = self._host.fleet
        trim = ep.params.get("FW_AIRSPD_TRIM")
        i = ep.index
        if ep.mode is FlightMode.OFFBOARD and ep.setpoint is not None:
            sp = ep.setpoint
            lo, hi = ep.params.get("FW_AIRSPD_MIN"), ep.params.get("FW_AIRSPD_MAX")
            speed = min(max(sp.speed_mps, lo), hi)
            if sp.kind == "attitude":
                fleet.command_attitude(i, sp.bank_rad, speed)
                return
            max_bank = math.radians(ep.params.get("FW_R_LIM"))
            max_rate = float(coordinated_turn_rate_rps_scalar(speed, max_bank))
            fleet.command_velocity(i, speed, min(max(sp.turn_rate_rps, -max_rate), max_rate))
        elif ep.mode is FlightMode.LOITER:
            # A right-hand circle of NAV_LOITER_RAD at trim speed, from where it is.
            fleet.command_velocity(i, trim, trim / ep.params.get("NAV_LOITER_RAD"))
        elif ep.mode is FlightMode.MISSION:
            fleet.command_velocity(i, *self.navigator.auto(ep))
        elif ep.mode is FlightMode.RTL:
            fleet.command_velocity(i, *self.navigator.return_home(ep))
        else:
            fleet.command_velocity(i, trim, 0.0)

    # -------------------------------------------------------------- commands

    def cmd_arm(self, ep: VehicleEndpoint, p: list[float], _out: list[Message]) -> int:
        """MAV_CMD_COMPONENT_ARM_DISARM: param1 1 arms, 0 disarms (leaving OFFBOARD)."""
        if p[0] == 1.0:
            if not ep.armed:
                ep.armed = True
                ep.send_text(mavlink2.MAV_SEVERITY_INFO, "Armed")
                ep.announce_state()
            return ACCEPTED
        if p[0] == 0.0:
            if ep.armed:
                ep.armed = False
                if ep.mode is FlightMode.OFFBOARD:
                    self.set_mode(ep, FlightMode.MANUAL, "disarmed")
                ep.send_text(mavlink2.MAV_SEVERITY_INFO, "Disarmed")
                ep.announce_state()
            return ACCEPTED
        return DENIED

    def cmd_set_mode(self, ep: VehicleEndpoint, p: list[float], _out: list[Message]) -> int:
        """MAV_CMD_DO_SET_MODE with PX4 custom main/sub modes; OFFBOARD needs armed + fresh."""
        if not all(math.isfinite(v) for v in p[:3]):
            return DENIED
        base_mode = int(p[0])
        if not base_mode & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return DENIED
        mode = FlightMode.from_main_sub(int(p[1]), int(p[2]))
        if mode is None:
            return DENIED
        if mode is FlightMode.MISSION and not self.navigator.can_start(ep):
            ep.send_text(mavlink2.MAV_SEVERITY_CRITICAL, "Mission rejected: no mission")
            return DENIED
        if mode is FlightMode.OFFBOARD:
            fresh = ep.setpoint is not None and self._host.time_ms < self._lost_at_ms(ep)
            if not (ep.armed and fresh):
                return DENIED
        self.set_mode(ep, mode, "commanded")
        if mode is FlightMode.OFFBOARD:
            self.command_for_mode(ep)
        return ACCEPTED

    def cmd_change_speed(self, ep: VehicleEndpoint, p: list[float], _out: list[Message]) -> int:
        """MAV_CMD_DO_CHANGE_SPEED: param2 the airspeed (-1 = no change), within the limits."""
        speed = p[1]
        if speed == -1.0:
            return ACCEPTED
        lo, hi = ep.params.get("FW_AIRSPD_MIN"), ep.params.get("FW_AIRSPD_MAX")
        if not (math.isfinite(speed) and lo <= speed <= hi):
            return DENIED
        ep.target_speed_mps = speed
        if ep.setpoint is not None and ep.setpoint.kind == "attitude":
            ep.setpoint.speed_mps = speed
        self.command_for_mode(ep)
        return ACCEPTED

    def return_to_launch(self, ep: VehicleEndpoint, why: str) -> None:
        """Switch to AUTO.RTL (a mission's RTL item, the battery failsafe)."""
        self.set_mode(ep, FlightMode.RTL, why)

    def cmd_return_to_launch(self, ep: VehicleEndpoint, _p: list[float], _o: list[Message]) -> int:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH: AUTO.RTL (fly home, loiter)."""
        self.set_mode(ep, FlightMode.RTL, "commanded")
        return ACCEPTED

    def cmd_loiter_unlimited(self, ep: VehicleEndpoint, _p: list[float], _o: list[Message]) -> int:
        """MAV_CMD_NAV_LOITER_UNLIM: AUTO.LOITER (circle where it is)."""
        self.set_mode(ep, FlightMode.LOITER, "commanded")
        return ACCEPTED

    def cmd_mission_start(self, ep: VehicleEndpoint, p: list[float], _o: list[Message]) -> int:
        """MAV_CMD_MISSION_START: AUTO.MISSION from item param1 (0 or NaN: the current one)."""
        if not self.navigator.can_start(ep):
            return DENIED
        first = int(p[0]) if math.isfinite(p[0]) and p[0] > 0 else None
        if ep.mode is FlightMode.MISSION:
            self.navigator.start(ep, first)
        else:
            if first is not None:
                self.missions.set_current(ep, first)
            self.set_mode(ep, FlightMode.MISSION, "mission start")
        self.command_for_mode(ep)
        return ACCEPTED
