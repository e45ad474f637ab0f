"""Batched direct adaptive MRAC (eq 14-18) in discrete time, with robust modifications.

Control (eq 16): ``v = Ks_hat^T x + Kad1_hat r + Kad2_hat``, written here as
``v = Theta w`` with ``Theta = [Ks^T | Kad1 | Kad2]`` (4 x 13) and the
regressor ``w = [x, r, 1]`` (13). Initial gains are the nominal design
``Theta0 = [K | N | 0]`` (nominal.py), so adaptation off is exactly the
fixed-gain baseline, and without fault or saturation the tracking error
``e = x - xm`` stays zero and the gains never move.

Adaptation (eq 18 in discrete time). The printed law uses ``Bm^T P e``; this
implementation uses the nominal input matrix (``Bd^T P e``), the standard
direct law: its Lyapunov argument needs the plant's input direction, and
``B (I - sigma)`` with ``sigma`` diagonal in {0, 1} keeps that sign. At step
``k`` the error ``e_k`` is the result of ``w_{k-1}``, so::

    Theta += -gamma dt dz(e_k) (Bd^T P e_k) w_{k-1}^T / (1 + x^T x + r^T r)

(``1 + x^T x + r^T r = w^T w`` of ``w_{k-1}``). With the discrete ``P``
(about the continuous one divided by dt) and ``Bd`` (about ``B dt``),
``Bd^T P`` is close to the continuous ``B^T P``, so ``gamma`` keeps its
continuous meaning (EQUATIONS.md's study used 20).

Robust modifications, and why:

- normalisation by ``1 + x^T x + r^T r``: the plain gradient law grows with
  the square of the signals and blows up numerically for large references
  (a 2 m/s speed step); normalised, the step is bounded for any signal;
- parameter projection of each actuator's row of ``Theta`` onto a ball of
  radius ``max_deviation`` around its nominal row (per row, so that the
  row of a stuck actuator, whose gains adapt without effect and drift to
  the bound, does not shrink the rows of the healthy ones): under a stuck
  actuator exact matching (eq 15) is impossible (rank 3 vs 4) and the
  error never reaches zero, so a pure
  gradient would drift without bound; projection bounds the gains
  unconditionally without biasing them while inside (sigma-modification
  would pull them back even when the larger gains are needed);
- a continuous dead zone ``dz(e) = max(0, 1 - e0 / |e|)``: no adaptation
  on errors below ``e0`` (round-off, small saturation transients), so a
  healthy aircraft keeps its nominal gains on a long run.

Everything carries a leading vehicle axis ``n``; a per-vehicle ``adaptive``
mask selects MRAC or the fixed-gain baseline. No Python loop over vehicles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sim_vehicle.aircraft import N_INPUTS, N_STATES
from sim_vehicle.nominal import NominalDesign

N_REGRESSORS = N_STATES + N_INPUTS + 1


@dataclass(frozen=True)
class MracConfig:
    """Adaptation settings of the MRAC (the paper gives none of them)."""

    gamma: float = 20.0
    """Adaptation gain of the state gains Ks (Gamma_s = gamma I), normalised law."""
    gamma_reference: float | None = None
    """Adaptation gain of the feedforward Kad1 (Gamma_ad1); None = ``gamma``."""
    gamma_bias: float | None = None
    """Adaptation gain of the bias Kad2 (gamma_ad2); None = ``gamma``."""
    max_deviation: float = 4.0
    """Projection radius: norm bound of each row of Theta - Theta0 (one row per actuator)."""
    dead_zone: float = 1e-3
    """Dead zone e0 on the Euclidean norm of the tracking error e."""

    def __post_init__(self) -> None:
        for name in ("gamma", "gamma_reference", "gamma_bias", "max_deviation", "dead_zone"):
            value = getattr(self, name)
            if value is None:
                continue
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")


class BatchedMrac:
    """Gains, reference-model state and regressor memory of n vehicles."""

    def __init__(self, design: NominalDesign, config: MracConfig, n: int) -> None:
        self.design = design
        self.config = config
        self.n = n
        theta0 = np.zeros((N_INPUTS, N_REGRESSORS))
        theta0[:, :N_STATES] = design.k
        theta0[:, N_STATES : N_STATES + N_INPUTS] = design.n
        self.theta0 = theta0
        self.theta0.setflags(write=False)
        self.theta = np.broadcast_to(theta0, (n, N_INPUTS, N_REGRESSORS)).copy()
        self.xm = np.zeros((n, N_STATES))
        self.w_prev = np.zeros((n, N_REGRESSORS))
        self.w_prev[:, -1] = 1.0
        self.error = np.zeros((n, N_STATES))
        self.adaptive = np.ones(n, dtype=bool)
        # Precomputed matrices (transposed for row-vector batches).
        self._pb = design.p @ design.bd  # (8, 4): e @ PB = (Bd^T P e)^T
        self._am_t = design.am.T.copy()
        self._bm_t = design.bm.T.copy()
        g_r = config.gamma if config.gamma_reference is None else config.gamma_reference
        g_c = config.gamma if config.gamma_bias is None else config.gamma_bias
        rates = np.empty(N_REGRESSORS)
        rates[:N_STATES] = config.gamma
        rates[N_STATES : N_STATES + N_INPUTS] = g_r
        rates[-1] = g_c
        self._rates = rates * design.dt_s
        self._rate = float(self._rates.max())
        # Scratch buffers: the step allocates as little as possible.
        self._w = np.zeros((n, N_REGRESSORS))
        self._w[:, -1] = 1.0
        self._s = np.zeros((n, N_INPUTS))
        self._dtheta = np.zeros((n, N_INPUTS, N_REGRESSORS))
        self._xm_tmp = np.zeros((n, N_STATES))
        self._v = np.zeros((n, N_INPUTS))

    def reset(self, i: int, x: NDArray[np.float64], r: NDArray[np.float64]) -> None:
        """Vehicle ``i``: nominal gains, reference model on the current state."""
        self.theta[i] = self.theta0
        self.xm[i] = x
        self.error[i] = 0.0
        self.w_prev[i, :N_STATES] = x
        self.w_prev[i, N_STATES : N_STATES + N_INPUTS] = r

    def step(self, x: NDArray[np.float64], r: NDArray[np.float64]) -> NDArray[np.float64]:
        """Adapt on e_k, then return the command v_k (n, 4) and advance the reference model.

        ``x`` (n, 8) is the plant state at step k, ``r`` (n, 4) the reference
        held over the step. The returned array is a view of an internal
        buffer, valid until the next call.
        """
        np.subtract(x, self.xm, out=self.error)
        if self._rate > 0.0 and self.adaptive.any():
            self._adapt()
        w = self._w
        w[:, :N_STATES] = x
        w[:, N_STATES : N_STATES + N_INPUTS] = r
        np.einsum("ijk,ik->ij", self.theta, w, out=self._v)
        # Reference model, eq 14: xm[k+1] = Am xm[k] + Bm r[k].
        np.einsum("ij,jk->ik", self.xm, self._am_t, out=self._xm_tmp)
        self._xm_tmp += np.einsum("ij,jk->ik", r, self._bm_t)
        self.xm, self._xm_tmp = self._xm_tmp, self.xm
        self.w_prev, self._w = self._w, self.w_prev
        return self._v

    def _adapt(self) -> None:
        e = self.error
        cfg = self.config
        np.einsum("ij,jk->ik", e, self._pb, out=self._s)
        e_norm = np.sqrt(np.einsum("ij,ij->i", e, e))
        dead = np.maximum(0.0, 1.0 - cfg.dead_zone / np.maximum(e_norm, 1e-300))
        wp = self.w_prev
        scale = dead * self.adaptive / np.einsum("ij,ij->i", wp, wp)
        np.multiply(self._s[:, :, None], (wp * self._rates)[:, None, :], out=self._dtheta)
        self._dtheta *= scale[:, None, None]
        self.theta -= self._dtheta
        # Projection, per actuator row: |Theta_j - Theta0_j| <= max_deviation.
        dev = self.theta - self.theta0
        dev_norm = np.sqrt(np.einsum("ijk,ijk->ij", dev, dev))
        over = dev_norm > cfg.max_deviation
        if over.any():
            shrink = np.where(over, cfg.max_deviation / np.maximum(dev_norm, 1e-300), 1.0)
            np.multiply(dev, shrink[:, :, None], out=dev)
            np.add(self.theta0, dev, out=self.theta)

    def gain_norm(self) -> NDArray[np.float64]:
        """Frobenius norm of each vehicle's Theta_hat (n,)."""
        return np.sqrt(np.einsum("ijk,ijk->i", self.theta, self.theta))

    def gain_deviation(self) -> NDArray[np.float64]:
        """Frobenius norm of Theta_hat - Theta0 (n,): 0 for the fixed-gain baseline."""
        dev = self.theta - self.theta0
        return np.sqrt(np.einsum("ijk,ijk->i", dev, dev))

    def error_norm(self) -> NDArray[np.float64]:
        """Euclidean norm of the tracking error e = x - xm (n,)."""
        return np.sqrt(np.einsum("ij,ij->i", self.error, self.error))
