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
continuous meaning (the study in docs/equations.md used 20).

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
mask selects MRAC or the fixed-gain baseline.

Speed and batch exactness. On these tiny arrays a step's cost is numpy's
per-call overhead (about 0.3-1 us a call), so the step uses few calls and
no temporaries: ``v = Theta w`` and ``s = Bd^T P e`` are stacked
matrix-vector products (``np.matvec``/``np.vecmat``, numpy >= 2.2; else
stacked ``matmul``), one BLAS product per vehicle, so a vehicle's rounding
does not depend on the batch size n (a plain 2-D matmul would use gemm,
whose rounding does); ``e^T e`` and ``w^T w`` come from one ``vecdot`` over
the ``signals`` buffer ``[[e, 0], [w_prev]]``; the deviation
``D = Theta - Theta0`` is the accumulator, so the projection is ``D *= f``
(``f = 1`` exactly inside the bound) and ``Theta = Theta0 + D``; the
per-vehicle scalars (dead zone, normalisation, projection factors) use
Python floats when n is small (the same IEEE operations, the same results).
A vehicle's gains move only on steps where it adapts, whatever the batch.
``Fleet`` keeps ``xm`` inside its stacked state (``xm_buffer``) and
advances it fused with the plant; :meth:`BatchedMrac.step` is the
standalone form.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sim_vehicle.dynamics.aircraft import N_INPUTS, N_STATES
from sim_vehicle.dynamics.nominal import NominalDesign

N_REGRESSORS = N_STATES + N_INPUTS + 1
SCALAR_MAX_N = 4
"""Batches up to this size do their per-vehicle scalar work in Python floats."""
HAS_GUFUNCS = hasattr(np, "matvec") and hasattr(np, "vecmat") and hasattr(np, "vecdot")
"""numpy >= 2.2: the stacked products have cheap gufuncs (same results as the fallback)."""


def row_dots(a: NDArray[np.float64], out: NDArray[np.float64]) -> NDArray[np.float64]:
    """``out[...] = sum(a * a, axis=-1)``, each row on its own (batch-invariant)."""
    if HAS_GUFUNCS:
        return np.vecdot(a, a, out=out)
    return np.einsum("...k,...k->...", a, a, out=out)


def mat_vec(
    m: NDArray[np.float64], v: NDArray[np.float64], out: NDArray[np.float64]
) -> NDArray[np.float64]:
    """``out[i] = m[i] @ v[i]`` for stacked (n, a, b) ``m`` and (n, b) ``v`` (one gemv each)."""
    if HAS_GUFUNCS:
        return np.matvec(m, v, out=out)
    np.matmul(m, v[..., None], out=out[..., None])
    return out


