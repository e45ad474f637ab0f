"""``MixedFleet``: vehicles on different airframes behind one Fleet API (per-vehicle airframes).

A scenario may give each vehicle its own airframe (``linear`` for some,
``jsbsim:MODEL`` for others). Each group of vehicles that share an airframe
is one batched fleet (:class:`~sim_vehicle.dynamics.fleet.Fleet` or
:class:`~sim_vehicle.dynamics.jsbsim_fleet.JsbsimFleet`); this class keeps the
vehicles in the caller's order, forwards commands to the vehicle's group and
gathers the read-only arrays back in order. All groups share one
``VehicleConfig`` (one inner rate, one trim speed), so they step together.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sim_vehicle.dynamics.fleet import Fleet, MracStatus, VehicleConfig

_ARRAYS = (
    "north_m",
    "east_m",
    "down_m",
    "heading_rad",
    "airspeed_mps",
    "bank_rad",
    "pitch_rad",
    "roll_rate_rps",
    "pitch_rate_rps",
    "yaw_rate_rps",
    "turn_rate_rps",
    "state",
    "reference",
    "actuator_rad",
    "command_rad",
    "fault_mask",
    "adaptive",
    "departed",
    "crashed",
    "yaw_rad",
    "velocity_north_mps",
    "velocity_east_mps",
    "climb_mps",
    "throttle_norm",
    "mrac_gain_norm",
    "mrac_error_norm",
)
"""Per-vehicle arrays gathered from the groups (first axis = vehicle)."""


class MixedFleet:
    """Groups of single-airframe fleets as one fleet (module docstring). Not thread-safe."""

    def __init__(
        self, config: VehicleConfig, groups: Sequence[tuple[Fleet, Sequence[int]]]
    ) -> None:
        """``groups``: (fleet, the caller's indices of its vehicles, in the fleet's order)."""
        index: dict[int, tuple[Fleet, int]] = {}
        for fleet, members in groups:
            if len(members) != fleet.n:
                raise ValueError("each group needs one index per vehicle of its fleet")
            for local, i in enumerate(members):
                if i in index:
                    raise ValueError(f"vehicle {i} is in two groups")
                index[i] = (fleet, local)
        n = len(index)
        if sorted(index) != list(range(n)):
            raise ValueError("the groups' indices must be 0..n-1, each once")
        dts = {fleet.dt_s for fleet, _ in groups}
        if len(dts) != 1:
            raise ValueError(f"groups step at different rates: {sorted(dts)}")
        self.config = config
        self.n = n
        self.dt_s = dts.pop()
        self.groups = [(fleet, list(members)) for fleet, members in groups]
        self._where = [index[i] for i in range(n)]
        # order[k] = position in the concatenation of the groups of vehicle k.
        concat = [i for _, members in self.groups for i in members]
        self._order = np.argsort(np.array(concat))

    def _to(self, i: int) -> tuple[Fleet, int]:
        if isinstance(i, bool) or not isinstance(i, int | np.integer) or not 0 <= i < self.n:
            raise IndexError(f"vehicle index {i!r} out of range 0..{self.n - 1}")
        return self._where[int(i)]

    def _gather(self, name: str) -> NDArray[Any]:
        parts = [np.asarray(getattr(fleet, name)) for fleet, _ in self.groups]
        out = np.concatenate(parts, axis=0)[self._order]
        out.setflags(write=False)
        return out

    def __getattr__(self, name: str) -> Any:
        if name in _ARRAYS:
            return self._gather(name)
        raise AttributeError(name)

    # -- commands and stepping, forwarded ---------------------------------------------------------

    def _forward(self, i: int, method: str, *args: Any) -> Any:
        fleet, local = self._to(i)
        fn: Callable[..., Any] = getattr(fleet, method)
        return fn(local, *args)

    def command_velocity(self, i: int, speed_mps: float, turn_rate_rps: float) -> None:
        """See :meth:`Fleet.command_velocity`."""
        self._forward(i, "command_velocity", speed_mps, turn_rate_rps)

    def command_attitude(self, i: int, bank_rad: float, speed_mps: float) -> None:
        """See :meth:`Fleet.command_attitude`."""
        self._forward(i, "command_attitude", bank_rad, speed_mps)

    def command_altitude(self, i: int, down_m: float) -> None:
        """See :meth:`Fleet.command_altitude` (a no-op on the linear airframe)."""
        self._forward(i, "command_altitude", down_m)

    def command_velocity_all(
        self, speed_mps: NDArray[np.float64], turn_rate_rps: NDArray[np.float64]
    ) -> None:
        """See :meth:`Fleet.command_velocity_all`."""
        speed = np.asarray(speed_mps, dtype=float)
        omega = np.asarray(turn_rate_rps, dtype=float)
        if speed.shape != (self.n,) or omega.shape != (self.n,):
            raise ValueError(f"need ({self.n},) arrays, got {speed.shape} and {omega.shape}")
        for fleet, members in self.groups:
            fleet.command_velocity_all(speed[members], omega[members])

    def inject_fault(self, i: int, actuator: int, stuck_rad: float | None = None) -> None:
        """See :meth:`Fleet.inject_fault`."""
        self._forward(i, "inject_fault", actuator, stuck_rad)

    def clear_fault(self, i: int, actuator: int) -> None:
        """See :meth:`Fleet.clear_fault`."""
        self._forward(i, "clear_fault", actuator)

    def set_adaptive(self, i: int, on: bool) -> None:
        """See :meth:`Fleet.set_adaptive`."""
        self._forward(i, "set_adaptive", on)

    def mrac_status(self, i: int) -> MracStatus:
        """See :meth:`Fleet.mrac_status`."""
        status: MracStatus = self._forward(i, "mrac_status")
        return status

    def airframe_of(self, i: int) -> str:
        """The airframe name of vehicle ``i``."""
        fleet, _ = self._to(i)
        return fleet.airframe

    def fleet_of(self, i: int) -> tuple[Fleet, int]:
        """The single-airframe fleet that flies vehicle ``i``, and its index there."""
        return self._to(i)

    @property
    def speed_range_mps(self) -> tuple[float, float]:
        """(lowest, highest) speed every group can be commanded (the ranges' intersection)."""
        ranges = [fleet.speed_range_mps for fleet, _ in self.groups]
        return (max(lo for lo, _ in ranges), min(hi for _, hi in ranges))

    def step(self) -> None:
        """Advance every group by ``dt_s``."""
        for fleet, _ in self.groups:
            fleet.step()

    @property
    def time_s(self) -> float:
        """Simulation time, seconds."""
        return self.groups[0][0].time_s

    @property
    def steps(self) -> int:
        """Number of inner steps taken."""
        return self.groups[0][0].steps

    @property
    def airframe(self) -> str:
        """ "mixed" (see :meth:`airframe_of`)."""
        return "mixed"
