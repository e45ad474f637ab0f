"""What an autopilot dialect tells the manager's link (pure): modes, control, setpoints.

Real autopilots differ in how an outside controller flies them
(docs/mavlink-profile.md, "Autopilot dialects"): PX4 takes OFFBOARD with a
setpoint stream that must flow before the mode is asked for; ArduPlane takes
external control only in GUIDED, forces a bank through SET_ATTITUDE_TARGET
for three seconds at a time and changes its airspeed through
MAV_CMD_GUIDED_CHANGE_SPEED. A :class:`Dialect` answers, for one autopilot
family: the name and role of each mode it reports, the MAV_CMD_DO_SET_MODE
parameters of the modes the manager asks for, whether setpoints must flow
before the control mode, the vehicle's setpoint timeout (the manager refreshes
well inside it), the setpoint profile it accepts and the frames of one
setpoint (:class:`SetpointWriter`), and the mode the vehicle is handed back
in at the end of a run. Pure: no sockets, no clock; times are handed in.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol

from mavform.laws.signals import VelocityCommand
from mavlayer.codec import MAVLinkMessage

Profile = Literal["velocity", "attitude"]
"""Setpoint profile: velocity + yaw rate, or bank (attitude) + airspeed."""

Outgoing = MAVLinkMessage | tuple[type[Any], tuple[Any, ...]]
"""One frame to send: a pymavlink message, or (message class, field values) for the fast path."""


class ModeRole(enum.Enum):
    """What a vehicle's mode means to the manager, whatever the autopilot calls it."""

    CONTROL = "control"
    """The manager flies it (PX4 OFFBOARD, ArduPlane GUIDED)."""
    HOLD = "hold"
    """The autopilot circles where it is (PX4 AUTO.LOITER, ArduPlane LOITER or CIRCLE)."""
    RETURN = "return"
    """The autopilot flies home (PX4 AUTO.RTL, ArduPlane RTL)."""
    MANUAL = "manual"
    """A pilot (or nobody) has the sticks (PX4 MANUAL, ArduPlane MANUAL, FBWA, ...)."""
    OTHER = "other"
    """Anything else (missions, take-off, initialising)."""


@dataclass(frozen=True)
class VehicleMode:
    """One mode as a vehicle reported it in its HEARTBEAT."""

    name: str
    """The autopilot's own name for it (``OFFBOARD``, ``GUIDED``, ``LOITER``, ...)."""
    custom_mode: int
    """The HEARTBEAT ``custom_mode`` word."""
    role: ModeRole
    """What it means to the manager."""


FAILSAFE_ROLES = frozenset((ModeRole.HOLD, ModeRole.RETURN))
"""Modes an autopilot's own failsafe switches to (a vehicle leaving CONTROL for one of these)."""


class SetpointWriter(Protocol):
    """The frames of one vehicle's setpoints (may keep state: what it last sent, when)."""

    def frames(self, now_s: float, t_ms: int, command: VelocityCommand) -> Sequence[Outgoing]:
        """The frames that carry ``command`` at ``now_s`` (``t_ms``: its time_boot_ms field)."""
        ...


class Dialect(Protocol):
    """How the manager flies one autopilot family (one instance serves every vehicle)."""

    @property
    def name(self) -> str:
        """``px4`` or ``ardupilot`` (the scenario and command-line spelling)."""
        ...

    @property
    def autopilot(self) -> int:
        """The HEARTBEAT ``autopilot`` value that selects it (MAV_AUTOPILOT_*)."""
        ...

    @property
    def control_event(self) -> str:
        """Event name when the vehicle accepts the control mode (``offboard``, ``guided``)."""
        ...

    @property
    def left_control_event(self) -> str:
        """Event name when it leaves the control mode (``left_offboard``, ``left_guided``)."""
        ...

    @property
    def control_mode(self) -> VehicleMode:
        """The mode the manager flies the vehicle in (OFFBOARD, GUIDED)."""
        ...

    @property
    def setpoints_first(self) -> bool:
        """Whether setpoints must already flow when the control mode is asked for."""
        ...

    @property
    def setpoint_timeout_s(self) -> float:
        """The vehicle drops a setpoint older than this (its own clock, default settings)."""
        ...

    @property
    def hand_back_role(self) -> ModeRole:
        """The mode the vehicle is left in at the end of a run that does not stop it."""
        ...

    def mode(self, custom_mode: int) -> VehicleMode | None:
        """Decode a HEARTBEAT ``custom_mode``; None for a mode the dialect does not name."""
        ...

    def set_mode_params(self, role: ModeRole) -> tuple[float, float, float]:
        """MAV_CMD_DO_SET_MODE params 1-3 of the dialect's mode for ``role``."""
        ...

    def profile(self, requested: Profile) -> Profile:
        """The profile used when ``requested`` is asked for (one the autopilot accepts)."""
        ...

    def setpoint_writer(self, sysid: int, profile: Profile) -> SetpointWriter:
        """A writer of vehicle ``sysid``'s setpoints in ``profile``."""
        ...