def vec_mat(
    v: NDArray[np.float64], m: NDArray[np.float64], out: NDArray[np.float64]
) -> NDArray[np.float64]:
    """``out[i] = v[i] @ m`` for (n, a) ``v`` and one (a, b) ``m`` (one gemv each)."""
    if HAS_GUFUNCS:
        return np.vecmat(v, m, out=out)
    np.matmul(v[:, None, :], m, out=out[:, None, :])
    return out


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
    """Gains, reference-model state and regressor memory of n vehicles.

    ``signals`` (n, 2, 13) holds the tracking error ``e`` (row 0, first 8
    entries; the rest stays 0) and the previous regressor ``w_prev`` (row 1);
    ``error`` and ``w_prev`` are views of it. ``xm_buffer`` (n, 8), if given,
    is used as ``xm`` (the caller then advances it, see ``Fleet``).
    """

    def __init__(
        self,
        design: NominalDesign,
        config: MracConfig,
        n: int,
        xm_buffer: NDArray[np.float64] | None = None,
    ) -> None:
        self.design = design
        self.config = config
        self.n = n
        theta0 = np.zeros((N_INPUTS, N_REGRESSORS))
        theta0[:, :N_STATES] = design.k
        theta0[:, N_STATES : N_STATES + N_INPUTS] = design.n
        self.theta0 = theta0
        self.theta0.setflags(write=False)
        self.theta = np.broadcast_to(theta0, (n, N_INPUTS, N_REGRESSORS)).copy()
        if xm_buffer is None:
            xm_buffer = np.zeros((n, N_STATES))
        if xm_buffer.shape != (n, N_STATES):
            raise ValueError(f"xm_buffer must be ({n}, {N_STATES}), got {xm_buffer.shape}")
        self.xm = xm_buffer
        self.signals = np.zeros((n, 2, N_REGRESSORS))
        self.signals[:, 1, -1] = 1.0
        self.error = self.signals[:, 0, :N_STATES]
        self.w_prev = self.signals[:, 1, :]
        self.adaptive = np.ones(n, dtype=bool)
        # Precomputed matrices; zero rows for the padding of e in ``signals``.
        self._pb = np.zeros((N_REGRESSORS, N_INPUTS))
        self._pb[:N_STATES] = design.p @ design.bd  # e @ PB = (Bd^T P e)^T
        self._ref_model = np.vstack([design.am.T, design.bm.T])  # [xm, r] @ this = xm[k+1]
        g_r = config.gamma if config.gamma_reference is None else config.gamma_reference
        g_c = config.gamma if config.gamma_bias is None else config.gamma_bias
        rates = np.empty(N_REGRESSORS)
        rates[:N_STATES] = config.gamma
        rates[N_STATES : N_STATES + N_INPUTS] = g_r
        rates[-1] = g_c
        self._rates = rates * design.dt_s
        self._rate = float(self._rates.max())
        self._small = n <= SCALAR_MAX_N
        # Deviation D = Theta - Theta0 (the accumulator), scratch buffers.
        self._dev = np.zeros((n, N_INPUTS, N_REGRESSORS))
        self._norms = np.zeros((n, 2))
        self._scale = np.zeros((n, 1))
        self._scale_flat = self._scale.reshape(-1)
        self._scale_list = [0.0] * n
        self._s = np.zeros((n, N_INPUTS))
        self._s_col = self._s[:, :, None]
        self._wr = np.zeros((n, N_REGRESSORS))
        self._wr_row = self._wr[:, None, :]
        self._dtheta = np.zeros((n, N_INPUTS, N_REGRESSORS))
        self._dev_sq = np.zeros((n, N_INPUTS))
        self._shrink = np.ones((n, N_INPUTS, 1))
        self._shrink_flat = self._shrink.reshape(-1)
        self._v = np.zeros((n, N_INPUTS))
        self._w = np.zeros((n, N_REGRESSORS))
        self._w[:, -1] = 1.0

    def reset(self, i: int, x: NDArray[np.float64], r: NDArray[np.float64]) -> None:
        """Vehicle ``i``: nominal gains, reference model on the current state."""
        self.theta[i] = self.theta0
        self._dev[i] = 0.0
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
        self.adapt()
        w = self._w
        w[:, :N_STATES] = x
        w[:, N_STATES : N_STATES + N_INPUTS] = r
        v = self.command(w)
        # Reference model, eq 14: xm[k+1] = Am xm[k] + Bm r[k].
        vec_mat(np.hstack([self.xm, r]), self._ref_model, self.xm)
        np.copyto(self.w_prev, w)
        return v

    def command(self, w: NDArray[np.float64]) -> NDArray[np.float64]:
        """Eq 16, ``v = Theta w`` for the regressors ``w`` (n, 13) (a view is fine).

        Returns a view of an internal (n, 4) buffer, valid until the next call.
        """
        return mat_vec(self.theta, w, self._v)

    def adapt(self) -> None:
        """Eq 18 (normalised, dead zone, per-row projection) on ``error`` and ``w_prev``."""
        if self._rate <= 0.0:
            return
        row_dots(self.signals, self._norms)  # e^T e, w_prev^T w_prev
        if not (self._dead_zone_small() if self._small else self._dead_zone_batch()):
            return
        vec_mat(self.signals[:, 0, :], self._pb, self._s)  # (Bd^T P e)^T
        np.multiply(self._s, self._scale, out=self._s)
        np.multiply(self.w_prev, self._rates, out=self._wr)
        np.multiply(self._s_col, self._wr_row, out=self._dtheta)
        dev = self._dev
        np.subtract(dev, self._dtheta, out=dev)
        # Projection, per actuator row: |Theta_j - Theta0_j| <= max_deviation.
        row_dots(dev, self._dev_sq)
        if self._projection_small() if self._small else self._projection_batch():
            np.multiply(dev, self._shrink, out=dev)
        np.add(self.theta0, dev, out=self.theta)

    def _dead_zone_small(self) -> bool:
        """scale = dz(|e|) adaptive / w^T w in Python floats; True if any is non-zero."""
        dz = self.config.dead_zone
        active = False
        scales = []
        for (ee, ww), on in zip(self._norms.tolist(), self.adaptive.tolist(), strict=True):
            scale = 0.0
            if on:
                dead = max(0.0, 1.0 - dz / max(math.sqrt(ee), 1e-300))
                scale = dead / ww
                active = active or scale != 0.0
            scales.append(scale)
        if active:
            self._scale_flat[:] = scales
            self._scale_list = scales
        return active

    def _dead_zone_batch(self) -> bool:
        if not self.adaptive.any():
            return False
        e_norm = np.sqrt(self._norms[:, 0])
        dead = np.maximum(0.0, 1.0 - self.config.dead_zone / np.maximum(e_norm, 1e-300))
        np.divide(dead * self.adaptive, self._norms[:, 1], out=self._scale[:, 0])
        return bool(self._scale.any())

    def _projection_small(self) -> bool:
        """Shrink factors of the rows beyond the bound (of vehicles that adapted); True if any."""
        bound = self.config.max_deviation
        over_any = False
        factors = []
        for sq_row, scale in zip(self._dev_sq.tolist(), self._scale_list, strict=True):
            for sq in sq_row:
                norm = math.sqrt(sq)
                if scale != 0.0 and norm > bound:
                    over_any = True
                    factors.append(bound / max(norm, 1e-300))
                else:
                    factors.append(1.0)
        if over_any:
            self._shrink_flat[:] = factors
        return over_any

    def _projection_batch(self) -> bool:
        bound = self.config.max_deviation
        norm = np.sqrt(self._dev_sq)
        over = (norm > bound) & (self._scale != 0.0)
        if not over.any():
            return False
        self._shrink[:, :, 0] = np.where(over, bound / np.maximum(norm, 1e-300), 1.0)
        return True

    def gain_norm(self) -> NDArray[np.float64]:
        """Frobenius norm of each vehicle's Theta_hat (n,)."""
        norm: NDArray[np.float64] = np.sqrt(np.einsum("ijk,ijk->i", self.theta, self.theta))
        return norm

    def gain_deviation(self) -> NDArray[np.float64]:
        """Frobenius norm of Theta_hat - Theta0 (n,): 0 for the fixed-gain baseline."""
        norm: NDArray[np.float64] = np.sqrt(np.einsum("ijk,ijk->i", self._dev, self._dev))
        return norm

    def error_norm(self) -> NDArray[np.float64]:
        """Euclidean norm of the tracking error e = x - xm (n,)."""
        norm: NDArray[np.float64] = np.sqrt(np.einsum("ij,ij->i", self.error, self.error))
        return norm
