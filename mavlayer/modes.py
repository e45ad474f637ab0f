"""Flight modes of the two autopilot dialects, shared by vehicle and manager.

:class:`FlightMode` is PX4's custom-mode encoding: the simulated vehicle in
its default dialect reports ``MAV_AUTOPILOT_PX4`` so that MAVSDK and
QGroundControl decode its modes natively; PX4 packs the custom mode as
``main_mode << 16 | sub_mode << 24`` (px4_custom_mode.h). :class:`PlaneMode`
is ArduPlane's mode numbers (``MAV_AUTOPILOT_ARDUPILOTMEGA``), used by the
ArduPlane dialect on both sides (docs/mavlink-profile.md).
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


class PlaneMode(enum.IntEnum):
    """ArduPlane's flight modes, valued as its HEARTBEAT ``custom_mode`` (ArduPlane/mode.h).

    ArduPlane reports ``MAV_AUTOPILOT_ARDUPILOTMEGA`` and puts the mode number
    itself in ``custom_mode`` (no packing); MAV_CMD_DO_SET_MODE takes it as
    param2 with ``MAV_MODE_FLAG_CUSTOM_MODE_ENABLED`` in param1.
    """

    MANUAL = 0
    CIRCLE = 1
    STABILIZE = 2
    TRAINING = 3
    ACRO = 4
    FBWA = 5
    """FLY_BY_WIRE_A: wings level with centred sticks."""
    FBWB = 6
    CRUISE = 7
    AUTOTUNE = 8
    AUTO = 10
    RTL = 11
    """Return to launch, then loiter over home (a failsafe target)."""
    LOITER = 12
    """Circle WP_LOITER_RAD around where it is (a failsafe and hold target)."""
    TAKEOFF = 13
    AVOID_ADSB = 14
    GUIDED = 15
    """The only mode that takes external control (SET_ATTITUDE_TARGET, GUIDED_CHANGE_*)."""
    INITIALISING = 16
    QSTABILIZE = 17
    QHOVER = 18
    QLOITER = 19
    QLAND = 20
    QRTL = 21
    QAUTOTUNE = 22
    QACRO = 23
    THERMAL = 24
    LOITER_ALT_QLAND = 25
    AUTOLAND = 26

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> PlaneMode | None:
        """Decode a HEARTBEAT ``custom_mode``; None for a number ArduPlane does not have."""
        try:
            return cls(int(custom_mode))
        except ValueError:
            return None
