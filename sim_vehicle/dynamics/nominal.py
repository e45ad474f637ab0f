"""Nominal inner-loop design: discrete LQR, reference model and Lyapunov P.

The continuous LQR on the paper's plant (Bryson weights of the "independent
study" in docs/equations.md) puts closed-loop poles near -325 rad/s. Computed
at 100 Hz and held (ZOH), that continuous gain is unstable (spectral radius
about 2.3). The design is therefore done in discrete time at the inner rate:

- ``K`` from ``scipy.linalg.solve_discrete_are`` on the exact ZOH model
  ``(Ad, Bd)``, the control being ``v = K x + N r``;
- the reference model of eq 14 is the discrete nominal closed loop,
  ``xm[k+1] = Am xm[k] + Bm r[k]`` with ``Am = Ad + Bd K``, ``Bm = Bd N``;
- ``N`` gives unit DC gain from ``r = [u_ref, theta_ref, beta_ref, phi_ref]``
  to the states ``[u, theta, beta, phi]``;
- ``P`` solves the discrete Lyapunov equation ``Am^T P Am - P = -Q``
  (the discrete counterpart of ``Am^T P + P Am = -Q`` below eq 18), ``Q``
  diagonal, ``I`` by default.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mavlayer.precomputed import lookup
from sim_vehicle.dynamics.aircraft import N_INPUTS, N_STATES, TRACKED_STATES, AircraftModel
from sim_vehicle.dynamics.discretize import zoh

BRYSON_MAX_STATES: tuple[float, ...] = (1.0, 0.1, 0.5, 0.1, 0.05, 0.5, 0.5, 0.05)
"""Bryson's rule maximum state excursions (docs/equations.md, independent study)."""
BRYSON_MAX_INPUTS: tuple[float, ...] = (0.35, 0.5, 0.35, 0.35)
"""Bryson's rule maximum inputs (docs/equations.md, independent study)."""
LYAPUNOV_Q_IDENTITY: tuple[float, ...] = (1.0,) * 8
"""Q = I, the standard choice for the Lyapunov equation below eq 18."""
DESIGN_KIND = "nominal-design/1"
"""The precomputed table's kind of :func:`design_nominal` (ad, bd, k, n, am, bm, p)."""


@dataclass(frozen=True)
class NominalDesign:
    """Everything the inner loop needs at one rate, precomputed (eq 14-18)."""

    dt_s: float
    """Inner-loop step, seconds."""
    ad: NDArray[np.float64]
    """ZOH plant state matrix Ad (8 x 8)."""
    bd: NDArray[np.float64]
    """ZOH plant input matrix Bd (8 x 4)."""
    k: NDArray[np.float64]
    """Nominal state feedback K (4 x 8), v = K x + N r (the paper's Ks^T)."""
    n: NDArray[np.float64]
    """Nominal reference feedforward N (4 x 4) (the paper's Kad1)."""
    am: NDArray[np.float64]
    """Reference-model state matrix Am = Ad + Bd K (8 x 8), eq 14 in discrete time."""
    bm: NDArray[np.float64]
    """Reference-model input matrix Bm = Bd N (8 x 4)."""
    p: NDArray[np.float64]
    """Discrete Lyapunov solution P of Am^T P Am - P = -Q (8 x 8)."""

    def equilibrium(self, r: NDArray[np.float64]) -> NDArray[np.float64]:
        """Steady state of the reference model for a constant reference ``r`` (..., 4)."""
        gain = np.linalg.solve(np.eye(N_STATES) - self.am, self.bm)
        xm: NDArray[np.float64] = np.asarray(r, dtype=float) @ gain.T
        return xm


def design_inputs(
    model: AircraftModel,
    dt_s: float,
    max_states: tuple[float, ...] = BRYSON_MAX_STATES,
    max_inputs: tuple[float, ...] = BRYSON_MAX_INPUTS,
    lyapunov_q: tuple[float, ...] = LYAPUNOV_Q_IDENTITY,
) -> tuple[Any, ...]:
    """What :func:`design_nominal`'s result depends on: its precomputed table key's inputs."""
    return (model.a, model.b, dt_s, max_states, max_inputs, lyapunov_q)


def design_nominal(
    model: AircraftModel,
    dt_s: float,
    max_states: tuple[float, ...] = BRYSON_MAX_STATES,
    max_inputs: tuple[float, ...] = BRYSON_MAX_INPUTS,
    lyapunov_q: tuple[float, ...] = LYAPUNOV_Q_IDENTITY,
    *,
    precomputed: bool = True,
) -> NominalDesign:
    """Discrete LQR with Bryson weights at step ``dt_s``; see the module docstring.

    ``precomputed``: a design in :mod:`mavlayer.precomputed`'s table (the bundled
    airframes at their rates, the same bits) is read from it, without scipy.
    """
    if precomputed:
        found = lookup(DESIGN_KIND, design_inputs(model, dt_s, max_states, max_inputs, lyapunov_q))
        if found is not None:
            ad, bd, k, n, am, bm, p = found
            return NominalDesign(dt_s=dt_s, ad=ad, bd=bd, k=k, n=n, am=am, bm=bm, p=p)
    # Imported at the design, not with the module: ``mavform run`` imports this
    # module (for VehicleConfig) before it starts the vehicles, and scipy.linalg
    # is about 0.25 s of start-up.
    import scipy.linalg

    xs = np.asarray(max_states, dtype=float)
    us = np.asarray(max_inputs, dtype=float)
    if xs.shape != (N_STATES,) or us.shape != (N_INPUTS,):
        raise ValueError("need 8 maximum states and 4 maximum inputs")
    if not (
        np.all(np.isfinite(xs)) and np.all(xs > 0) and np.all(np.isfinite(us)) and np.all(us > 0)
    ):
        raise ValueError("Bryson maxima must be positive and finite")
    ad, bd = zoh(model.a, model.b, dt_s)
    q = np.diag(1.0 / xs**2)
    r = np.diag(1.0 / us**2)
    s = scipy.linalg.solve_discrete_are(ad, bd, q, r)
    k = -np.linalg.solve(r + bd.T @ s @ bd, bd.T @ s @ ad)
    am = ad + bd @ k
    if np.max(np.abs(np.linalg.eigvals(am))) >= 1.0:
        raise ValueError(f"nominal closed loop unstable at dt_s={dt_s}")
    c = np.zeros((len(TRACKED_STATES), N_STATES))
    c[np.arange(len(TRACKED_STATES)), list(TRACKED_STATES)] = 1.0
    dc = c @ np.linalg.solve(np.eye(N_STATES) - am, bd)
    n = np.linalg.inv(dc)
    bm = bd @ n
    qd = np.asarray(lyapunov_q, dtype=float)
    if qd.shape != (N_STATES,) or not (np.all(np.isfinite(qd)) and np.all(qd > 0)):
        raise ValueError("lyapunov_q needs 8 positive finite weights")
    p = scipy.linalg.solve_discrete_lyapunov(am.T, np.diag(qd))
    for arr in (ad, bd, k, n, am, bm, p):
        arr.setflags(write=False)
    return NominalDesign(
        dt_s=dt_s,
        ad=ad,
        bd=bd,
        k=k,
        n=n,
        am=am,
        bm=bm,
        p=p,
    )
