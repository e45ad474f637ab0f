"""Actuator limits and stuck-actuator faults (eq 5-6), batched over vehicles.

The commanded input ``v`` is first limited to the actuator range (the paper
prints none; surfaces +/-25 deg by default), then the fault of eq 5 is
applied: ``u = (I - sigma) v + sigma u_bar`` with ``sigma_j = 1`` for a stuck
actuator. A stuck surface may sit outside the commanded range (up to its
mechanical limit), which is how a 40 deg stuck aileron is represented.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class ActuatorLimits:
    """Lower and upper command limits per actuator [e, T, a, r] (rad, throttle units)."""

    lower: tuple[float, float, float, float]
    """Lower limits, in the input order elevator, throttle, aileron, rudder."""
    upper: tuple[float, float, float, float]
    """Upper limits, same order."""

    def __post_init__(self) -> None:
        lo = np.asarray(self.lower, dtype=float)
        hi = np.asarray(self.upper, dtype=float)
        if lo.shape != (4,) or hi.shape != (4,):
            raise ValueError("need 4 lower and 4 upper limits")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
            raise ValueError(
                f"limits must be finite with lower < upper: {self.lower}, {self.upper}"
            )


def apply_limits_and_faults(
    v: NDArray[np.float64],
    lower: NDArray[np.float64],
    upper: NDArray[np.float64],
    fault_mask: NDArray[np.bool_],
    stuck: NDArray[np.float64],
    out_limited: NDArray[np.float64],
    out_actual: NDArray[np.float64],
    faulted: bool = True,
) -> None:
    """Write the limited command and the actual input u (eq 5) into the out arrays.

    ``v``, ``fault_mask``, ``stuck`` and both outputs are (n, 4). With sigma in
    {0, 1}, a masked copy is eq 5 evaluated exactly. ``faulted`` False promises
    that ``fault_mask`` is all False (the masked copy is skipped). The limit is
    ``min(max(v, lower), upper)``, what ``np.clip`` computes, in fewer calls.
    """
    np.maximum(v, lower, out=out_limited)
    np.minimum(out_limited, upper, out=out_limited)
    np.copyto(out_actual, out_limited)
    if faulted:
        np.copyto(out_actual, stuck, where=fault_mask)
