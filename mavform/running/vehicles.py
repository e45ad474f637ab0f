"""The scenario's vehicles as ``sim_vehicle`` builds them: one mapping for both runners.

:func:`vehicle_config` maps a scenario (its ``[inner_loop]``, the leader's
speed, the outer loop's bank limit) to the
:class:`sim_vehicle.dynamics.fleet.VehicleConfig` every vehicle flies with;
the in-process runner builds its :class:`~sim_vehicle.dynamics.fleet.Fleet`
from it and the MAVLink runner writes it as ``sim-vehicle --config`` text
(:func:`vehicle_config_toml`), so that a scenario means the same on both
paths. :class:`StartState` is where a (re)started vehicle begins.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mavform.scenario.loader import Scenario
from sim_vehicle.dynamics.fleet import VehicleConfig

VEHICLE_CONFIG_KEYS = (
    "trim_speed_mps",
    "inner_rate_hz",
    "max_bank_rad",
    "surface_limit_rad",
    "adaptive",
    "mrac_gamma",
)
"""The VehicleConfig fields a scenario sets ([inner_loop], the leader's speed, the bank limit)."""


def vehicle_config(scenario: Scenario) -> VehicleConfig:
    """The :class:`~sim_vehicle.dynamics.fleet.VehicleConfig` a scenario's vehicles fly with."""
    inner = scenario.inner_loop
    return VehicleConfig(
        trim_speed_mps=scenario.leader.speed_mps,
        inner_rate_hz=1.0 / inner.dt_s,
        max_bank_rad=math.radians(scenario.outer_loop.bank_limit_deg),
        surface_limit_rad=math.radians(inner.actuator_limit_deg),
        adaptive=inner.mrac,
        mrac_gamma=inner.adaptation_gain,
    )


def vehicle_config_toml(scenario: Scenario) -> str:
    """``sim-vehicle --config`` text that gives the vehicles the scenario's inner loop."""
    cfg = vehicle_config(scenario)
    lines = ["# written by mavform run from the scenario's [inner_loop]", "[vehicle]"]
    for key in VEHICLE_CONFIG_KEYS:
        value = getattr(cfg, key)
        text = ("true" if value else "false") if isinstance(value, bool) else repr(float(value))
        lines.append(f"{key} = {text}")
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class StartState:
    """Where a (re)started vehicle begins: NED position around home, heading, speed."""

    north_m: float
    east_m: float
    heading_deg: float
    speed_mps: float


def start_speed_mps(speed_mps: float) -> float:
    """A speed clamped into the airframe's start range (``sim-vehicle --speed``).

    The range is the default airframe's (:class:`VehicleConfig` speed factors
    around its trim speed); a non-finite speed starts at trim.
    """
    cfg = VehicleConfig()
    lo, hi = cfg.min_speed_factor * cfg.trim_speed_mps, cfg.max_speed_factor * cfg.trim_speed_mps
    if not math.isfinite(speed_mps):
        return cfg.trim_speed_mps
    return min(max(speed_mps, lo * 1.001), hi * 0.999)
