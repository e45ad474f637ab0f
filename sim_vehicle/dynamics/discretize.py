"""Exact zero-order-hold discretisation of x' = A x + B u.

The paper's plant is stiff under feedback (closed-loop poles near -300 rad/s,
docs/equations.md), so explicit integrators need tiny steps. With the input held
over a step (a sampled controller), the exact discrete plant is
``x[k+1] = Ad x[k] + Bd u[k]`` with ``[[Ad, Bd], [0, I]] = expm([[A, B], [0, 0]] dt)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def zoh(
    a: NDArray[np.float64], b: NDArray[np.float64], dt_s: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return (Ad, Bd), the exact ZOH discretisation of (A, B) over ``dt_s`` seconds."""
    if not (np.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"dt_s must be positive and finite, got {dt_s}")
    n = a.shape[0]
    m = b.shape[1]
    if a.shape != (n, n) or b.shape[0] != n:
        raise ValueError(f"incompatible shapes A {a.shape}, B {b.shape}")
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = a
    aug[:n, n:] = b
    import scipy.linalg  # at first use: about 0.25 s of start-up for importers that never call it

    phi = scipy.linalg.expm(aug * dt_s)
    return phi[:n, :n].copy(), phi[:n, n:].copy()
