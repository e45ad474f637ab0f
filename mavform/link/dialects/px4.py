"""The PX4 dialect (and the simulated vehicle's default): OFFBOARD with a setpoint stream.

Modes are PX4's packed custom modes (:class:`mavlayer.modes.FlightMode`):
OFFBOARD is control, AUTO.LOITER the hold and the setpoint-timeout failsafe
(``COM_OF_LOSS_T``, 1 s by default), AUTO.RTL the return. PX4 refuses
OFFBOARD unless setpoints already flow, so they are streamed first. The
velocity profile is SET_POSITION_TARGET_LOCAL_NED (body frame, forward speed
and yaw rate, type mask 1479); the attitude profile DO_CHANGE_SPEED plus
SET_ATTITUDE_TARGET with the coordinated-turn bank (eq 1), as
:mod:`mavform.link.messages` builds them. docs/mavlink-profile.md.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from mavform.laws.signals import VelocityCommand
from mavform.link import messages
from mavform.link.dialects.base import ModeRole, Outgoing, Profile, VehicleMode
from mavlayer.modes import FlightMode

_ROLES = {
    FlightMode.OFFBOARD: ModeRole.CONTROL,
    FlightMode.LOITER: ModeRole.HOLD,
    FlightMode.MANUAL: ModeRole.MANUAL,
}

AUTO_RTL_MAIN_SUB = (4, 5)
"""PX4's AUTO.RTL (main mode AUTO, sub mode RTL)."""


@dataclass(frozen=True)
class _Px4Writer:
    sysid: int
    profile: Profile

    def frames(self, now_s: float, t_ms: int, command: VelocityCommand) -> Sequence[Outgoing]:
        if self.profile == "velocity":
            return (
                (
                    mavlink2.MAVLink_set_position_target_local_ned_message,
                    messages.velocity_setpoint_fields(t_ms, self.sysid, command),
                ),
            )
        # Speed first (DO_CHANGE_SPEED airspeed), then the attitude target.
        return messages.attitude_setpoint(t_ms, self.sysid, command)


class Px4Dialect:
    """PX4 (``MAV_AUTOPILOT_PX4``): OFFBOARD, setpoints first, velocity or attitude profile."""

    name = "px4"
    autopilot = mavlink2.MAV_AUTOPILOT_PX4
    control_event = "offboard"
    left_control_event = "left_offboard"
    control_mode = VehicleMode("OFFBOARD", FlightMode.OFFBOARD.custom_mode, ModeRole.CONTROL)
    setpoints_first = True
    setpoint_timeout_s = 1.0
    hand_back_role = ModeRole.HOLD

    def mode(self, custom_mode: int) -> VehicleMode | None:
        """PX4's packed custom mode -> the modes the project models (None: another)."""
        flight_mode = FlightMode.from_custom_mode(custom_mode)
        if flight_mode is None:
            return None
        return VehicleMode(flight_mode.name, flight_mode.custom_mode, _ROLES[flight_mode])

    def set_mode_params(self, role: ModeRole) -> tuple[float, float, float]:
        """DO_SET_MODE params: OFFBOARD, AUTO.LOITER, AUTO.RTL or MANUAL."""
        if role is ModeRole.RETURN:
            main, sub = AUTO_RTL_MAIN_SUB
            return float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub)
        by_role = {
            ModeRole.CONTROL: FlightMode.OFFBOARD,
            ModeRole.HOLD: FlightMode.LOITER,
            ModeRole.MANUAL: FlightMode.MANUAL,
        }
        if role not in by_role:
            raise ValueError(f"px4 dialect: no mode for {role.value}")
        return messages.set_mode_params(by_role[role])

    def profile(self, requested: Profile) -> Profile:
        """PX4 takes both profiles (the simulated vehicle flies the velocity one natively)."""
        return requested

    def setpoint_writer(self, sysid: int, profile: Profile) -> _Px4Writer:
        """Velocity: one SET_POSITION_TARGET_LOCAL_NED; attitude: DO_CHANGE_SPEED + target."""
        return _Px4Writer(sysid, profile)


PX4 = Px4Dialect()
"""The one PX4 dialect."""
