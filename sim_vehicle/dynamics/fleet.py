"""``Fleet``: n simulated fixed-wing UAVs as arrays, stepped together.

One inner step (``dt_s``, default 100 Hz) per call of :meth:`Fleet.step`:

1. the reference ``r`` (guidance.py) moves through its prefilter;
2. the MRAC (mrac.py, eq 16-18) adapts and computes the command ``v``;
3. actuator limits and stuck faults give the actual input ``u`` (eq 5);
4. the exact ZOH plant (discretize.py) advances the 8 states (eq 4/6);
5. the kinematics (kinematics.py, eq 1) advance position and heading.

All of it is vectorised over the vehicle axis; see docs/architecture.md for the
API. For speed on small fleets (numpy's per-call overhead dominates at n = 1)
the state of each vehicle is one stacked row ``[xm, x, r, 1, u]`` (25): the
MRAC regressor ``w = [x, r, 1]`` is a view of it and one stacked product (a
BLAS gemv per vehicle, so results do not depend on n) advances the reference
model and the plant together, ``[xm, x][k+1] = [xm, x, r, 1, u][k] M``.
Fleets of up to ``SCALAR_MAX_N`` vehicles do the kinematics on Python floats.

A vehicle whose linear state leaves the model's validity envelope
(``departure_*`` settings; e.g. a stuck elevator) is latched ``departed``:
its state and position are frozen from then on, so numbers stay finite.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from mavlayer.flight import GRAVITY_MPS2
from sim_vehicle.dynamics.aircraft import (
    IDX_ALPHA,
    IDX_BETA,
    IDX_P,
    IDX_PHI,
    IDX_Q,
    IDX_R,
    IDX_THETA,
    IDX_U,
    N_INPUTS,
    N_STATES,
    AircraftModel,
)
from sim_vehicle.dynamics.faults import ActuatorLimits, apply_limits_and_faults
from sim_vehicle.dynamics.guidance import (
    GuidanceLimits,
    attitude_reference,
    prefilter_coefficient,
    velocity_reference,
    velocity_reference_scalar,
)
from sim_vehicle.dynamics.kinematics import (
    advance_arc,
    advance_arc_scalar,
    turn_rate_rps,
    turn_rate_scalar,
    wrap_heading,
)
from sim_vehicle.dynamics.mrac import SCALAR_MAX_N, BatchedMrac, MracConfig, vec_mat
from sim_vehicle.dynamics.nominal import (
    BRYSON_MAX_INPUTS,
    BRYSON_MAX_STATES,
    LYAPUNOV_Q_IDENTITY,
    design_nominal,
)

_DEG = math.pi / 180.0
_G = TypeVar("_G", bound=np.generic)
# Columns of the stacked per-vehicle row [xm, x, r, 1, u].
_XM = slice(0, N_STATES)
_X = slice(N_STATES, 2 * N_STATES)
_R = slice(2 * N_STATES, 2 * N_STATES + 4)
_ONE = 2 * N_STATES + 4
_U = slice(_ONE + 1, _ONE + 1 + N_INPUTS)
_W = slice(N_STATES, _ONE + 1)
_ROW = _ONE + 1 + N_INPUTS
_NEXT = 2 * N_STATES


@dataclass(frozen=True)
class VehicleConfig:
    """Configuration shared by every vehicle of a fleet."""

    trim_speed_mps: float = 10.0
    """Trim airspeed V_trim, m/s (paper scenario: 10 m/s)."""
    inner_rate_hz: float = 100.0
    """Inner-loop (physics + MRAC) rate, Hz; at least 100."""
    gravity_mps2: float = GRAVITY_MPS2
    """Gravity, m/s^2."""
    min_speed_factor: float = 0.5
    """Lowest speed command as a multiple of trim."""
    max_speed_factor: float = 2.0
    """Highest speed command as a multiple of trim."""
    max_bank_rad: float = 60.0 * _DEG
    """Bank command limit, radians."""
    surface_limit_rad: float = 25.0 * _DEG
    """Elevator, aileron and rudder command limit (symmetric), radians."""
    throttle_min: float = -0.5
    """Lowest throttle command (perturbation from trim, model units)."""
    throttle_max: float = 0.5
    """Highest throttle command (perturbation from trim, model units)."""
    stuck_limit_rad: float = 45.0 * _DEG
    """Largest magnitude a surface may be stuck at (mechanical range), radians."""
    prefilter_s: float = 0.1
    """Time constant of the reference prefilter, seconds (0 = none)."""
    adaptive: bool = True
    """Whether vehicles start with the MRAC on (else the fixed-gain baseline)."""
    mrac_gamma: float = 20.0
    """MRAC adaptation gain (normalised gradient)."""
    mrac_gamma_reference: float | None = None
    """MRAC adaptation gain of the feedforward Kad1 (None = mrac_gamma)."""
    mrac_gamma_bias: float | None = None
    """MRAC adaptation gain of the bias Kad2 (None = mrac_gamma)."""
    mrac_max_deviation: float = 4.0
    """MRAC projection bound on |Theta - Theta0|_F."""
    mrac_dead_zone: float = 1e-3
    """MRAC dead zone on |e|."""
    lqr_max_states: tuple[float, ...] = BRYSON_MAX_STATES
    """Bryson maximum states for the nominal LQR."""
    lqr_max_inputs: tuple[float, ...] = BRYSON_MAX_INPUTS
    """Bryson maximum inputs for the nominal LQR."""
    mrac_lyapunov_q: tuple[float, ...] = LYAPUNOV_Q_IDENTITY
    """Diagonal of Q in the Lyapunov equation for P (eq 18)."""
    departure_angle_rad: float = 80.0 * _DEG
    """Bank or pitch beyond this leaves the linear model's envelope."""
    departure_aero_angle_rad: float = 30.0 * _DEG
    """Angle of attack or sideslip perturbation beyond this leaves the envelope."""
    departure_rate_rps: float = 20.0
    """Body rate beyond this leaves the envelope."""

    def __post_init__(self) -> None:
        if not (np.isfinite(self.inner_rate_hz) and self.inner_rate_hz >= 100.0):
            raise ValueError(f"inner_rate_hz must be >= 100, got {self.inner_rate_hz}")
        if not (0.0 < self.min_speed_factor <= 1.0 <= self.max_speed_factor):
            raise ValueError("need 0 < min_speed_factor <= 1 <= max_speed_factor")
        if not (0.0 < self.surface_limit_rad <= self.stuck_limit_rad < math.pi / 2):
            raise ValueError("need 0 < surface_limit_rad <= stuck_limit_rad < pi/2")
        if not self.throttle_min < 0.0 < self.throttle_max:
            raise ValueError("need throttle_min < 0 < throttle_max (perturbation from trim)")
        for name in ("departure_angle_rad", "departure_aero_angle_rad", "departure_rate_rps"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"{name} must be positive")


