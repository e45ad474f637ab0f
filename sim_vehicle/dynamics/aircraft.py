"""The paper's linear aircraft model (Liu et al., ICUAS 2015, Sec. IV, eq 4).

State ``x = [u, alpha, q, theta, beta, p, r, phi]`` (perturbations from trim:
airspeed m/s, angle of attack rad, pitch rate rad/s, pitch rad; sideslip rad,
roll rate rad/s, yaw rate rad/s, bank rad), input
``[delta_e, delta_T, delta_a, delta_r]`` (elevator rad, throttle, aileron rad,
rudder rad). ``A = blockdiag(Af, Al)``, ``B = blockdiag(Bf, Bl)`` with the
printed values, except the lateral row 4, printed ``[0 0 1 0]`` (phi' = r) and
corrected to ``phi' = p`` (docs/equations.md). The printed ``C`` is not
needed by the state-feedback controller and is not reproduced.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from mavlayer.flight import GRAVITY_MPS2

STATE_NAMES: tuple[str, ...] = ("u", "alpha", "q", "theta", "beta", "p", "r", "phi")
"""Names of the 8 states, in order (perturbations from trim)."""

N_STATES = 8
N_INPUTS = 4

# State indices, for readable code elsewhere.
IDX_U, IDX_ALPHA, IDX_Q, IDX_THETA, IDX_BETA, IDX_P, IDX_R, IDX_PHI = range(8)
# Input indices, in the paper's order; their names (and MAV_CMD_INJECT_FAILURE instances
# 1..4) are mavlayer.profile.ACTUATOR_NAMES, kept there with the MAVLink profile.
IDX_ELEVATOR, IDX_THROTTLE, IDX_AILERON, IDX_RUDDER = range(4)
TRACKED_STATES: tuple[int, ...] = (IDX_U, IDX_THETA, IDX_BETA, IDX_PHI)
"""States tracked by the reference r = [u_ref, theta_ref, beta_ref, phi_ref]."""


_AF = (
    (-0.0334, -2.977, 0.0, -9.81),
    (-0.0016, -4.133, 0.98, 0.0),
    (0.0077, -140.2, -4.435, 0.0),
    (0.0, 0.0, 1.0, 0.0),
)
_AL = (
    (-0.732, -0.0143, -0.996, 0.0706),
    (-893.0, -9.059, 2.044, 0.0),
    (101.673, 0.0186, -1.283, 0.0),
    # Printed [0 0 1 0]; corrected (docs/equations.md): phi' = p.
    (0.0, 1.0, 0.0, 0.0),
)
_BF = (
    (-1.075, -0.2453),
    (0.347, -4.133),
    (-140.22, 0.0),
    (0.0, 0.0),
)
_BL = (
    (0.0, 0.244),
    (328.653, 308.498),
    (47.528, 102.891),
    (0.0, 0.0),
)


def _blockdiag(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    out = np.zeros((a.shape[0] + b.shape[0], a.shape[1] + b.shape[1]))
    out[: a.shape[0], : a.shape[1]] = a
    out[a.shape[0] :, a.shape[1] :] = b
    return out


def paper_state_matrix() -> NDArray[np.float64]:
    """A = blockdiag(Af, Al) of Sec. IV (eq 4), lateral row 4 corrected."""
    return _blockdiag(np.array(_AF), np.array(_AL))


def paper_input_matrix() -> NDArray[np.float64]:
    """B = blockdiag(Bf, Bl) of Sec. IV (eq 4)."""
    return _blockdiag(np.array(_BF), np.array(_BL))


@dataclass(frozen=True)
class AircraftModel:
    """The linear attitude/airspeed model x' = A x + B u (eq 4) and its trim."""

    trim_speed_mps: float = 10.0
    """Trim airspeed V_trim, m/s: the airspeed is V_trim + u (paper scenario: 10 m/s)."""
    gravity_mps2: float = GRAVITY_MPS2
    """Gravity g used by the coordinated turn psi' = g tan(phi) / v (eq 1)."""
    a: NDArray[np.float64] = field(default_factory=paper_state_matrix, repr=False)
    """State matrix A (8 x 8)."""
    b: NDArray[np.float64] = field(default_factory=paper_input_matrix, repr=False)
    """Input matrix B (8 x 4)."""

    def __post_init__(self) -> None:
        if not (np.isfinite(self.trim_speed_mps) and self.trim_speed_mps > 0.0):
            raise ValueError(f"trim_speed_mps must be positive, got {self.trim_speed_mps}")
        if not (np.isfinite(self.gravity_mps2) and self.gravity_mps2 > 0.0):
            raise ValueError(f"gravity_mps2 must be positive, got {self.gravity_mps2}")
        if self.a.shape != (N_STATES, N_STATES) or self.b.shape != (N_STATES, N_INPUTS):
            raise ValueError("A must be 8 x 8 and B 8 x 4")
        # Keep the matrices immutable, like the dataclass around them.
        self.a.setflags(write=False)
        self.b.setflags(write=False)
