"""Flight modes in PX4's custom-mode encoding, shared by vehicle and manager.

The simulated vehicle reports ``MAV_AUTOPILOT_PX4`` so that MAVSDK and
QGroundControl decode its modes natively. PX4 packs the custom mode as
``main_mode << 16 | sub_mode << 24`` (px4_custom_mode.h).
"""

from __future__ import annotations

import enum


class FlightMode(enum.Enum):
    """The vehicle modes this project uses, valued as (main_mode, sub_mode)."""

    MANUAL = (1, 0)
    """Wings level at trim speed (a simulation has no RC sticks)."""
    OFFBOARD = (6, 0)
    """Follows velocity/yaw-rate or attitude setpoints from the manager."""
    LOITER = (4, 3)
    """AUTO.LOITER: circles where it is; the setpoint-timeout failsafe."""

    @property
    def custom_mode(self) -> int:
        """The HEARTBEAT ``custom_mode`` word for this mode."""
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> FlightMode | None:
        """Decode a HEARTBEAT ``custom_mode``; None for modes we do not model."""
        main = (custom_mode >> 16) & 0xFF
        sub = (custom_mode >> 24) & 0xFF
        return cls.from_main_sub(main, sub)

    @classmethod
    def from_main_sub(cls, main_mode: int, sub_mode: int) -> FlightMode | None:
        """Decode DO_SET_MODE's param2/param3; None for modes we do not model."""
        for mode in cls:
            m, s = mode.value
            if m == main_mode and (s == sub_mode or (s == 0 and sub_mode == 0)):
                return mode
        return None