@dataclass(frozen=True)
class InitialState:
    """Where and how one vehicle starts: trimmed, wings level unless ``bank_rad`` is given."""

    north_m: float = 0.0
    """Position north of home, m."""
    east_m: float = 0.0
    """Position east of home, m."""
    down_m: float = 0.0
    """Position below home, m (constant: the formation is 2-D)."""
    heading_rad: float = 0.0
    """Initial heading psi, radians from north toward east."""
    speed_mps: float | None = None
    """Initial airspeed, m/s (None = trim)."""
    bank_rad: float = 0.0
    """Initial (steady) bank, radians."""


@dataclass(frozen=True)
class MracStatus:
    """MRAC telemetry of one vehicle ("MRAC status")."""

    adaptive: bool
    """MRAC on (else fixed-gain baseline)."""
    gain_norm: float
    """|Theta_hat|_F."""
    gain_deviation: float
    """|Theta_hat - Theta0|_F (0 = nominal gains)."""
    at_bound: bool
    """Whether the projection bound is active."""
    tracking_error_norm: float
    """|x - xm|, the reference-model tracking error."""


class Fleet:
    """n vehicles as arrays (docs/architecture.md). Not thread-safe.

    About 40 members, on purpose: 20 methods (the commands, faults and MRAC
    switch per vehicle, :meth:`step` and its private stages) and 21 read-only
    properties that are views of the state arrays (``north_m``,
    ``bank_rad``, ...). The views are one job, reading the fleet, and stay on
    the class (not a separate state object) because the endpoint reads them
    for every vehicle at every telemetry step: a split would add an
    attribute hop to that path without separating two jobs.
    """

    def __init__(self, config: VehicleConfig, initial: Sequence[InitialState]) -> None:
        if len(initial) < 1:
            raise ValueError("a fleet needs at least one vehicle")
        self.config = config
        self.n = len(initial)
        self.dt_s = 1.0 / config.inner_rate_hz
        self._steps = 0
        self._model = self._design_model()
        self._design = design_nominal(
            self._model,
            self.dt_s,
            config.lqr_max_states,
            config.lqr_max_inputs,
            config.mrac_lyapunov_q,
        )
        self._guidance = self._guidance_limits()
        self._limits = self._actuator_limits()
        self._lower = np.asarray(self._limits.lower)
        self._upper = np.asarray(self._limits.upper)
        self._prefilter_a = prefilter_coefficient(config.prefilter_s, self.dt_s)
        self._min_speed = 0.1 * config.trim_speed_mps
        n = self.n

        for k, s0 in enumerate(initial):
            vals = (s0.north_m, s0.east_m, s0.down_m, s0.heading_rad, s0.bank_rad)
            if not all(math.isfinite(v) for v in vals) or (
                s0.speed_mps is not None and not math.isfinite(s0.speed_mps)
            ):
                raise ValueError(f"initial state {k} has non-finite values: {s0}")
        # Kinematic state, one row each: north, east, heading, speed, turn rate.
        self._kin = np.zeros((5, n))
        self._north, self._east, self._heading, self._speed, self._turn = self._kin
        self._north[:] = [s0.north_m for s0 in initial]
        self._east[:] = [s0.east_m for s0 in initial]
        self._down = np.array([s0.down_m for s0 in initial], dtype=float)
        self._heading[:] = [s0.heading_rad for s0 in initial]
        wrap_heading(self._heading)
        speeds = np.array(
            [config.trim_speed_mps if s0.speed_mps is None else s0.speed_mps for s0 in initial]
        )
        banks = np.array([s0.bank_rad for s0 in initial])

        # Stacked per-vehicle rows [xm, x, r, 1, u] and the fused update matrix M:
        # xm[k+1] = Am xm + Bm r (eq 14), x[k+1] = Ad x + Bd u (eq 6).
        d = self._design
        self._rows = np.zeros((n, _ROW))
        self._rows[:, _ONE] = 1.0
        self._xm = self._rows[:, _XM]
        self._x = self._rows[:, _X]
        self._r = self._rows[:, _R]
        self._actuator = self._rows[:, _U]
        self._w = self._rows[:, _W]
        self._state_next = self._rows[:, :_NEXT]
        self._fused = np.zeros((_ROW, _NEXT))
        self._fused[_XM, _XM] = d.am.T
        self._fused[_R, _XM] = d.bm.T
        self._fused[_X, _X] = d.ad.T
        self._fused[_U, _X] = d.bd.T
        self._next = np.zeros((n, _NEXT))
        self._x_next = self._next[:, _X]
        # Departure envelope per state (|x_j| <= limit; NaN fails too).
        env = np.empty(N_STATES)
        env[[IDX_THETA, IDX_PHI]] = config.departure_angle_rad
        env[[IDX_ALPHA, IDX_BETA]] = config.departure_aero_angle_rad
        env[[IDX_P, IDX_Q, IDX_R]] = config.departure_rate_rps
        env[IDX_U] = (config.max_speed_factor + 1.0) * config.trim_speed_mps
        self._envelope = env
        self._envelope_list = env.tolist()
        self._abs_next = np.zeros((n, N_STATES))
        self._inside = np.zeros((n, N_STATES), dtype=bool)
        self._small = n <= SCALAR_MAX_N

        self._r_cmd = attitude_reference(self._guidance, banks, speeds)
        self._r_cmd_in = np.zeros_like(self._r_cmd)  # (1 - a) r_cmd, the prefilter's input
        self._update_prefilter_input()
        self._r[:] = self._r_cmd
        self._x[:] = d.equilibrium(self._r)

        self._mrac = BatchedMrac(
            d,
            MracConfig(
                gamma=config.mrac_gamma,
                gamma_reference=config.mrac_gamma_reference,
                gamma_bias=config.mrac_gamma_bias,
                max_deviation=config.mrac_max_deviation,
                dead_zone=config.mrac_dead_zone,
            ),
            n,
            xm_buffer=self._xm,
        )
        self._mrac.adaptive[:] = config.adaptive
        for i in range(n):
            self._mrac.reset(i, self._x[i], self._r[i])

        self._fault_mask = np.zeros((n, N_INPUTS), dtype=bool)
        self._stuck = np.zeros((n, N_INPUTS))
        self._command = np.zeros((n, N_INPUTS))
        self._departed = np.zeros(n, dtype=bool)
        self._any_departed = False
        self._faulted = False
        # Initial command = the nominal control at the initial equilibrium.
        v0 = self._x @ d.k.T + self._r @ d.n.T
        apply_limits_and_faults(
            v0,
            self._lower,
            self._upper,
            self._fault_mask,
            self._stuck,
            self._command,
            self._actuator,
        )
        self._update_kinematic_outputs()

    # -- airframe hooks (the JSBSim airframe overrides them) ------------------------------------

    def _design_model(self) -> AircraftModel:
        """The linear model the nominal design is made on (and, here, the plant too)."""
        return AircraftModel(
            trim_speed_mps=self.config.trim_speed_mps, gravity_mps2=self.config.gravity_mps2
        )

    def _guidance_limits(self) -> GuidanceLimits:
        """Speed and bank limits of the setpoints."""
        config = self.config
        return GuidanceLimits(
            trim_speed_mps=config.trim_speed_mps,
            gravity_mps2=config.gravity_mps2,
            min_speed_mps=config.min_speed_factor * config.trim_speed_mps,
            max_speed_mps=config.max_speed_factor * config.trim_speed_mps,
            max_bank_rad=config.max_bank_rad,
        )

    def _actuator_limits(self) -> ActuatorLimits:
        """Command limits of the perturbation inputs u = [e, T, a, r]."""
        config = self.config
        s = config.surface_limit_rad
        return ActuatorLimits(
            lower=(-s, config.throttle_min, -s, -s), upper=(s, config.throttle_max, s, s)
        )

    def _update_prefilter_input(self, i: int | None = None) -> None:
        rows = slice(None) if i is None else i
        a = self._prefilter_a
        if a:
            self._r_cmd_in[rows] = (1.0 - a) * self._r_cmd[rows]
        else:
            self._r_cmd_in[rows] = self._r_cmd[rows]

    # -- commands -------------------------------------------------------------------------------

    def _index(self, i: int) -> int:
        if isinstance(i, bool) or not isinstance(i, int | np.integer) or not 0 <= i < self.n:
            raise IndexError(f"vehicle index {i!r} out of range 0..{self.n - 1}")
        return int(i)

    def command_velocity(self, i: int, speed_mps: float, turn_rate_rps: float) -> None:
        """Velocity setpoint: speed (limited) and turn rate via the coordinated-turn bank (limited).

        Raises ValueError on non-finite values; the previous command stays.
        """
        i = self._index(i)
        r0, r3 = velocity_reference_scalar(self._guidance, speed_mps, turn_rate_rps)
        self._r_cmd[i] = (r0, 0.0, 0.0, r3)
        # The prefilter's input (1 - a) r_cmd of this row, on floats: the same products as
        # _update_prefilter_input's (one IEEE multiply each), one assignment.
        a = self._prefilter_a
        if a:
            c = 1.0 - a
            self._r_cmd_in[i] = (c * r0, c * 0.0, c * 0.0, c * r3)
        else:
            self._r_cmd_in[i] = (r0, 0.0, 0.0, r3)

    def command_attitude(self, i: int, bank_rad: float, speed_mps: float) -> None:
        """Porting profile: bank and speed setpoints (both limited). ValueError on NaN/inf."""
        i = self._index(i)
        self._r_cmd[i] = attitude_reference(self._guidance, bank_rad, speed_mps)
        self._update_prefilter_input(i)

    def command_velocity_all(
        self, speed_mps: NDArray[np.float64], turn_rate_rps: NDArray[np.float64]
    ) -> None:
        """Velocity setpoints for every vehicle at once ((n,) arrays). ValueError on NaN/inf."""
        speed = np.asarray(speed_mps, dtype=float)
        omega = np.asarray(turn_rate_rps, dtype=float)
        if speed.shape != (self.n,) or omega.shape != (self.n,):
            raise ValueError(f"need ({self.n},) arrays, got {speed.shape} and {omega.shape}")
        self._r_cmd[:] = velocity_reference(self._guidance, speed, omega)
        self._update_prefilter_input()

    def command_altitude(self, i: int, down_m: float) -> None:
        """Altitude setpoint (position below home, m): the linear airframe keeps its altitude
        (eq 1 is 2-D), so this only checks the arguments. ValueError on NaN/inf."""
        self._index(i)
        if not math.isfinite(down_m):
            raise ValueError(f"down_m must be finite, got {down_m}")

    def inject_fault(self, i: int, actuator: int, stuck_rad: float | None = None) -> None:
        """Stick ``actuator`` (0..3 = e, T, a, r) of vehicle ``i`` (eq 5).

        ``stuck_rad`` None sticks it at its current deflection. Surfaces may be
        stuck up to ``stuck_limit_rad``, the throttle within its range.
        """
        i = self._index(i)
        j = self._actuator_index(actuator)
        value = float(self._actuator[i, j]) if stuck_rad is None else float(stuck_rad)
        if not math.isfinite(value):
            raise ValueError(f"stuck value must be finite, got {stuck_rad}")
        if j == 1:
            if not self.config.throttle_min <= value <= self.config.throttle_max:
                raise ValueError(f"stuck throttle {value} outside its range")
        elif abs(value) > self.config.stuck_limit_rad:
            raise ValueError(
                f"stuck deflection {value} rad beyond +/-{self.config.stuck_limit_rad}"
            )
        self._stuck[i, j] = value
        self._fault_mask[i, j] = True
        self._faulted = True

    def clear_fault(self, i: int, actuator: int) -> None:
        """Free ``actuator`` of vehicle ``i`` again."""
        i = self._index(i)
        j = self._actuator_index(actuator)
        self._fault_mask[i, j] = False
        self._stuck[i, j] = 0.0
        self._faulted = bool(self._fault_mask.any())

    @staticmethod
    def _actuator_index(actuator: int) -> int:
        if isinstance(actuator, bool) or not isinstance(actuator, int | np.integer):
            raise ValueError(f"actuator must be an int 0..3, got {actuator!r}")
        if not 0 <= actuator < N_INPUTS:
            raise ValueError(f"actuator must be 0..3 (e, T, a, r), got {actuator}")
        return int(actuator)

    def set_adaptive(self, i: int, on: bool) -> None:
        """MRAC (True) or fixed-gain baseline (False) for vehicle ``i``.

        Either way the gains restart from the nominal design and the reference
        model restarts on the current state.
        """
        i = self._index(i)
        self._mrac.adaptive[i] = bool(on)
        self._mrac.reset(i, self._x[i], self._r[i])

    def mrac_status(self, i: int) -> MracStatus:
        """Gains' norms and tracking error of vehicle ``i``."""
        i = self._index(i)
        dev = float(self._mrac.gain_deviation()[i])
        return MracStatus(
            adaptive=bool(self._mrac.adaptive[i]),
            gain_norm=float(self._mrac.gain_norm()[i]),
            gain_deviation=dev,
            at_bound=dev >= self._mrac.config.max_deviation * (1 - 1e-9),
            tracking_error_norm=float(self._mrac.error_norm()[i]),
        )

    # -- stepping -------------------------------------------------------------------------------

    def step(self) -> None:
        """Advance every vehicle by ``dt_s``."""
        self._inner_command()
        # Reference model (eq 14) and exact ZOH plant (eq 6) in one product.
        vec_mat(self._rows, self._fused, self._next)
        if self._small:
            x_next = self._x_next.tolist()
            if self._any_departed or self._leaves_envelope_scalar(x_next):
                self._latch_departures()
                x_next = self._x_next.tolist()
        elif self._any_departed or self._leaves_envelope(self._x_next):
            self._latch_departures()
        np.copyto(self._mrac.w_prev, self._w)
        np.copyto(self._state_next, self._next)
        if self._small:
            self._advance_kinematics_scalar(x_next)
        else:
            self._advance_kinematics()
        self._steps += 1

    def _inner_command(self) -> None:
        """Prefilter r, adapt and command (eq 16-18), limits and faults (eq 5): u in the rows."""
        # Reference prefilter: r = a r + (1 - a) r_cmd.
        if self._prefilter_a:
            np.multiply(self._r, self._prefilter_a, out=self._r)
            np.add(self._r, self._r_cmd_in, out=self._r)
        else:
            np.copyto(self._r, self._r_cmd_in)
        # MRAC (eq 16-18): adapt on e = x - xm with w_prev, then v = Theta w.
        mrac = self._mrac
        np.subtract(self._x, self._xm, out=mrac.error)
        mrac.adapt()
        v = mrac.command(self._w)
        apply_limits_and_faults(
            v,
            self._lower,
            self._upper,
            self._fault_mask,
            self._stuck,
            self._command,
            self._actuator,
            self._faulted,
        )

    def _advance_kinematics(self) -> None:
        speed1 = self._model.trim_speed_mps + self._x[:, IDX_U]
        turn1 = turn_rate_rps(
            speed1, self._x[:, IDX_PHI], self._model.gravity_mps2, self._min_speed
        )
        advance_arc(
            self._north,
            self._east,
            self._heading,
            0.5 * (self._speed + speed1),
            0.5 * (self._turn + turn1),
            self.dt_s,
            ~self._departed if self._any_departed else None,
        )
        self._speed[:] = speed1
        self._turn[:] = turn1

    def _advance_kinematics_scalar(self, x_new: list[list[float]]) -> None:
        """Same as :meth:`_advance_kinematics` on floats, one vehicle at a time."""
        trim = self._model.trim_speed_mps
        g = self._model.gravity_mps2
        dt = self.dt_s
        north, east, heading, speed, turn = self._kin.tolist()
        departed = self._departed.tolist() if self._any_departed else None
        for i, x in enumerate(x_new):
            speed1 = trim + x[IDX_U]
            turn1 = turn_rate_scalar(speed1, x[IDX_PHI], g, self._min_speed)
            n_i, e_i, psi_i = north[i], east[i], heading[i]
            if departed is None or not departed[i]:
                n_i, e_i, psi_i = advance_arc_scalar(
                    n_i, e_i, psi_i, 0.5 * (speed[i] + speed1), 0.5 * (turn[i] + turn1), dt
                )
            self._kin[:, i] = (n_i, e_i, psi_i, speed1, turn1)

    def _leaves_envelope_scalar(self, x: list[list[float]]) -> bool:
        envelope = self._envelope_list
        for row in x:
            for value, limit in zip(row, envelope, strict=True):
                if not abs(value) <= limit:  # NaN fails too
                    return True
        return False

    def _leaves_envelope(self, x: NDArray[np.float64]) -> bool:
        np.absolute(x, out=self._abs_next)
        np.less_equal(self._abs_next, self._envelope, out=self._inside)
        return not self._inside.all()

    def _latch_departures(self) -> None:
        x = self._x_next
        out = ~np.all(np.abs(x) <= self._envelope, axis=1)
        self._departed |= out
        self._any_departed = bool(self._departed.any())
        # Departed vehicles keep their last in-envelope state.
        x[self._departed] = self._x[self._departed]
        self._mrac.adaptive[self._departed] = False

    def _update_kinematic_outputs(self) -> None:
        self._speed[:] = self._model.trim_speed_mps + self._x[:, IDX_U]
        self._turn[:] = turn_rate_rps(
            self._speed, self._x[:, IDX_PHI], self._model.gravity_mps2, self._min_speed
        )

    # -- read-only views ------------------------------------------------------------------------

    @staticmethod
    def _ro(a: NDArray[_G]) -> NDArray[_G]:
        view = a.view()
        view.setflags(write=False)
        return view

    @property
    def time_s(self) -> float:
        """Simulation time, seconds (steps x dt_s, no accumulated round-off)."""
        return self._steps * self.dt_s

    @property
    def steps(self) -> int:
        """Number of inner steps taken."""
        return self._steps

    @property
    def north_m(self) -> NDArray[np.float64]:
        """(n,) north of home, m."""
        return self._ro(self._north)

    @property
    def east_m(self) -> NDArray[np.float64]:
        """(n,) east of home, m."""
        return self._ro(self._east)

    @property
    def down_m(self) -> NDArray[np.float64]:
        """(n,) below home, m."""
        return self._ro(self._down)

    @property
    def heading_rad(self) -> NDArray[np.float64]:
        """(n,) heading psi in [-pi, pi), radians from north toward east."""
        return self._ro(self._heading)

    @property
    def airspeed_mps(self) -> NDArray[np.float64]:
        """(n,) airspeed V_trim + u, m/s (no wind: also the ground speed)."""
        return self._ro(self._speed)

    @property
    def bank_rad(self) -> NDArray[np.float64]:
        """(n,) bank phi, radians, positive right wing down."""
        return self._ro(self._x[:, IDX_PHI])

    @property
    def pitch_rad(self) -> NDArray[np.float64]:
        """(n,) pitch theta (trim pitch taken as 0), radians."""
        return self._ro(self._x[:, IDX_THETA])

    @property
    def roll_rate_rps(self) -> NDArray[np.float64]:
        """(n,) body roll rate p, rad/s."""
        return self._ro(self._x[:, IDX_P])

    @property
    def pitch_rate_rps(self) -> NDArray[np.float64]:
        """(n,) body pitch rate q, rad/s."""
        return self._ro(self._x[:, IDX_Q])

    @property
    def yaw_rate_rps(self) -> NDArray[np.float64]:
        """(n,) body yaw rate: the coordinated turn's psi' cos(phi) plus the perturbation r."""
        return self._ro(self._turn * np.cos(self._x[:, IDX_PHI]) + self._x[:, IDX_R])

    @property
    def turn_rate_rps(self) -> NDArray[np.float64]:
        """(n,) turn rate psi' = g tan(phi) / v, rad/s (eq 1)."""
        return self._ro(self._turn)

    @property
    def state(self) -> NDArray[np.float64]:
        """(n, 8) linear state x = [u, alpha, q, theta, beta, p, r, phi]."""
        return self._ro(self._x)

    @property
    def reference(self) -> NDArray[np.float64]:
        """(n, 4) current (prefiltered) reference r = [u_ref, theta_ref, beta_ref, phi_ref]."""
        return self._ro(self._r)

    @property
    def actuator_rad(self) -> NDArray[np.float64]:
        """(n, 4) actual inputs u after limits and faults (eq 5): e, T, a, r."""
        return self._ro(self._actuator)

    @property
    def command_rad(self) -> NDArray[np.float64]:
        """(n, 4) MRAC command v after limits, before faults: e, T, a, r."""
        return self._ro(self._command)

    @property
    def fault_mask(self) -> NDArray[np.bool_]:
        """(n, 4) True where an actuator is stuck."""
        return self._ro(self._fault_mask)

    @property
    def adaptive(self) -> NDArray[np.bool_]:
        """(n,) True where the MRAC adapts (False = fixed-gain baseline)."""
        return self._ro(self._mrac.adaptive)

    @property
    def departed(self) -> NDArray[np.bool_]:
        """(n,) True once a vehicle left the linear model's envelope (latched, frozen)."""
        return self._ro(self._departed)

    @property
    def crashed(self) -> NDArray[np.bool_]:
        """(n,) True once a vehicle reached the ground (latched; never on the linear airframe)."""
        return self._ro(np.zeros(self.n, dtype=bool))

    @property
    def airframe(self) -> str:
        """The airframe name: "linear" (the paper's model) or "jsbsim:MODEL"."""
        return "linear"

    def airframe_of(self, i: int) -> str:
        """The airframe name of vehicle ``i`` (every vehicle of this fleet flies the same)."""
        self._index(i)
        return self.airframe

    @property
    def speed_range_mps(self) -> tuple[float, float]:
        """(lowest, highest) speed command, m/s (setpoints are limited to it)."""
        return (self._guidance.min_speed_mps, self._guidance.max_speed_mps)

    @property
    def yaw_rad(self) -> NDArray[np.float64]:
        """(n,) body yaw (attitude psi) in [-pi, pi): the course, no sideslip in eq 1."""
        return self.heading_rad

    @property
    def velocity_north_mps(self) -> NDArray[np.float64]:
        """(n,) ground velocity north, m/s (eq 1: v cos psi)."""
        return self._ro(self._speed * np.cos(self._heading))

    @property
    def velocity_east_mps(self) -> NDArray[np.float64]:
        """(n,) ground velocity east, m/s (eq 1: v sin psi)."""
        return self._ro(self._speed * np.sin(self._heading))

    @property
    def climb_mps(self) -> NDArray[np.float64]:
        """(n,) rate of climb, m/s (0: the linear airframe flies at constant altitude)."""
        return self._ro(np.zeros(self.n))

    @property
    def throttle_norm(self) -> NDArray[np.float64]:
        """(n,) throttle shown 0..1: the linear model has no absolute throttle, so 0.5 plus
        the perturbation over its half range (0.5), as VFR_HUD reports it."""
        return self._ro(np.clip(0.5 + self._actuator[:, 1], 0.0, 1.0))

    @property
    def mrac_gain_norm(self) -> NDArray[np.float64]:
        """(n,) |Theta_hat - Theta0|_F, the adaptive gains' distance from nominal."""
        return self._mrac.gain_deviation()

    @property
    def mrac_error_norm(self) -> NDArray[np.float64]:
        """(n,) |x - xm|, the reference-model tracking error."""
        return self._mrac.error_norm()
