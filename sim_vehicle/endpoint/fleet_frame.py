"""One inner step's fleet state, read once for every hosted vehicle's telemetry.

The batched :class:`~sim_vehicle.dynamics.fleet.Fleet` keeps its state as
(n,) arrays. Reading vehicle i's value as ``float(fleet.north_m[i])`` costs
a property, a read-only view and a numpy scalar per field and vehicle, and
some properties compute the whole fleet's array on each read (the body yaw
rate, the MRAC norms), which made a step's telemetry grow as n^2.
:class:`FleetFrame` reads each array once per emission (``tolist``: the
same float64 values as Python floats) and hands out per-vehicle values by
index. Each group of arrays is read on first use, so a step at which no
stream is due reads nothing.

A frame is valid only while the fleet does not change: the host opens one
after the fleet's step and drops it once that step's telemetry is queued
(:meth:`sim_vehicle.endpoint.streams.Streams.emit_all`). Pure.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sim_vehicle.endpoint.ports import FleetLike


class FleetFrame:
    """Per-vehicle lists of one instant's fleet state (each group read once, lazily)."""

    __slots__ = ("_actuator", "_faulted", "_fleet", "_kinematic", "_mrac", "_nonlinear")

    def __init__(self, fleet: FleetLike) -> None:
        self._fleet = fleet
        self._kinematic: tuple[list[float], ...] | None = None
        self._actuator: list[list[float]] | None = None
        self._faulted: list[bool] | None = None
        self._mrac: tuple[list[float], list[float]] | None = None
        self._nonlinear: tuple[list[Any], ...] | None = None

    def kinematic(self) -> tuple[list[float], ...]:
        """(north, east, down, heading, airspeed, bank, pitch, p, q, r, turn rate) lists.

        r is the body yaw rate (:attr:`Fleet.yaw_rate_rps`, eq 1's psi' cos(phi) plus
        the perturbation), computed once for the fleet.
        """
        if self._kinematic is None:
            f = self._fleet
            self._kinematic = (
                f.north_m.tolist(),
                f.east_m.tolist(),
                f.down_m.tolist(),
                f.heading_rad.tolist(),
                f.airspeed_mps.tolist(),
                f.bank_rad.tolist(),
                f.pitch_rad.tolist(),
                f.roll_rate_rps.tolist(),
                f.pitch_rate_rps.tolist(),
                f.yaw_rate_rps.tolist(),
                f.turn_rate_rps.tolist(),
            )
        return self._kinematic

    def nonlinear(self) -> tuple[list[Any], ...]:
        """(climb, velocity north, velocity east, body yaw, throttle) lists (JSBSim vehicles)."""
        if self._nonlinear is None:
            f = self._fleet
            self._nonlinear = (
                f.climb_mps.tolist(),
                f.velocity_north_mps.tolist(),
                f.velocity_east_mps.tolist(),
                f.yaw_rad.tolist(),
                f.throttle_norm.tolist(),
            )
        return self._nonlinear

    def actuator_rad(self, i: int) -> list[float]:
        """Vehicle i's actual inputs (e, T, a, r), rad (eq 5: after limits and faults)."""
        if self._actuator is None:
            self._actuator = self._fleet.actuator_rad.tolist()
        return self._actuator[i]

    def faulted(self, i: int) -> bool:
        """True where any of vehicle i's actuators is stuck."""
        if self._faulted is None:
            any_stuck = np.any(self._fleet.fault_mask, axis=1)
            self._faulted = [bool(x) for x in any_stuck]
        return self._faulted[i]

    def mrac_norms(self, i: int) -> tuple[float, float]:
        """Vehicle i's (|Theta_hat - Theta0|_F, |x - xm|): the MRAC status pair's values."""
        if self._mrac is None:
            f = self._fleet
            self._mrac = (f.mrac_gain_norm.tolist(), f.mrac_error_norm.tolist())
        gains, errors = self._mrac
        return gains[i], errors[i]
