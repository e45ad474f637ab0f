"""What the endpoint's services need from the fleet and from the host: small Protocols.

:class:`FleetLike` is the part of :class:`sim_vehicle.dynamics.fleet.Fleet`
the endpoint reads and commands (docs/architecture.md); its arrays are
read-only properties, as the Fleet's are. :class:`HostView` and
:class:`SteppedHost` are what a microservice module (offboard, streams,
lockstep, ...) sees of :class:`sim_vehicle.endpoint.host.VehicleHost`, so
that those modules never import the host that composes them. The handler
signatures and the typed MAV_RESULT values the services share are here too.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink2

from mavlayer.udp import Address
from sim_vehicle.endpoint.vehicle_endpoint import Message, VehicleEndpoint


class FleetLike(Protocol):
    """What the endpoint uses of :class:`sim_vehicle.dynamics.fleet.Fleet`.

    31 members because it mirrors the Fleet's read-only views one for one:
    the telemetry reads each of them; the six methods are the commands and
    ``airframe_of`` says which views a vehicle's telemetry is built from.
    """

    @property
    def n(self) -> int:
        """Number of vehicles."""
        ...

    @property
    def dt_s(self) -> float:
        """Inner step, s."""
        ...

    @property
    def north_m(self) -> NDArray[np.float64]:
        """(n,) north of home, m."""
        ...

    @property
    def east_m(self) -> NDArray[np.float64]:
        """(n,) east of home, m."""
        ...

    @property
    def down_m(self) -> NDArray[np.float64]:
        """(n,) below home, m."""
        ...

    @property
    def heading_rad(self) -> NDArray[np.float64]:
        """(n,) heading, rad."""
        ...

    @property
    def airspeed_mps(self) -> NDArray[np.float64]:
        """(n,) airspeed, m/s."""
        ...

    @property
    def bank_rad(self) -> NDArray[np.float64]:
        """(n,) bank, rad."""
        ...

    @property
    def pitch_rad(self) -> NDArray[np.float64]:
        """(n,) pitch, rad."""
        ...

    @property
    def roll_rate_rps(self) -> NDArray[np.float64]:
        """(n,) body roll rate, rad/s."""
        ...

    @property
    def pitch_rate_rps(self) -> NDArray[np.float64]:
        """(n,) body pitch rate, rad/s."""
        ...

    @property
    def yaw_rate_rps(self) -> NDArray[np.float64]:
        """(n,) body yaw rate, rad/s."""
        ...

    @property
    def turn_rate_rps(self) -> NDArray[np.float64]:
        """(n,) turn rate (eq 1), rad/s."""
        ...

    @property
    def actuator_rad(self) -> NDArray[np.float64]:
        """(n, 4) actual inputs after limits and faults (eq 5): e, T, a, r."""
        ...

    @property
    def fault_mask(self) -> NDArray[np.bool_]:
        """(n, 4) True where an actuator is stuck."""
        ...

    @property
    def departed(self) -> NDArray[np.bool_]:
        """(n,) True once a vehicle left the linear model's envelope (latched)."""
        ...

    @property
    def crashed(self) -> NDArray[np.bool_]:
        """(n,) True once a vehicle reached the ground (latched; never on the linear airframe)."""
        ...

    @property
    def yaw_rad(self) -> NDArray[np.float64]:
        """(n,) body yaw, rad (the course on the linear airframe)."""
        ...

    @property
    def velocity_north_mps(self) -> NDArray[np.float64]:
        """(n,) ground velocity north, m/s."""
        ...

    @property
    def velocity_east_mps(self) -> NDArray[np.float64]:
        """(n,) ground velocity east, m/s."""
        ...

    @property
    def climb_mps(self) -> NDArray[np.float64]:
        """(n,) rate of climb, m/s."""
        ...

    @property
    def throttle_norm(self) -> NDArray[np.float64]:
        """(n,) throttle 0..1."""
        ...

    @property
    def mrac_gain_norm(self) -> NDArray[np.float64]:
        """(n,) |Theta_hat - Theta0|_F."""
        ...

    def airframe_of(self, i: int) -> str:
        """Vehicle i's airframe: "linear" (the paper's model) or "jsbsim:MODEL"."""
        ...

    @property
    def mrac_error_norm(self) -> NDArray[np.float64]:
        """(n,) |x - xm| (eq 14)."""
        ...

    def command_velocity(self, i: int, speed_mps: float, turn_rate_rps: float) -> None:
        """Fly vehicle i at ``speed_mps`` turning at ``turn_rate_rps``."""
        ...

    def command_attitude(self, i: int, bank_rad: float, speed_mps: float) -> None:
        """Hold bank ``bank_rad`` at ``speed_mps``."""
        ...

    def step(self) -> None:
        """Advance every vehicle one inner step."""
        ...

    def inject_fault(self, i: int, actuator: int, stuck_rad: float | None) -> None:
        """Stick an actuator (eq 5); None = where it is now. ValueError if refused."""
        ...

    def clear_fault(self, i: int, actuator: int) -> None:
        """Free an actuator."""
        ...

    def set_adaptive(self, i: int, on: bool) -> None:
        """MRAC on (adaptive) or off (fixed gains), restarting from the nominal gains."""
        ...


