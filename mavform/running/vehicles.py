"""The scenario's vehicles as ``sim_vehicle`` builds them: one mapping for both runners.

:func:`vehicle_config` maps a scenario (its ``[inner_loop]``, the leader's
speed, the outer loop's bank limit) to the
:class:`sim_vehicle.dynamics.fleet.VehicleConfig` every vehicle flies with;
the in-process runner builds its :class:`~sim_vehicle.dynamics.fleet.Fleet`
from it and the MAVLink runner writes it as ``sim-vehicle --config`` text
(:func:`vehicle_config_toml`), so that a scenario means the same on both
paths. The airframes (``scenario.airframe`` and per vehicle), ``[jsbsim]`` and
``[weather]`` travel the same way: :func:`fleet_settings` gives the JSBSim
options and the seeded weather for the in-process runner, and
:func:`vehicle_config_toml` writes them as the file's ``[jsbsim]`` and
``[weather]`` tables (only when a vehicle flies JSBSim; the weather's seed is
the scenario's). :func:`check_airframes` looks every airframe up before
anything starts. :class:`StartState` is where a (re)started vehicle begins.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from mavform.running.errors import RunError
from mavform.scenario.loader import LINEAR_AIRFRAME, Scenario
from sim_vehicle.dynamics.airframe import AirframeError, check_airframe
from sim_vehicle.dynamics.fleet import VehicleConfig
from sim_vehicle.dynamics.weather import Weather

if TYPE_CHECKING:  # importing it loads jsbsim: only when a vehicle flies it
    from sim_vehicle.dynamics.jsbsim_fleet import JsbsimOptions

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


def uses_jsbsim(scenario: Scenario) -> bool:
    """Whether any vehicle of the scenario flies a JSBSim airframe."""
    return any(name != LINEAR_AIRFRAME for name in scenario.airframes)


def check_airframes(scenario: Scenario) -> None:
    """Every vehicle's airframe exists, and wind is only asked of JSBSim airframes (RunError)."""
    for sysid, name in zip(scenario.sysids, scenario.airframes, strict=True):
        try:
            check_airframe(name)
        except AirframeError as exc:
            raise RunError(f"vehicle {sysid}: {exc}") from exc
    if not uses_jsbsim(scenario) and not scenario.weather.calm:
        raise RunError("weather: wind and turbulence need a JSBSim airframe, not 'linear'")


def fleet_settings(scenario: Scenario) -> tuple[JsbsimOptions | None, Weather | None]:
    """The JSBSim options and the weather (seeded from the scenario's seed) of its vehicles.

    Both None when no vehicle flies JSBSim (the linear airframe has neither).
    """
    if not uses_jsbsim(scenario):
        return None, None
    from sim_vehicle.dynamics.jsbsim_fleet import JsbsimOptions

    try:
        options = JsbsimOptions(**dict(scenario.jsbsim.items()))  # type: ignore[arg-type]
    except ValueError as exc:
        raise RunError(f"jsbsim: {exc}") from exc
    w = scenario.weather
    weather = Weather(
        wind_north_mps=w.wind_north_mps,
        wind_east_mps=w.wind_east_mps,
        wind_down_mps=w.wind_down_mps,
        turbulence=w.turbulence,
        turbulence_wind_20ft_mps=w.turbulence_wind_20ft_mps,
        turbulence_severity=w.turbulence_severity,
        seed=scenario.info.seed,
    )
    return options, weather


def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, tuple | list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return repr(float(value))  # type: ignore[arg-type]


def vehicle_config_toml(scenario: Scenario) -> str:
    """``sim-vehicle --config`` text that gives the vehicles the scenario's inner loop.

    With a JSBSim vehicle also ``[jsbsim]`` (the keys the scenario sets) and
    ``[weather]`` (its seed the scenario's); the airframes themselves go on
    the command line (:mod:`mavform.running.runner`).
    """
    cfg = vehicle_config(scenario)
    lines = ["# written by mavform run from the scenario's [inner_loop]", "[vehicle]"]
    for key in VEHICLE_CONFIG_KEYS:
        value = getattr(cfg, key)
        text = ("true" if value else "false") if isinstance(value, bool) else repr(float(value))
        lines.append(f"{key} = {text}")
    if uses_jsbsim(scenario):
        lines.append("[jsbsim]")
        lines += [f"{key} = {_toml_value(value)}" for key, value in scenario.jsbsim.items()]
        w = scenario.weather
        lines.append("[weather]")
        for key in (
            "wind_north_mps",
            "wind_east_mps",
            "wind_down_mps",
            "turbulence",
            "turbulence_wind_20ft_mps",
            "turbulence_severity",
        ):
            lines.append(f"{key} = {_toml_value(getattr(w, key))}")
        lines.append(f"seed = {scenario.info.seed}")
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class StartState:
    """Where a (re)started vehicle begins: NED position around home, heading, speed."""

    north_m: float
    east_m: float
    heading_deg: float
    speed_mps: float


def speed_range_mps(scenario: Scenario, sysid: int) -> tuple[float, float]:
    """The range ``sim-vehicle --speed`` accepts for vehicle ``sysid`` of ``scenario``: the
    speed factors around the trim speed (the leader's), on JSBSim the range it trims in."""
    cfg = vehicle_config(scenario)
    airframe = scenario.airframe_of(sysid)
    if airframe == LINEAR_AIRFRAME:
        v = cfg.trim_speed_mps
        return cfg.min_speed_factor * v, cfg.max_speed_factor * v
    from sim_vehicle.dynamics.airframe import parse_airframe
    from sim_vehicle.dynamics.jsbsim_fleet import speed_range

    options, _ = fleet_settings(scenario)
    model = parse_airframe(airframe).model
    assert options is not None and model is not None
    try:
        return speed_range(model, cfg, options)
    except AirframeError as exc:
        raise RunError(f"vehicle {sysid}: {exc}") from exc


def start_speed_mps(
    speed_mps: float,
    speed_range: tuple[float, float] | None = None,
    trim_speed_mps: float | None = None,
) -> float:
    """A speed clamped into a vehicle's start range (``sim-vehicle --speed``).

    ``speed_range``: :func:`speed_range_mps` (None: the paper's airframe at its
    10 m/s trim, 5..20 m/s); a non-finite speed starts at ``trim_speed_mps``
    (None: 10 m/s), clamped too.
    """
    cfg = VehicleConfig()
    trim = cfg.trim_speed_mps if trim_speed_mps is None else trim_speed_mps
    if speed_range is None:
        speed_range = (cfg.min_speed_factor * trim, cfg.max_speed_factor * trim)
    lo, hi = speed_range
    value = speed_mps if math.isfinite(speed_mps) else trim
    return min(max(value, lo * 1.001), hi * 0.999)
