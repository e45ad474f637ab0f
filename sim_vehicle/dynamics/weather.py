"""Weather for the nonlinear airframe: steady wind and JSBSim's turbulence, seeded.

The linear airframe has no atmosphere (its kinematics are eq 1 in still air).
A JSBSim airframe flies through JSBSim's own wind model (``FGWinds``): a
steady wind in the local NED frame and, on top of it, one of JSBSim's
turbulence models (the MIL-F-8785C / MIL-HDBK-1797 spectra, Dryden form
``"milspec"`` or Tustin form ``"tustin"``) at a wind speed at 20 ft and a
probability-of-exceedance severity (1 = light ... 7 = extreme; 3 moderate,
4 severe). Turbulence draws from JSBSim's random engine, seeded per vehicle
from :attr:`Weather.seed` through ``numpy.random.default_rng`` so that a rerun
with the same seed is byte-identical. No wind by default.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

TURBULENCE_MODELS: dict[str, int] = {"none": 0, "milspec": 3, "tustin": 4}
"""Turbulence model names -> JSBSim ``atmosphere/turb-type`` values."""


@dataclass(frozen=True)
class Weather:
    """Steady wind and turbulence for every vehicle of a fleet (JSBSim airframes only)."""

    wind_north_mps: float = 0.0
    """Steady wind toward north (the air moves north), m/s."""
    wind_east_mps: float = 0.0
    """Steady wind toward east, m/s."""
    wind_down_mps: float = 0.0
    """Steady wind downward, m/s."""
    turbulence: str = "none"
    """Turbulence model: "none", "milspec" (Dryden) or "tustin"."""
    turbulence_wind_20ft_mps: float = 0.0
    """Wind speed at 20 ft above ground that scales the turbulence, m/s."""
    turbulence_severity: int = 3
    """Probability-of-exceedance index of the MIL spectra, 1 (light) .. 7 (extreme)."""
    seed: int = 0
    """Seed of the turbulence (vehicle i draws from its own stream of this seed)."""

    def __post_init__(self) -> None:
        for name in (
            "wind_north_mps",
            "wind_east_mps",
            "wind_down_mps",
            "turbulence_wind_20ft_mps",
        ):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite")
        if self.turbulence not in TURBULENCE_MODELS:
            raise ValueError(
                f"turbulence must be one of {sorted(TURBULENCE_MODELS)}, got {self.turbulence!r}"
            )
        if self.turbulence_wind_20ft_mps < 0.0:
            raise ValueError("turbulence_wind_20ft_mps must be >= 0")
        if isinstance(self.turbulence_severity, bool) or not 1 <= self.turbulence_severity <= 7:
            raise ValueError("turbulence_severity must be an int 1..7")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative int, got {self.seed!r}")

    @property
    def calm(self) -> bool:
        """True if there is neither wind nor turbulence."""
        return (
            self.wind_north_mps == 0.0
            and self.wind_east_mps == 0.0
            and self.wind_down_mps == 0.0
            and (self.turbulence == "none" or self.turbulence_wind_20ft_mps == 0.0)
        )
