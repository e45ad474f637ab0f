"""The bring-up state machine of one vehicle (pure): ARM, then the control mode, with ACKs.

A link that comes up (or back) walks ``WAITING -> ARMING -> OFFBOARD -> FLYING``:
COMPONENT_ARM_DISARM, then DO_SET_MODE to the dialect's control mode
(:meth:`BringUp.configure`; PX4's OFFBOARD until told, ArduPlane's GUIDED),
each sent once setpoints are flowing when the dialect wants them first (PX4
does, before OFFBOARD; ArduPlane does not), answered by COMMAND_ACK, resent
every ``retry_s`` of simulation time and given up after ``max_attempts`` (the
sequence restarts at the next step). A vehicle that leaves OFFBOARD or
disarms while flying (its setpoint-timeout failsafe, an operator's mode
change) is walked back. docs/mavlink-profile.md.

This module decides; :class:`mavform.link.session.VehicleSession` sends what it
decides and counts the outcomes. Times are simulation seconds handed in.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from mavform.link.messages import set_mode_params
from mavlayer.modes import FlightMode

PX4_OFFBOARD_PARAMS = set_mode_params(FlightMode.OFFBOARD)
"""DO_SET_MODE params of PX4's OFFBOARD (the control mode until :meth:`BringUp.configure`)."""


class Phase(enum.Enum):
    """Where a link's bring-up sequence stands."""

    WAITING = "waiting"
    """No heartbeat seen yet (or the link is lost)."""
    ARMING = "arming"
    OFFBOARD = "offboard"
    """Asking for OFFBOARD."""
    FLYING = "flying"
    """Armed, in OFFBOARD, setpoints flowing."""


class AckOutcome(enum.Enum):
    """What a COMMAND_ACK of the pending bring-up command did."""

    ARMED = "armed"
    """ARM accepted: now asking for OFFBOARD."""
    OFFBOARD = "offboard"
    """OFFBOARD accepted: flying."""
    ACCEPTED = "accepted"
    """Another pending command accepted."""
    REFUSED = "refused"
    """Refused (any final result but ACCEPTED)."""
    IN_PROGRESS = "in_progress"
    """MAV_RESULT_IN_PROGRESS: the command is no longer pending, nothing else changes."""


@dataclass
class PendingCommand:
    """A bring-up command sent and not yet answered."""

    command: int
    params: tuple[float, ...]
    sent_s: float
    """Simulation time of the last attempt."""
    attempts: int


@dataclass(frozen=True)
class CommandStep:
    """What :meth:`BringUp.next_step` asks the session to do now."""

    give_up: bool
    """True: ``command`` got no ACK after every attempt (count it, report it, send nothing)."""
    command: int
    params: tuple[float, ...] = ()
    """COMMAND_LONG params to send (when not ``give_up``)."""


class BringUp:
    """ARM then OFFBOARD with COMMAND_ACK checks and bounded retries (simulation time)."""

    def __init__(self, retry_s: float, max_attempts: int) -> None:
        self.retry_s = retry_s
        self.max_attempts = max_attempts
        self.phase = Phase.WAITING
        self.pending: PendingCommand | None = None
        self.control_params: tuple[float, float, float] = PX4_OFFBOARD_PARAMS
        """DO_SET_MODE params of the dialect's control mode (OFFBOARD, GUIDED)."""
        self.setpoints_first = True
        """Whether setpoints must flow before the control mode is asked (PX4)."""

    def configure(self, control_params: tuple[float, float, float], setpoints_first: bool) -> None:
        """The dialect's control mode and whether it wants setpoints first."""
        self.control_params = control_params
        self.setpoints_first = setpoints_first

    def lost(self) -> None:
        """The link was lost: start again from WAITING, forget the pending command."""
        self.phase = Phase.WAITING
        self.pending = None

    def begin(self, armed: bool) -> None:
        """The link is up and the vehicle should fly: leave WAITING (to OFFBOARD if armed)."""
        if self.phase is Phase.WAITING:
            self.phase = Phase.OFFBOARD if armed else Phase.ARMING

    def on_heartbeat(self, armed: bool, offboard: bool) -> bool:
        """The vehicle reported (armed, in OFFBOARD); True if that takes it out of FLYING.

        Then the sequence steps back (to ARMING when disarmed, else OFFBOARD).
        """
        if self.phase is Phase.FLYING and not (armed and offboard):
            self.phase = Phase.ARMING if not armed else Phase.OFFBOARD
            self.pending = None
            return True
        return False

    def on_ack(self, command: int, result: int) -> AckOutcome | None:
        """A COMMAND_ACK; None unless it answers the pending command."""
        pending = self.pending
        if pending is None or command != pending.command:
            return None
        self.pending = None
        if result == mavlink2.MAV_RESULT_ACCEPTED:
            if pending.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
                self.phase = Phase.OFFBOARD
                return AckOutcome.ARMED
            if pending.command == mavlink2.MAV_CMD_DO_SET_MODE:
                self.phase = Phase.FLYING
                return AckOutcome.OFFBOARD
            return AckOutcome.ACCEPTED
        if result != mavlink2.MAV_RESULT_IN_PROGRESS:
            return AckOutcome.REFUSED
        return AckOutcome.IN_PROGRESS

    def next_step(self, now_s: float, streaming: bool) -> CommandStep | None:
        """The command to send (or give up on) at ``now_s``; None: nothing to do yet.

        A pending command is resent every ``retry_s`` until ``max_attempts``;
        with none pending and setpoints ``streaming`` (or a dialect that does not
        want them first), the phase's command starts.
        """
        pending = self.pending
        if pending is not None:
            if now_s - pending.sent_s < self.retry_s - 1e-9:
                return None
            if pending.attempts >= self.max_attempts:
                self.pending = None
                return CommandStep(True, pending.command)
            pending.attempts += 1
            pending.sent_s = now_s
            return CommandStep(False, pending.command, pending.params)
        if not streaming and self.setpoints_first:
            return None
        if self.phase is Phase.ARMING:
            return self._start(now_s, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))
        if self.phase is Phase.OFFBOARD:
            return self._start(now_s, mavlink2.MAV_CMD_DO_SET_MODE, self.control_params)
        return None

    def _start(self, now_s: float, command: int, params: tuple[float, ...]) -> CommandStep:
        self.pending = PendingCommand(command, params, now_s, 1)
        return CommandStep(False, command, params)
