"""What supervision needs of the ground loop: the small interfaces the manager implements.

:class:`mavform.supervision.supervisor.Supervisor` publishes the fleet and carries
out operator commands through these and nothing else, so that supervision
imports nothing from :mod:`mavform.running` (the manager,
:class:`mavform.running.manager.Manager`, implements :class:`GroundLoop`; its
sessions, :class:`mavform.link.session.VehicleSession`, implement
:class:`SupervisedVehicle`; its :class:`mavform.laws.controller.FormationController`
implements :class:`SlotControl`). A test can hand the supervisor plain objects.
docs/supervision.md.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from collections.abc import Set as AbstractSet
from dataclasses import dataclass
from typing import Literal, Protocol

from mavform.laws.signals import VelocityCommand
from mavform.link.dialects import ModeRole, VehicleMode
from mavform.link.wire import LinkCounters
from mavform.scenario.loader import Scenario


class SupervisedVehicle(Protocol):
    """One vehicle's link as supervision reads it and the two things it sends on it."""

    @property
    def link_ok(self) -> bool:
        """Whether HEARTBEATs arrive within the link-loss timeout."""
        ...

    @property
    def armed(self) -> bool:
        """Whether the vehicle reports itself armed."""
        ...

    @property
    def mode(self) -> VehicleMode | None:
        """The vehicle's reported flight mode, in its dialect's names (None: unknown)."""
        ...

    @property
    def flying(self) -> bool:
        """Armed, in the dialect's control mode (OFFBOARD, GUIDED), link up."""
        ...

    @property
    def last_heartbeat_s(self) -> float | None:
        """Simulation time of the last HEARTBEAT (None: never heard)."""
        ...

    @property
    def mrac_gain_norm(self) -> float | None:
        """The vehicle's latest MRAC_DEV, or None."""
        ...

    @property
    def acks(self) -> Sequence[tuple[int, int]]:
        """(command, result) of every COMMAND_ACK received, in order."""
        ...

    @property
    def counters(self) -> LinkCounters:
        """The link's traffic and health counters."""
        ...

    def set_command(self, command: VelocityCommand | None) -> None:
        """The setpoint to stream from now on (None: stop streaming)."""
        ...

    def send_command_long(self, command: int, *params: float) -> None:
        """A fire-and-forget COMMAND_LONG (its ACK lands in :attr:`acks`)."""
        ...

    def request_mode(self, role: ModeRole) -> bool:
        """DO_SET_MODE to the dialect's mode for ``role`` (False: dialect not known yet)."""
        ...

    @property
    def released(self) -> bool:
        """Whether a GCS took the vehicle (the manager does not command it until resumed)."""
        ...

    def resume(self) -> None:
        """Command the vehicle again after a GCS took it."""
        ...


class SlotControl(Protocol):
    """The formation controller's slot and integrator controls (eq 2, eq 8)."""

    @property
    def follower_sysids(self) -> Sequence[int]:
        """Every follower, in scenario order."""
        ...

    def set_slot(self, sysid: int, forward_m: float, lateral_m: float) -> None:
        """Give follower ``sysid`` the slot (d_f, d_l); raises ControllerError when it cannot."""
        ...

    def reset_follower(self, sysid: int) -> None:
        """Zero follower ``sysid``'s PI integrators (eq 8)."""
        ...


class GroundLoop(Protocol):
    """The ground loop as supervision sees it (implemented by the manager)."""

    @property
    def scenario(self) -> Scenario:
        """The scenario being flown."""
        ...

    @property
    def sessions(self) -> Mapping[int, SupervisedVehicle]:
        """Each vehicle's link, by sysid."""
        ...

    @property
    def controller(self) -> SlotControl:
        """The formation controller's slot controls."""
        ...

    @property
    def vehicles_lost(self) -> AbstractSet[int]:
        """Vehicles whose link was lost at some point so far."""
        ...

    @property
    def active_faults(self) -> Mapping[int, AbstractSet[str]]:
        """Actuators stuck per vehicle (scheduled and operator faults)."""
        ...

    def now_s(self) -> float:
        """The loop's simulation time, s."""
        ...

    def record_event(self, event: Mapping[str, object], *, publish: bool = True) -> None:
        """Log one event in events.jsonl (and publish it on the bus unless ``publish`` is False)."""
        ...

    def send_fault(self, sysid: int, actuator: str, stuck_deg: float | None) -> None:
        """Stick ``actuator`` of vehicle ``sysid`` over MAVLink (eq 5; None: where it is)."""
        ...

    def send_fault_clear(self, sysid: int, actuator: str) -> None:
        """Release ``actuator`` of vehicle ``sysid`` over MAVLink."""
        ...


@dataclass(frozen=True)
class LoopSettings:
    """How the ground loop runs, as the ``config`` queryable reports it."""

    lockstep: bool = True
    """Clock master of the lockstep protocol (False: wall clock)."""
    tick_hz: float = 20.0
    """Manager tick and setpoint rate, Hz."""
    publish_hz: float = 10.0
    """Bus publishing rate, Hz."""
    profile: Literal["velocity", "attitude"] = "velocity"
    """Setpoint profile of every link."""
    avoidance: bool = True
    """Semi-rigid avoidance on."""
    ftc: bool = True
    """Vehicles run the MRAC (False: fixed-gain baseline)."""
