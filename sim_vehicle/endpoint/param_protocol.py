"""The MAVLink parameter protocol: PARAM_REQUEST_LIST, PARAM_REQUEST_READ, PARAM_SET.

Every vehicle has its own :class:`~sim_vehicle.endpoint.params.ParamTable`
(names, ranges, cross-checks). This module answers the protocol on top of
it (docs/mavlink-profile.md): the list, one read by name or index, and a set
that is checked by the table, then against what the running fleet can apply
(the airframe's speed and bank limits; parameters baked into the fleet's
:class:`~sim_vehicle.dynamics.fleet.VehicleConfig` are fixed at start), and
answered with PARAM_VALUE either way (a refused set is also a STATUSTEXT).
An accepted set takes effect at once: the MRAC switch, a stream rate, or the
flight command's limits. Pure: simulation time only.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from pymavlink.dialects.v20 import common as mavlink2

from mavlayer.udp import Address
from sim_vehicle.dynamics.fleet import VehicleConfig
from sim_vehicle.endpoint import telemetry
from sim_vehicle.endpoint.params import (
    ARDUPILOT_ALIASES,
    ARDUPILOT_SPECS,
    DEFAULT_SPECS,
    STREAM_PARAMS,
    ParamError,
    ParamTable,
    decode_param_id,
)
from sim_vehicle.endpoint.ports import FlightControl, HostView
from sim_vehicle.endpoint.streams import Streams
from sim_vehicle.endpoint.vehicle_endpoint import Message, VehicleEndpoint

STARTUP_ONLY_PARAMS = ("FTC_ADAPT_GAIN", "FW_AIRSPD_TRIM", "FW_SURF_LIM")
"""Parameters baked into the fleet's VehicleConfig: readable, not settable while running."""


def params_for_config(
    config: VehicleConfig,
    overrides: Mapping[str, float] | None = None,
    autopilot: str = "px4",
) -> ParamTable:
    """A parameter table whose limits start from the fleet's VehicleConfig, then ``overrides``.

    ``autopilot``: ``px4`` (PX4 names) or ``ardupilot`` (ArduPlane's names and
    failsafe parameters; ``overrides`` may use either name).
    """
    trim = config.trim_speed_mps
    base: dict[str, float] = {
        "FW_AIRSPD_TRIM": trim,
        "FW_AIRSPD_MIN": trim * config.min_speed_factor,
        "FW_AIRSPD_MAX": trim * config.max_speed_factor,
        "FW_R_LIM": math.degrees(config.max_bank_rad),
        "FW_SURF_LIM": math.degrees(config.surface_limit_rad),
        "FTC_MRAC_EN": 1.0 if config.adaptive else 0.0,
        "FTC_ADAPT_GAIN": config.mrac_gamma,
    }
    if autopilot == "ardupilot":
        table = ParamTable(ARDUPILOT_SPECS, aliases=ARDUPILOT_ALIASES)
        base = {table.spec(k).name: v for k, v in base.items()}
        base.update({table.spec(k).name: v for k, v in (overrides or {}).items()})
        return ParamTable(ARDUPILOT_SPECS, overrides=base, aliases=ARDUPILOT_ALIASES)
    base.update(overrides or {})
    return ParamTable(DEFAULT_SPECS, overrides=base)


class ParamProtocol:
    """Answers the parameter protocol for every hosted vehicle and applies accepted sets."""

    def __init__(
        self,
        host: HostView,
        offboard: FlightControl,
        streams: Streams,
        *,
        speed_bounds_mps: tuple[float, float] = (0.0, math.inf),
        max_bank_rad: float = math.radians(80.0),
    ) -> None:
        self._host = host
        self._offboard = offboard
        self._streams = streams
        self.speed_bounds_mps = speed_bounds_mps
        """The airframe's speed command range (FW_AIRSPD_MIN/MAX must lie inside)."""
        self.max_bank_rad = max_bank_rad
        """The airframe's bank command limit (FW_R_LIM may only tighten it)."""

    def on_param_request_list(self, ep: VehicleEndpoint, _msg: Message, addr: Address) -> None:
        """PARAM_REQUEST_LIST: every parameter as PARAM_VALUE, in index order."""
        count = len(ep.params)
        for idx, name in enumerate(ep.params.names):
            ep.send(telemetry.param_value(name, ep.params.get(name), count, idx), addr)

    def on_param_request_read(self, ep: VehicleEndpoint, msg: Message, addr: Address) -> None:
        """PARAM_REQUEST_READ: one parameter by index (>= 0) or by name."""
        try:
            index = int(msg.param_index)
            name = ep.params.name_at(index) if index >= 0 else decode_param_id(msg.param_id)
            idx = ep.params.index(name)
            name = ep.params.spec(name).name
        except ParamError:
            ep.counters.ignored_messages += 1
            return
        count = len(ep.params)
        ep.send(telemetry.param_value(name, ep.params.get(name), count, idx), addr)

    def on_param_set(self, ep: VehicleEndpoint, msg: Message, addr: Address) -> None:
        """PARAM_SET: checked, applied, answered with the value now in force."""
        name = decode_param_id(msg.param_id)
        value = float(msg.param_value)
        try:
            self._check_runtime_param(ep, name, value)
            ep.params.set(name, value)
        except ParamError as exc:
            ep.counters.params_rejected += 1
            ep.send_text(mavlink2.MAV_SEVERITY_WARNING, f"Param rejected: {exc}", addr)
            if name not in ep.params:
                return
        else:
            self._apply_param(ep, ep.params.code_name(name))
            self._offboard.command_for_mode(ep)  # limits, loiter radius
        count = len(ep.params)
        idx = ep.params.index(name)
        name = ep.params.spec(name).name
        ep.send(telemetry.param_value(name, ep.params.get(name), count, idx), addr)

    def _check_runtime_param(self, ep: VehicleEndpoint, name: str, value: float) -> None:
        """Refuse changes the running fleet cannot apply (its config is fixed at start)."""
        wire, name = name, ep.params.code_name(name) if name in ep.params else name
        if name in STARTUP_ONLY_PARAMS and name in ep.params:
            current = ep.params.get(name)
            if value != current and not (math.isnan(value) and math.isnan(current)):
                raise ParamError(f"{wire} is fixed at start (use --config)")
        if name in ("FW_AIRSPD_MIN", "FW_AIRSPD_MAX") and math.isfinite(value):
            lo, hi = self.speed_bounds_mps
            if not lo - 1e-6 <= value <= hi + 1e-6:
                raise ParamError(f"{wire}: outside the airframe's {lo:g}..{hi:g} m/s")
        too_steep = math.isfinite(value) and math.radians(value) > self.max_bank_rad + 1e-9
        if name == "FW_R_LIM" and too_steep:
            limit_deg = math.degrees(self.max_bank_rad)
            raise ParamError(f"{wire}: above the airframe's {limit_deg:g} deg")

    def _apply_param(self, ep: VehicleEndpoint, name: str) -> None:
        if name == "FTC_MRAC_EN":
            self._host.fleet.set_adaptive(ep.index, ep.params.get(name) >= 0.5)
        elif name in STREAM_PARAMS:
            self._streams.set_rate_param(ep, name)
