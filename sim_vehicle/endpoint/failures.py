"""Failure injection: MAV_CMD_INJECT_FAILURE and timed faults, a stuck surface (eq 5).

PX4's failure-injection command (FAILURE_UNIT_SYSTEM_SERVO, instance 1..4 =
the actuators of :data:`mavlayer.profile.ACTUATOR_NAMES`, 0 = all when
clearing) sticks a surface at FTC_STUCK_DEG (NaN = where it is) or frees it;
``sim-vehicle --fault`` and a config file's ``[[fault]]`` schedule the same
at a simulation time (docs/mavlink-profile.md). Every injection and clearing
is announced by STATUSTEXT. Pure: simulation time only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from pymavlink.dialects.v20 import common as mavlink2

from mavlayer.profile import ACTUATOR_NAMES
from sim_vehicle.endpoint.errors import EndpointError
from sim_vehicle.endpoint.ports import ACCEPTED, DENIED, UNSUPPORTED, HostView
from sim_vehicle.endpoint.vehicle_endpoint import Message, TimedFault, VehicleEndpoint

SERVO_INSTANCES = (1.0, 2.0, 3.0, 4.0)
"""MAV_CMD_INJECT_FAILURE instances of the four actuators (instance = index + 1)."""


class FailureInjection:
    """Sticks and frees the hosted vehicles' actuators, on command or on schedule."""

    def __init__(self, host: HostView, endpoints: Sequence[VehicleEndpoint]) -> None:
        self._host = host
        self._endpoints = endpoints

    def cmd_inject_failure(self, ep: VehicleEndpoint, p: list[float], _out: list[Message]) -> int:
        """MAV_CMD_INJECT_FAILURE: param1 unit, param2 type (OK clears, STUCK), param3 instance."""
        unit, ftype, instance = p[0], p[1], p[2]
        if unit != mavlink2.FAILURE_UNIT_SYSTEM_SERVO:
            return UNSUPPORTED
        fleet = self._host.fleet
        if ftype == mavlink2.FAILURE_TYPE_OK:
            if instance == 0.0:
                for actuator in range(len(ACTUATOR_NAMES)):
                    fleet.clear_fault(ep.index, actuator)
                self._restart_inner_loop(ep)
                ep.send_text(mavlink2.MAV_SEVERITY_NOTICE, "Fault cleared: all servos")
                return ACCEPTED
            if instance in SERVO_INSTANCES:
                actuator = int(instance) - 1
                fleet.clear_fault(ep.index, actuator)
                self._restart_inner_loop(ep)
                name = ACTUATOR_NAMES[actuator]
                ep.send_text(mavlink2.MAV_SEVERITY_NOTICE, f"Fault cleared: {name}")
                return ACCEPTED
            return DENIED
        if ftype == mavlink2.FAILURE_TYPE_STUCK:
            if instance not in SERVO_INSTANCES:
                return DENIED
            ok = self.inject(ep, int(instance) - 1, ep.params.get("FTC_STUCK_DEG"))
            return ACCEPTED if ok else DENIED
        return UNSUPPORTED

    def _restart_inner_loop(self, ep: VehicleEndpoint) -> None:
        """Restart the MRAC from its nominal gains when a fault clears.

        Gains adapted to a stuck surface are wrong for a free one: kept, they
        drive the freed aileron and rudder into a saturated limit cycle
        (measured: +/-25 deg for 30 s and more); restarted, the aircraft is
        level again within 5 s.
        """
        self._host.fleet.set_adaptive(ep.index, ep.params.get("FTC_MRAC_EN") >= 0.5)

    def inject(self, ep: VehicleEndpoint, actuator: int, stuck_deg: float) -> bool:
        """Stick ``actuator`` at ``stuck_deg`` (NaN = where it is now); False if refused."""
        stuck_rad = None if math.isnan(stuck_deg) else math.radians(stuck_deg)
        name = ACTUATOR_NAMES[actuator]
        try:
            self._host.fleet.inject_fault(ep.index, actuator, stuck_rad)
        except ValueError as exc:
            ep.send_text(mavlink2.MAV_SEVERITY_WARNING, f"Fault refused: {name}: {exc}")
            return False
        at = "current" if stuck_rad is None else f"{stuck_deg:g} deg"
        ep.send_text(mavlink2.MAV_SEVERITY_CRITICAL, f"Fault: {name} stuck {at}")
        return True

    def schedule(self, vehicle: int, actuator: int, stuck_deg: float, at_s: float) -> None:
        """Inject an eq 5 stuck fault at simulation time ``at_s`` (``--fault``)."""
        if not 0 <= actuator < len(ACTUATOR_NAMES):
            raise EndpointError(f"actuator index out of range: {actuator}")
        if not (math.isfinite(at_s) and at_s >= 0.0):
            raise EndpointError(f"fault time must be >= 0: {at_s}")
        at_ms = round(at_s * 1000.0)
        self._endpoints[vehicle].faults.append(TimedFault(at_ms, actuator, stuck_deg))

    def run_timed(self, ep: VehicleEndpoint, now_ms: int) -> None:
        """Inject every scheduled fault of ``ep`` that fell due by ``now_ms`` (once each)."""
        for fault in ep.faults:
            if not fault.done and now_ms >= fault.at_ms:
                fault.done = True
                self.inject(ep, fault.actuator, fault.stuck_deg)