class HostView(Protocol):
    """What a microservice reads of the host: the fleet and the simulation time."""

    @property
    def fleet(self) -> FleetLike:
        """The simulated vehicles."""
        ...

    @property
    def time_ms(self) -> int:
        """Simulation time, whole milliseconds."""
        ...

    @property
    def dt_ms(self) -> int:
        """The fleet's inner step, whole milliseconds."""
        ...


class SteppedHost(HostView, Protocol):
    """What the lockstep service drives: the host's clock and its stepping."""

    started: bool
    """True once the physics has advanced or a lockstep request was accepted."""

    def step_to_ms(self, t_ms: int) -> int:
        """Step the physics up to ``t_ms``; returns the inner steps taken."""
        ...

    def adopt_start_ms(self, t_ms: int) -> None:
        """Start the clock at ``t_ms`` without computing physics."""
        ...


NEVER_MS = 2**62
"""Later than any simulation time, in ms: nothing scheduled (`next_check_ms`)."""


class FlightControl(Protocol):
    """The dialect's flight-control service: PX4's Offboard, or ArduPlane's Guided.

    What the host, the dispatcher and the parameter protocol call on it; the
    command handlers are named in the dialect's command table.
    """

    def on_position_target(self, ep: VehicleEndpoint, msg: Message, addr: Address) -> None:
        """SET_POSITION_TARGET_LOCAL_NED."""
        ...

    def on_attitude_target(self, ep: VehicleEndpoint, msg: Message, addr: Address) -> None:
        """SET_ATTITUDE_TARGET."""
        ...

    def on_gcs_heartbeat(self, ep: VehicleEndpoint, msg: Message) -> None:
        """A HEARTBEAT from a GCS (the GCS failsafe's input)."""
        ...

    def check_setpoint_timeout(self, ep: VehicleEndpoint, now_ms: int) -> None:
        """Every inner step: setpoint timeouts, failsafes, navigation."""
        ...

    def next_check_ms(self, ep: VehicleEndpoint, now_ms: int) -> int:
        """After :meth:`check_setpoint_timeout` at ``now_ms``: the earliest step at which
        it can act again for ``ep`` (a lower bound; ``now_ms`` itself: every step)."""
        ...

    def command_for_mode(self, ep: VehicleEndpoint) -> None:
        """Give the fleet the command of the vehicle's mode, setpoint and limits."""
        ...


# --- handler signatures and command results ----------------------------------------------

MessageHandler = Callable[[VehicleEndpoint, Message, Address], None]
"""A message handler: the vehicle's endpoint, the message, the sender's address."""

CommandHandler = Callable[[VehicleEndpoint, list[float], list[Message]], int]
"""A command handler: the endpoint, param1..param7 (COMMAND_INT's x, y, z as floats) and a
list for follow-up messages (sent after the COMMAND_ACK); returns the MAV_RESULT."""

ACCEPTED: int = mavlink2.MAV_RESULT_ACCEPTED
"""MAV_RESULT_ACCEPTED."""
DENIED: int = mavlink2.MAV_RESULT_DENIED
"""MAV_RESULT_DENIED: understood, refused (bad values, wrong state)."""
UNSUPPORTED: int = mavlink2.MAV_RESULT_UNSUPPORTED
"""MAV_RESULT_UNSUPPORTED: a command (or variant) we do not implement."""
