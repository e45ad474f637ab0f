"""The low-battery service of the host: each vehicle's pack sampled with the slow work, and the
failsafe taken (the model: :mod:`sim_vehicle.endpoint.battery_pack`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

from sim_vehicle.endpoint.battery_pack import (
    THROTTLE_PWM_LIMIT,
    BatteryConfig,
    BatteryError,
    BatteryState,
    charge_state,
    current_a,
    failsafe_texts,
    level_of,
    remaining,
    step,
)

if TYPE_CHECKING:
    from sim_vehicle.endpoint.ports import HostView
    from sim_vehicle.endpoint.vehicle_endpoint import VehicleEndpoint

__all__ = [
    "THROTTLE_PWM_LIMIT",
    "BatteryConfig",
    "BatteryError",
    "BatteryMonitor",
    "BatteryState",
    "charge_state",
    "current_a",
    "failsafe_texts",
    "level_of",
    "remaining",
    "step",
]


class BatteryMonitor:
    """Samples every hosted vehicle's pack and runs the dialect's low-battery failsafe."""

    def __init__(
        self,
        host: HostView,
        endpoints: Sequence[VehicleEndpoint],
        config: BatteryConfig,
        autopilot: str,
        return_to_launch: Callable[[VehicleEndpoint, str], None],
    ) -> None:
        self._host = host
        self._endpoints = endpoints
        self.config = config
        self._autopilot = autopilot
        self._rtl = return_to_launch
        self._linear: dict[int, bool] = {}

    def throttle_frac(self, i: int) -> float:
        """Vehicle i's throttle 0..1 (the linear airframe's from its perturbation from trim)."""
        fleet = self._host.fleet
        linear = self._linear.get(i)
        if linear is None:
            linear = self._linear[i] = fleet.airframe_of(i) == "linear"
        if not linear:
            return float(fleet.throttle_norm[i])
        return 0.5 + 0.5 * float(fleet.actuator_rad[i][1]) / THROTTLE_PWM_LIMIT

    def update(self, ep: VehicleEndpoint, now_ms: int) -> None:
        """Sample ``ep``'s pack over the time since its last sample (the host calls it when
        ``ep.battery.next_ms`` is reached), then act on the level reached."""
        cfg, state = self.config, ep.battery
        dt_ms = 0 if state.sampled_ms is None else now_ms - state.sampled_ms
        state.sampled_ms = now_ms
        state.next_ms = now_ms + cfg.update_ms
        step(cfg, state, self.throttle_frac(ep.index), dt_ms / 1000.0)
        level = level_of(cfg, state)
        while state.level < level:
            state.level += 1
            severity, text, rtl = failsafe_texts(self._autopilot, state.level, state)
            ep.counters.failsafes += 1
            ep.send_text(severity, text)
            if rtl:
                self._rtl(ep, "battery")
