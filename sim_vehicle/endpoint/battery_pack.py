"""The battery pack model (pure): its configuration, state, current, charge and failsafe texts.


The model (docs/mavlink-profile.md "Battery"): the current is the avionics'
idle draw plus the motor's, growing with throttle as ``throttle**1.5``
(a propeller's power goes with the cube of its speed, its speed about with
throttle; a common first guess); the charge used is its integral
(coulomb counting, as a power module's current sensor gives it); the open
circuit voltage falls linearly with the charge left from 4.2 V to 3.5 V a
cell, less the internal resistance's drop. With the defaults (5000 mAh, 4S,
1.5 A idle, 35 A at full throttle) the paper's airframe at trim (throttle
one half) draws 13.3 A: 22 minutes to empty, far beyond any bundled scenario.

The failsafe, per dialect, latched once per level:

- PX4 (``COM_LOW_BAT_ACT`` = 3, "return at critical level"): at
  :attr:`BatteryConfig.low_remaining` a warning ("Low battery level! Return
  advised"); at :attr:`BatteryConfig.critical_remaining` RTL ("Critical
  battery level! Executing RTL");
- ArduPlane (``BATT_FS_LOW_ACT`` = 1, RTL): at the low level RTL and "Battery 1
  is low"; at the critical level a second text, "Battery 1 is critical".

The pack is sampled every :attr:`BatteryConfig.update_ms` of simulation time
(not every inner step: the host looks at it with its other slow work, which
costs one comparison a step). :mod:`sim_vehicle.endpoint.battery` samples it for every
hosted vehicle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from mavlayer.errors import MavformError

THROTTLE_PWM_LIMIT = 0.5
"""The linear airframe's throttle perturbation at full throttle (as VFR_HUD shows it)."""


class BatteryError(MavformError, ValueError):
    """A battery configuration that cannot be simulated."""


@dataclass(frozen=True)
class BatteryConfig:
    """The simulated pack (``[battery]`` of ``sim-vehicle --config``)."""

    capacity_mah: float = 5000.0
    """Usable charge, mAh."""
    cells: int = 4
    """Cells in series (1..10, BATTERY_STATUS carries ten cell voltages)."""
    cell_full_v: float = 4.2
    """Open-circuit voltage of a full cell, V."""
    cell_empty_v: float = 3.5
    """Open-circuit voltage of an empty cell, V."""
    resistance_ohm: float = 0.015
    """Internal resistance of the pack, ohm."""
    idle_current_a: float = 1.5
    """Avionics draw, A (also at zero throttle)."""
    full_throttle_current_a: float = 35.0
    """Draw at full throttle, A."""
    low_remaining: float = 0.15
    """Charge left (fraction) at which the low-battery failsafe acts."""
    critical_remaining: float = 0.07
    """Charge left (fraction) at which the critical-battery failsafe acts."""
    update_ms: int = 100
    """Sampling period of the pack, ms of simulation time."""

    def __post_init__(self) -> None:
        positive = (
            self.capacity_mah,
            self.cell_full_v,
            self.cell_empty_v,
            self.full_throttle_current_a,
        )
        if not all(math.isfinite(v) and v > 0.0 for v in positive):
            raise BatteryError("capacity, cell voltages and full-throttle current must be > 0")
        if not (isinstance(self.cells, int) and 1 <= self.cells <= 10):
            raise BatteryError(f"cells must be a whole number in 1..10, got {self.cells}")
        if not self.cell_empty_v < self.cell_full_v:
            raise BatteryError("cell_empty_v must be below cell_full_v")
        for name in ("resistance_ohm", "idle_current_a"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise BatteryError(f"{name} must be >= 0")
        if not 0.0 <= self.critical_remaining <= self.low_remaining < 1.0:
            raise BatteryError("need 0 <= critical_remaining <= low_remaining < 1")
        if not (isinstance(self.update_ms, int) and self.update_ms >= 1):
            raise BatteryError("update_ms must be a whole number of ms >= 1")


@dataclass
class BatteryState:
    """One pack's state."""

    consumed_mah: float = 0.0
    """Charge used since start, mAh."""
    current_a: float = 0.0
    """Current drawn at the last sample, A."""
    voltage_v: float = math.nan
    """Pack voltage at the last sample, V (NaN: not sampled yet)."""
    level: int = 0
    """Failsafe level reached: 0 none, 1 low, 2 critical (latched)."""
    sampled_ms: int | None = None
    """Simulation time of the last sample (None: never sampled)."""
    next_ms: int = 0
    """When the next sample is due."""


def current_a(config: BatteryConfig, throttle_frac: float) -> float:
    """The pack's current at a throttle fraction 0..1 (clamped; NaN counts as 0)."""
    t = min(max(throttle_frac, 0.0), 1.0) if throttle_frac == throttle_frac else 0.0
    span_a = config.full_throttle_current_a - config.idle_current_a
    return float(config.idle_current_a + span_a * t**1.5)


def remaining(config: BatteryConfig, state: BatteryState) -> float:
    """Charge left, a fraction 0..1."""
    return min(max(1.0 - state.consumed_mah / config.capacity_mah, 0.0), 1.0)


def step(config: BatteryConfig, state: BatteryState, throttle_frac: float, dt_s: float) -> None:
    """Advance ``state`` by ``dt_s`` at ``throttle_frac``: charge used, current, voltage."""
    amps = current_a(config, throttle_frac)
    state.current_a = amps
    state.consumed_mah += amps * dt_s / 3.6  # A s -> mAh
    cell = config.cell_empty_v + (config.cell_full_v - config.cell_empty_v) * remaining(
        config, state
    )
    state.voltage_v = max(config.cells * cell - amps * config.resistance_ohm, 0.0)


def level_of(config: BatteryConfig, state: BatteryState) -> int:
    """The failsafe level the charge left is at: 0, 1 (low) or 2 (critical)."""
    left = remaining(config, state)
    if left <= config.critical_remaining:
        return 2
    if left <= config.low_remaining:
        return 1
    return 0


def charge_state(config: BatteryConfig, state: BatteryState) -> int:
    """BATTERY_STATUS ``charge_state`` (MAV_BATTERY_CHARGE_STATE_OK / LOW / CRITICAL / ...)."""
    left = remaining(config, state)
    if left <= 0.0:
        return int(mavlink2.MAV_BATTERY_CHARGE_STATE_EMERGENCY)
    return int(
        (
            mavlink2.MAV_BATTERY_CHARGE_STATE_OK,
            mavlink2.MAV_BATTERY_CHARGE_STATE_LOW,
            mavlink2.MAV_BATTERY_CHARGE_STATE_CRITICAL,
        )[level_of(config, state)]
    )


def failsafe_texts(autopilot: str, level: int, state: BatteryState) -> tuple[int, str, bool]:
    """(severity, STATUSTEXT, whether to RTL) of reaching ``level`` in ``autopilot``'s dialect."""
    if autopilot == "ardupilot":
        word = "low" if level == 1 else "critical"
        text = f"Battery 1 is {word} {state.voltage_v:.2f}V used {state.consumed_mah:.0f} mAh"
        return mavlink2.MAV_SEVERITY_CRITICAL, text, level == 1
    if level == 1:
        return mavlink2.MAV_SEVERITY_WARNING, "Low battery level! Return advised", False
    return mavlink2.MAV_SEVERITY_CRITICAL, "Critical battery level! Executing RTL", True
