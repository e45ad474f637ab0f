"""The ArduPlane dialect: GUIDED, a forced bank, and the airspeed by GUIDED_CHANGE_SPEED.

ArduPlane (4.7-dev) takes external control only in GUIDED (custom mode 15).
There it accepts no velocity setpoint: SET_ATTITUDE_TARGET forces the roll
(and pitch, yaw, throttle, by the type mask) for three seconds from its
arrival, after which GUIDED falls back to loitering round its guided point;
MAV_CMD_GUIDED_CHANGE_SPEED (COMMAND_INT, param1 SPEED_TYPE_AIRSPEED,
param2 m/s, param3 the acceleration, 0 = at once) sets the airspeed,
FAILED outside AIRSPEED_MIN..MAX or outside GUIDED. docs/mavlink-profile.md.

The manager therefore flies ArduPlane with the attitude profile only: the
bank of the coordinated turn for (v_i, omega_i) (eq 1, phi = atan(v omega / g))
and the airspeed v_i. The type mask is chosen for ArduPlane's reading of it
(it inverts the mask; with the attitude bit *used* it forces roll, pitch and
yaw together): :data:`ROLL_ONLY_MASK` marks the attitude ignored and the roll
rate used, which ArduPlane takes as "force the roll, leave pitch to TECS"
(altitude hold) and throttle to its airspeed loop. The speed command goes
only when it changed by :data:`SPEED_STEP_MPS` or every :data:`SPEED_REFRESH_S`
(each is acknowledged; a telemetry radio has no room for 20 a second).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from mavform.laws.signals import VelocityCommand
from mavform.link.dialects.base import ModeRole, Outgoing, Profile, VehicleMode
from mavform.link.messages import AUTOPILOT_COMPID, quaternion_from_euler
from mavlayer.codec import MAVLinkMessage
from mavlayer.flight import coordinated_bank_rad_scalar
from mavlayer.modes import PlaneMode

ROLL_ONLY_MASK = (
    mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
    | mavlink2.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
    | mavlink2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
)
"""198: ArduPlane forces the quaternion's roll only (pitch and throttle stay with TECS)."""
SPEED_STEP_MPS = 0.05
"""A new GUIDED_CHANGE_SPEED goes when the airspeed command moved this much."""
SPEED_REFRESH_S = 1.0
"""... or this long after the last one (a lost command is repaired)."""
FORCED_ATTITUDE_TIMEOUT_S = 3.0
"""ArduPlane's forced-attitude hold after the last SET_ATTITUDE_TARGET (mode_guided.cpp)."""

_ROLES = {
    PlaneMode.GUIDED: ModeRole.CONTROL,
    PlaneMode.LOITER: ModeRole.HOLD,
    PlaneMode.CIRCLE: ModeRole.HOLD,
    PlaneMode.RTL: ModeRole.RETURN,
    PlaneMode.MANUAL: ModeRole.MANUAL,
    PlaneMode.STABILIZE: ModeRole.MANUAL,
    PlaneMode.TRAINING: ModeRole.MANUAL,
    PlaneMode.ACRO: ModeRole.MANUAL,
    PlaneMode.FBWA: ModeRole.MANUAL,
    PlaneMode.FBWB: ModeRole.MANUAL,
    PlaneMode.CRUISE: ModeRole.MANUAL,
}
_MODE_FOR_ROLE = {
    ModeRole.CONTROL: PlaneMode.GUIDED,
    ModeRole.HOLD: PlaneMode.LOITER,
    ModeRole.RETURN: PlaneMode.RTL,
    ModeRole.MANUAL: PlaneMode.FBWA,
}


def guided_change_speed(sysid: int, airspeed_mps: float) -> MAVLinkMessage:
    """MAV_CMD_GUIDED_CHANGE_SPEED as COMMAND_INT: airspeed, at once (acceleration 0)."""
    msg: MAVLinkMessage = mavlink2.MAVLink_command_int_message(
        sysid,
        AUTOPILOT_COMPID,
        mavlink2.MAV_FRAME_GLOBAL,
        mavlink2.MAV_CMD_GUIDED_CHANGE_SPEED,
        0,
        0,
        float(mavlink2.SPEED_TYPE_AIRSPEED),
        float(airspeed_mps),
        0.0,
        0.0,
        0,
        0,
        0.0,
    )
    return msg


def roll_target(t_ms: int, sysid: int, bank_rad: float) -> MAVLinkMessage:
    """SET_ATTITUDE_TARGET forcing the roll ``bank_rad`` (level pitch, yaw free; mask 198)."""
    q = quaternion_from_euler(bank_rad, 0.0, 0.0)
    msg: MAVLinkMessage = mavlink2.MAVLink_set_attitude_target_message(
        t_ms, sysid, AUTOPILOT_COMPID, ROLL_ONLY_MASK, q, 0.0, 0.0, 0.0, 0.0
    )
    return msg


@dataclass
class _PlaneWriter:
    sysid: int
    last_speed_mps: float | None = None
    last_speed_s: float = -1e9

    def frames(self, now_s: float, t_ms: int, command: VelocityCommand) -> Sequence[Outgoing]:
        bank = coordinated_bank_rad_scalar(command.speed_mps, command.turn_rate_rps)
        out: list[Outgoing] = [roll_target(t_ms, self.sysid, bank)]
        speed = command.speed_mps
        if (
            self.last_speed_mps is None
            or abs(speed - self.last_speed_mps) >= SPEED_STEP_MPS
            or now_s - self.last_speed_s >= SPEED_REFRESH_S - 1e-9
        ):
            out.append(guided_change_speed(self.sysid, speed))
            self.last_speed_mps, self.last_speed_s = speed, now_s
        return out


class ArduPlaneDialect:
    """ArduPlane (``MAV_AUTOPILOT_ARDUPILOTMEGA``): GUIDED, forced roll, GUIDED_CHANGE_SPEED."""

    name = "ardupilot"
    autopilot = mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
    control_event = "guided"
    left_control_event = "left_guided"
    control_mode = VehicleMode("GUIDED", int(PlaneMode.GUIDED), ModeRole.CONTROL)
    setpoints_first = False
    setpoint_timeout_s = FORCED_ATTITUDE_TIMEOUT_S
    hand_back_role = ModeRole.HOLD

    def mode(self, custom_mode: int) -> VehicleMode | None:
        """ArduPlane's mode number -> name and role (None: a number it does not have)."""
        plane_mode = PlaneMode.from_custom_mode(custom_mode)
        if plane_mode is None:
            return None
        return VehicleMode(plane_mode.name, int(plane_mode), _ROLES.get(plane_mode, ModeRole.OTHER))

    def set_mode_params(self, role: ModeRole) -> tuple[float, float, float]:
        """DO_SET_MODE params: custom mode enabled, the mode number (GUIDED, LOITER, RTL, FBWA)."""
        if role not in _MODE_FOR_ROLE:
            raise ValueError(f"ardupilot dialect: no mode for {role.value}")
        return (
            float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
            float(_MODE_FOR_ROLE[role]),
            0.0,
        )

    def profile(self, requested: Profile) -> Profile:
        """Always the attitude profile: ArduPlane has no velocity setpoints."""
        return "attitude"

    def setpoint_writer(self, sysid: int, profile: Profile) -> _PlaneWriter:
        """Forced roll every setpoint, GUIDED_CHANGE_SPEED when the airspeed moved."""
        return _PlaneWriter(sysid)


ARDUPLANE = ArduPlaneDialect()
"""The one ArduPlane dialect."""
