"""Value types shared by the manager's pure laws and its I/O layers.

SI units throughout, in a local north-east-down frame around the scenario's
home (docs/equations.md, "Frames and signs"): heading from north toward east, a
positive turn rate or bank turns right.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from mavlayer.records import fast_init


@fast_init
@dataclass(frozen=True)
class VehicleState:
    """What the manager knows of one vehicle at one instant (decoded telemetry)."""

    sysid: int
    """MAVLink system id of the vehicle."""
    time_s: float
    """Simulation time of the sample, seconds (from the vehicle's time_boot_ms)."""
    north_m: float
    """Position north of home, metres."""
    east_m: float
    """Position east of home, metres."""
    down_m: float
    """Position below home, metres (negative when above it)."""
    heading_rad: float
    """Course over ground psi, radians, 0 = north, pi/2 = east (eq 1)."""
    speed_mps: float
    """Forward (ground) speed v, m/s (eq 1)."""
    turn_rate_rps: float
    """Turn rate omega = psi', rad/s, positive to the right (eq 1)."""
    bank_rad: float
    """Bank angle phi, radians, positive right wing down."""


@fast_init
@dataclass(frozen=True)
class Obstacle:
    """Something to keep away from: another UAV or traffic (eq 10)."""

    ident: str
    """Stable name: ``uav-<sysid>`` or ``traffic-<icao>``."""
    kind: Literal["uav", "traffic"]
    """Whether this is one of the formation's UAVs or outside traffic."""
    north_m: float
    """Position north of home, metres."""
    east_m: float
    """Position east of home, metres."""
    north_mps: float = 0.0
    """Velocity north, m/s (for dead reckoning)."""
    east_mps: float = 0.0
    """Velocity east, m/s (for dead reckoning)."""
    time_s: float | None = None
    """Simulation time the report describes, s (None: the tick it is passed in).

    The protected law dead-reckons a report to the tick time and keeps
    dead-reckoning a track whose reports stop for a bounded time
    (:mod:`mavform.laws.traffic`); the paper's law takes positions as given.
    """


@fast_init
@dataclass(frozen=True)
class VelocityCommand:
    """The outer loop's output for one vehicle: eq 9's v_i and omega_i."""

    sysid: int
    """Vehicle the command is for."""
    speed_mps: float
    """Forward speed command v_i, m/s."""
    turn_rate_rps: float
    """Turn rate command omega_i, rad/s, positive to the right."""
