"""One JSBSim airframe: load, trim, linearise to the paper's 8 states, step.

The nonlinear plant behind the inner loop (airframe ``jsbsim:MODEL``). A model
is looked up first in this package's ``aircraft_data`` (``small-uav``, the
Aerosonde of Beard & McLain 2012, see tools/make_small_uav.py), then in the
aircraft data shipped with the ``jsbsim`` package (``c172p``, ...).

Controls. The inner loop's input is ``[delta_e, delta_T, delta_a, delta_r]``
(surfaces in radians, throttle normalised 0..1), JSBSim's is the FCS's
normalised commands ``fcs/*-cmd-norm``. The map between them is probed from
the model's FCS at load time (:class:`SurfaceMap`, piecewise linear, a plain
scale for ``small-uav``); surface positions are read back from
``fcs/elevator-pos-rad``, ``fcs/left-aileron-pos-rad`` and ``fcs/rudder-pos-rad``.

Trim (:func:`trim`). JSBSim's own ``FGTrim`` marches the engines to a steady
state with 0.5 s steps (``FGPropulsion::GetSteadyState``), which diverges for
a small electric propeller (rotor inertia 0.002 kg m^2, RPM time constant
about 0.4 s). The trim is therefore a Newton iteration here: straight, level,
wings-level flight at a given true airspeed and altitude; unknowns angle of
attack, sideslip, throttle, elevator, aileron and rudder; residuals the six
body accelerations ``u', v', w', p', q', r'`` read from JSBSim's own force and
moment build-up (``run_ic``, no integration). The engine state (propeller
RPM) is brought to its equilibrium for each evaluated flight condition by
time-marching the engine alone at a stable step (the airframe is reset to the
condition after every step), i.e. it is residualised.

Linearisation (:func:`linearise`). ``FGLinearization`` did not return on
small-uav (over 90 s at its trim; on c172p it takes under a second), and it
works in feet and normalised commands with the engine RPM, altitude and
position as states. The linearisation is therefore done here by central
finite differences on JSBSim's accelerations, in the paper's states and units
(docs/equations.md, "Inner loop: aircraft model"):
``x = [u, alpha, q, theta, beta, p, r, phi]`` with ``u`` the true-airspeed
perturbation, rates turn-compensated (``r~ = r - w_c cos(phi) cos(theta)``,
``q~ = q - w_c sin(phi) cos(theta)``, ``p~ = p + w_c sin(theta)``,
``w_c = g tan(phi) / V``: the body rates of a coordinated level turn, so that
a coordinated turn is an equilibrium of the state, as the paper's linear
model assumes), input ``[delta_e, delta_T, delta_a, delta_r]``, the engine
residualised (quasi-steady thrust). The paper's structure is then imposed:
the longitudinal-lateral cross blocks (from the propeller torque and the
gyroscopic couple; reported in :attr:`Linearisation.dropped_coupling`) are
zeroed, ``A = blockdiag(Af, Al)``, ``B = blockdiag(Bf, Bl)``.

JSBSim prints a banner and load messages on stdout; a logger bridge sends
them to :mod:`logging` instead (``sim-vehicle`` keeps stdout for its port
lines).
"""

from __future__ import annotations

import functools
import logging
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import jsbsim
import numpy as np
from numpy.typing import NDArray

from mavlayer.flight import GRAVITY_MPS2
from sim_vehicle.dynamics.aircraft import N_INPUTS, N_STATES
from sim_vehicle.dynamics.airframe import AirframeError
from sim_vehicle.dynamics.weather import TURBULENCE_MODELS, Weather

LOG = logging.getLogger("sim_vehicle.jsbsim")

FT_M = 0.3048
"""Metres per foot (JSBSim works in feet)."""
DATA_ROOT = Path(__file__).resolve().parent / "aircraft_data"
"""This package's JSBSim root (aircraft/, engine/)."""
MODEL_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
"""What a model name may look like (a directory name under aircraft/)."""

SURFACES: tuple[tuple[str, str], ...] = (
    ("fcs/elevator-cmd-norm", "fcs/elevator-pos-rad"),
    ("fcs/aileron-cmd-norm", "fcs/left-aileron-pos-rad"),
    ("fcs/rudder-cmd-norm", "fcs/rudder-pos-rad"),
)
"""(command, position) properties of elevator, aileron, rudder."""
THROTTLE_CMD = "fcs/throttle-cmd-norm"
TRIM_CMDS = ("fcs/pitch-trim-cmd-norm", "fcs/roll-trim-cmd-norm", "fcs/yaw-trim-cmd-norm")

# Order of the values :meth:`JsbsimAircraft.step` returns.
OUTPUTS: tuple[str, ...] = (
    "velocities/vt-fps",
    "aero/alpha-rad",
    "aero/beta-rad",
    "velocities/p-rad_sec",
    "velocities/q-rad_sec",
    "velocities/r-rad_sec",
    "attitude/phi-rad",
    "attitude/theta-rad",
    "attitude/psi-rad",
    "velocities/v-north-fps",
    "velocities/v-east-fps",
    "velocities/v-down-fps",
    "position/h-sl-ft",
    "velocities/psidot-rad_sec",
)
(
    OUT_VT,
    OUT_ALPHA,
    OUT_BETA,
    OUT_P,
    OUT_Q,
    OUT_R,
    OUT_PHI,
    OUT_THETA,
    OUT_PSI,
    OUT_VN,
    OUT_VE,
    OUT_VD,
    OUT_H_SL,
    OUT_PSIDOT,
) = range(len(OUTPUTS))


class _LogBridge(jsbsim.FGLogger):
    """JSBSim's messages -> :mod:`logging` (never stdout)."""

    def __init__(self) -> None:
        super().__init__()
        self._parts: list[str] = []

    def set_level(self, level: object) -> None:
        self._parts = []

    def file_location(self, filename: str, line: int) -> None:
        self._parts.append(f"{filename}:{line}: ")

    def message(self, message: str) -> None:
        self._parts.append(message)

    def format(self, fmt: object) -> None:
        pass

    def flush(self) -> None:
        text = "".join(self._parts).strip()
        self._parts = []
        if text:
            LOG.debug("%s", text)


@functools.cache
def _install_logger() -> None:
    jsbsim.set_logger(_LogBridge())


def available_models() -> tuple[str, ...]:
    """Every model name ``jsbsim:NAME`` accepts (this package's first, then jsbsim's)."""
    names: list[str] = []
    for root in (DATA_ROOT, Path(jsbsim.get_default_root_dir())):
        aircraft = root / "aircraft"
        if aircraft.is_dir():
            for d in sorted(aircraft.iterdir()):
                if (d / f"{d.name}.xml").is_file() and d.name not in names:
                    names.append(d.name)
    return tuple(names)


def model_root(model: str) -> Path:
    """The JSBSim root directory that holds ``model``; AirframeError if none does."""
    if not MODEL_NAME.fullmatch(model):
        raise AirframeError(f"bad JSBSim model name {model!r}")
    for root in (DATA_ROOT, Path(jsbsim.get_default_root_dir())):
        if (root / "aircraft" / model / f"{model}.xml").is_file():
            return root
    known = ", ".join(available_models()[:12])
    raise AirframeError(f"unknown JSBSim model {model!r} (known: {known}, ...)")


def new_exec(model: str, dt_s: float) -> jsbsim.FGFDMExec:
    """A fresh FGFDMExec with ``model`` loaded, integration step ``dt_s``, quiet."""
    root = model_root(model)
    _install_logger()
    fdm = jsbsim.FGFDMExec(str(root))
    fdm.set_debug_level(0)
    try:
        ok = fdm.load_model(model)
    except Exception as exc:  # JSBSim raises plain RuntimeError/BaseError
        raise AirframeError(f"JSBSim cannot load {model!r}: {exc}") from exc
    if not ok:
        raise AirframeError(f"JSBSim cannot load {model!r}")
    fdm.disable_output()
    fdm.set_dt(dt_s)
    # Constant mass: the trim, the linearisation and the flight see the same aircraft.
    fdm["propulsion/fuel_freeze"] = 1.0
    return fdm


@dataclass(frozen=True)
class SurfaceMap:
    """FCS map of one surface: normalised command -> position (rad), piecewise linear."""

    command: str
    """Command property (``fcs/*-cmd-norm``)."""
    position: str
    """Position property (``fcs/*-pos-rad``)."""
    norm: tuple[float, ...]
    """Sampled commands, increasing (-1 .. 1)."""
    rad: tuple[float, ...]
    """Positions at those commands, strictly increasing."""

    def __post_init__(self) -> None:
        if len(self.norm) != len(self.rad) or len(self.norm) < 2:
            raise ValueError("need matching samples")
        if not all(b > a for a, b in zip(self.rad, self.rad[1:], strict=False)):
            raise AirframeError(
                f"{self.position} does not increase with {self.command} (samples {self.rad})"
            )

    @property
    def lower_rad(self) -> float:
        """Smallest position the FCS can command, rad."""
        return self.rad[0]

    @property
    def upper_rad(self) -> float:
        """Largest position the FCS can command, rad."""
        return self.rad[-1]

    def to_norm(self, rad: float) -> float:
        """Command that puts the surface at ``rad`` (clipped to the FCS range)."""
        xs, ys = self.rad, self.norm
        if rad <= xs[0]:
            return ys[0]
        for k in range(1, len(xs)):
            if rad <= xs[k]:
                f = (rad - xs[k - 1]) / (xs[k] - xs[k - 1])
                return ys[k - 1] + f * (ys[k] - ys[k - 1])
        return ys[-1]

    def slope_rad_per_norm(self, rad: float) -> float:
        """Local d(position)/d(command) at position ``rad`` (the segment's slope)."""
        xs, ys = self.rad, self.norm
        k = 1
        while k < len(xs) - 1 and rad > xs[k]:
            k += 1
        return (xs[k] - xs[k - 1]) / (ys[k] - ys[k - 1])

    def linear(self) -> tuple[float, float] | None:
        """(scale rad/norm, offset rad) if the map is one straight line, else None."""
        scale = (self.rad[-1] - self.rad[0]) / (self.norm[-1] - self.norm[0])
        offset = self.rad[0] - scale * self.norm[0]
        for n, r in zip(self.norm, self.rad, strict=True):
            if abs(offset + scale * n - r) > 1e-9:
                return None
        return scale, offset


def probe_surfaces(fdm: jsbsim.FGFDMExec) -> tuple[SurfaceMap, SurfaceMap, SurfaceMap]:
    """Sample each surface's FCS map (trims at 0, others at 0) with ``run_ic``."""
    for name in TRIM_CMDS:
        fdm[name] = 0.0
    samples = [-1.0 + 0.25 * k for k in range(9)]
    maps = []
    for cmd, pos in SURFACES:
        for other, _ in SURFACES:
            fdm[other] = 0.0
        rads = []
        for value in samples:
            fdm[cmd] = value
            fdm.run_ic()
            rads.append(float(fdm[pos]))
        fdm[cmd] = 0.0
        if rads[-1] < rads[0]:
            raise AirframeError(
                f"{pos} decreases with {cmd}: sign conventions of this model not supported"
            )
        # Collapse flat ends (a clipped FCS) so the map stays strictly increasing.
        norm_k, rad_k = [samples[0]], [rads[0]]
        for n, r in zip(samples[1:], rads[1:], strict=True):
            if r > rad_k[-1] + 1e-12:
                norm_k.append(n)
                rad_k.append(r)
        if len(rad_k) < 2:
            raise AirframeError(
                f"{pos} does not respond to {cmd} at start-up (an actuator with lag?)"
            )
        maps.append(SurfaceMap(cmd, pos, tuple(norm_k), tuple(rad_k)))
    return maps[0], maps[1], maps[2]


@dataclass(frozen=True)
class TrimPoint:
    """Straight, level, wings-level flight of one model at one speed and altitude."""

    model: str
    """JSBSim model name."""
    speed_mps: float
    """True airspeed V, m/s."""
    altitude_m: float
    """Altitude above sea level (= above the terrain, which is at 0), m."""
    alpha_rad: float
    """Angle of attack, rad."""
    beta_rad: float
    """Sideslip (propeller torque: wings level needs a little), rad."""
    theta_rad: float
    """Pitch (= alpha, level flight), rad."""
    elevator_rad: float
    """Elevator position, rad."""
    throttle: float
    """Throttle, normalised 0..1."""
    aileron_rad: float
    """Aileron position, rad."""
    rudder_rad: float
    """Rudder position, rad."""
    controls_norm: tuple[float, float, float, float]
    """The same four as FCS commands: elevator, throttle, aileron, rudder (norm)."""
    residual: float
    """Largest remaining body acceleration, m/s^2 or rad/s^2."""
    iterations: int
    """Newton iterations used."""


@dataclass(frozen=True)
class Linearisation:
    """The airframe linearised at a trim point, in the paper's states and inputs (eq 4)."""

    trim: TrimPoint
    """Where it was linearised."""
    a_full: NDArray[np.float64]
    """A (8 x 8) before the paper's structure is imposed."""
    b_full: NDArray[np.float64]
    """B (8 x 4) before the paper's structure is imposed."""
    a: NDArray[np.float64]
    """A = blockdiag(Af, Al) (8 x 8)."""
    b: NDArray[np.float64]
    """B = blockdiag(Bf, Bl) (8 x 4)."""
    dropped_coupling: float
    """Largest zeroed cross-block entry relative to the largest kept entry of its row."""


def settle_engine(fdm: jsbsim.FGFDMExec, from_rest: bool, max_steps: int = 4000) -> None:
    """Bring the engine (propeller RPM) to equilibrium at the initial condition of ``fdm``.

    The engine alone is marched in time: every step is followed by ``run_ic``,
    which puts the airframe back at the initial condition and keeps the RPM.
    From rest the throttle is ramped up over 100 steps of the real step (a
    propeller at 0 RPM sees an infinite torque otherwise), then steps of 0.1 s
    (stable for rotor time constants above 0.05 s) until the thrust is still.
    """
    fdm.run_ic()
    if from_rest:
        target = fdm[THROTTLE_CMD]
        for k in range(100):
            fdm[THROTTLE_CMD] = target * (k + 1) / 100.0
            fdm.run()
            fdm.run_ic()
    dt = fdm.get_delta_t()
    fdm.set_dt(0.1)
    try:
        last = fdm["forces/fbx-prop-lbs"]
        still = 0
        for _ in range(max_steps):
            fdm.run()
            fdm.run_ic()
            thrust = fdm["forces/fbx-prop-lbs"]
            if not math.isfinite(thrust):
                raise AirframeError(f"{fdm.get_model_name()}: engine diverged at start-up")
            if abs(thrust - last) <= 1e-11 * max(1.0, abs(thrust)):
                still += 1
                if still >= 3:
                    break
            else:
                still = 0
            last = thrust
    finally:
        fdm.set_dt(dt)
    fdm.run_ic()


class _Condition:
    """A dedicated FGFDMExec that evaluates body accelerations at given flight conditions."""

    def __init__(self, model: str, altitude_m: float) -> None:
        self.fdm = new_exec(model, 0.01)
        self.altitude_m = altitude_m
        fdm = self.fdm
        fdm["ic/h-sl-ft"] = altitude_m / FT_M
        fdm["ic/terrain-elevation-ft"] = 0.0
        fdm["ic/vt-fps"] = 20.0 / FT_M
        fdm["propulsion/set-running"] = -1
        for name in TRIM_CMDS:
            fdm[name] = 0.0
        fdm.run_ic()
        self.maps = surface_maps(model)
        self._settled = False

    def set_state(self, z: Sequence[float] | NDArray[np.float64], psi_rad: float = 0.0) -> None:
        """Initial condition from z = [Vt m/s, alpha, q, theta, beta, p, r, phi]."""
        vt, alpha, q, theta, beta, p, r, phi = z
        fdm = self.fdm
        fdm["ic/h-sl-ft"] = self.altitude_m / FT_M
        fdm["ic/phi-rad"] = phi
        fdm["ic/theta-rad"] = theta
        fdm["ic/psi-true-rad"] = psi_rad
        v_fps = vt / FT_M
        fdm["ic/u-fps"] = v_fps * math.cos(alpha) * math.cos(beta)
        fdm["ic/v-fps"] = v_fps * math.sin(beta)
        fdm["ic/w-fps"] = v_fps * math.sin(alpha) * math.cos(beta)
        fdm["ic/p-rad_sec"] = p
        fdm["ic/q-rad_sec"] = q
        fdm["ic/r-rad_sec"] = r

    def set_controls(self, norm: Sequence[float] | NDArray[np.float64]) -> None:
        """FCS commands elevator, throttle, aileron, rudder (norm)."""
        e, t, a, r = norm
        fdm = self.fdm
        fdm["fcs/elevator-cmd-norm"] = e
        fdm[THROTTLE_CMD] = t
        fdm["fcs/aileron-cmd-norm"] = a
        fdm["fcs/rudder-cmd-norm"] = r

    def settle_engine(self) -> None:
        """March the engine alone to equilibrium at the current condition (airframe reset)."""
        settle_engine(self.fdm, from_rest=not self._settled)
        self._settled = True

    def derivatives(
        self, z: Sequence[float] | NDArray[np.float64], norm: Sequence[float] | NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """dz/dt at z and controls (engine at equilibrium), z as in :meth:`set_state`."""
        self.set_state(z)
        self.set_controls(norm)
        self.settle_engine()
        fdm = self.fdm
        vt, alpha, q, theta, beta, p, r, phi = z
        v_fps = vt / FT_M
        u = v_fps * math.cos(alpha) * math.cos(beta)
        v = v_fps * math.sin(beta)
        w = v_fps * math.sin(alpha) * math.cos(beta)
        udot = fdm["accelerations/udot-ft_sec2"]
        vdot = fdm["accelerations/vdot-ft_sec2"]
        wdot = fdm["accelerations/wdot-ft_sec2"]
        vtdot = (u * udot + v * vdot + w * wdot) / v_fps
        alphadot = (u * wdot - w * udot) / (u * u + w * w)
        betadot = (v_fps * vdot - v * vtdot) / (v_fps * v_fps * math.cos(beta))
        phidot = p + (q * math.sin(phi) + r * math.cos(phi)) * math.tan(theta)
        thetadot = q * math.cos(phi) - r * math.sin(phi)
        return np.array(
            [
                vtdot * FT_M,
                alphadot,
                fdm["accelerations/qdot-rad_sec2"],
                thetadot,
                betadot,
                fdm["accelerations/pdot-rad_sec2"],
                fdm["accelerations/rdot-rad_sec2"],
                phidot,
            ]
        )

    def body_accelerations(self, z: Sequence[float], norm: Sequence[float]) -> list[float]:
        """[u', v', w' (m/s^2), p', q', r' (rad/s^2)] at z and controls (engine settled)."""
        self.set_state(z)
        self.set_controls(norm)
        self.settle_engine()
        fdm = self.fdm
        return [
            fdm["accelerations/udot-ft_sec2"] * FT_M,
            fdm["accelerations/vdot-ft_sec2"] * FT_M,
            fdm["accelerations/wdot-ft_sec2"] * FT_M,
            fdm["accelerations/pdot-rad_sec2"],
            fdm["accelerations/qdot-rad_sec2"],
            fdm["accelerations/rdot-rad_sec2"],
        ]


def _condition(model: str, altitude_m: float) -> _Condition:
    """A fresh evaluator: every trim and linearisation starts from the same state (the
    engine from rest), so its result does not depend on what the process did before."""
    return _Condition(model, altitude_m)


@functools.lru_cache(maxsize=16)
def surface_maps(model: str) -> tuple[SurfaceMap, SurfaceMap, SurfaceMap]:
    """The FCS maps of elevator, aileron and rudder of ``model`` (cached)."""
    return probe_surfaces(new_exec(model, 0.01))


@functools.lru_cache(maxsize=64)
def trim(model: str, speed_mps: float, altitude_m: float) -> TrimPoint:
    """Trim ``model`` straight, level and wings level (see the module docstring); cached.

    Raises :class:`AirframeError` if no trim exists (too slow: stalled or out
    of elevator; too fast: out of throttle) or the iteration does not converge.
    """
    if not (math.isfinite(speed_mps) and speed_mps > 0.0):
        raise AirframeError(f"trim speed must be positive, got {speed_mps}")
    if not (math.isfinite(altitude_m) and altitude_m > 0.0):
        raise AirframeError(f"trim altitude must be above the ground, got {altitude_m}")
    cond = _condition(model, altitude_m)

    def residual(y: NDArray[np.float64]) -> NDArray[np.float64]:
        alpha, beta, thr, e, a, r = y
        z = (speed_mps, alpha, 0.0, alpha, beta, 0.0, 0.0, 0.0)
        return np.array(cond.body_accelerations(z, (e, thr, a, r)))

    y = np.array([math.radians(4.0), 0.0, 0.5, 0.0, 0.0, 0.0])
    steps = np.array([1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6])
    limit = np.array([math.radians(5.0), math.radians(5.0), 0.2, 0.2, 0.2, 0.2])
    res = residual(y)
    iterations = 0
    jac = np.eye(6)
    for iterations in range(1, 41):
        jac = np.empty((6, 6))
        for k in range(6):
            yk = y.copy()
            yk[k] += steps[k]
            jac[:, k] = (residual(yk) - res) / steps[k]
        try:
            delta = np.linalg.solve(jac, -res)
        except np.linalg.LinAlgError as exc:
            raise AirframeError(
                f"{model}: trim at {speed_mps} m/s has a singular Jacobian"
            ) from exc
        scale = min(1.0, float(np.min(limit / np.maximum(np.abs(delta), 1e-300))))
        y = y + scale * delta
        y[2] = min(max(y[2], 0.0), 1.2)
        res = residual(y)
        if float(np.max(np.abs(res))) < 1e-8 and scale == 1.0:
            break
        if iterations >= 15 and float(np.max(np.abs(res))) > 1e-3:
            break  # not converging: no trim here (a converging trim takes 3..8 steps)
    worst = float(np.max(np.abs(res)))
    alpha, beta, thr, e, a, r = (float(v) for v in y)
    where = f"{model} at {speed_mps:g} m/s, {altitude_m:g} m"
    if not worst < 1e-6:
        raise AirframeError(f"cannot trim {where}: residual {worst:.2g} after {iterations} steps")
    if not 0.0 <= thr <= 1.0:
        raise AirframeError(f"cannot trim {where}: needs throttle {thr:.2f} (range 0..1)")
    if max(abs(e), abs(a), abs(r)) >= 1.0:
        raise AirframeError(f"cannot trim {where}: a surface at its stop")
    # dw'/dalpha >= 0: lift no longer grows with alpha (the back of the lift curve, stalled).
    if jac[2, 0] >= 0.0:
        raise AirframeError(f"cannot trim {where}: stalled (alpha {math.degrees(alpha):.1f} deg)")
    em, am, rm = cond.maps
    return TrimPoint(
        model=model,
        speed_mps=speed_mps,
        altitude_m=altitude_m,
        alpha_rad=alpha,
        beta_rad=beta,
        theta_rad=alpha,
        elevator_rad=_position(em, e),
        throttle=thr,
        aileron_rad=_position(am, a),
        rudder_rad=_position(rm, r),
        controls_norm=(e, thr, a, r),
        residual=worst,
        iterations=iterations,
    )


def _position(m: SurfaceMap, norm: float) -> float:
    return float(np.interp(norm, m.norm, m.rad))


def _turn_compensation(
    speed_mps: float, theta_rad: float, gravity_mps2: float
) -> NDArray[np.float64]:
    """T = dx/dz at wings level: x (turn-compensated rates) from z (body rates)."""
    t = np.eye(N_STATES)
    w = gravity_mps2 / speed_mps  # d(w_c)/d(phi) at phi = 0
    t[6, 7] = -w * math.cos(theta_rad)  # r~ = r - w_c cos(phi) cos(theta)
    t[5, 7] = w * math.sin(theta_rad)  # p~ = p + w_c sin(theta)
    return t


@functools.lru_cache(maxsize=64)
def linearise(
    model: str, speed_mps: float, altitude_m: float, gravity_mps2: float = GRAVITY_MPS2
) -> Linearisation:
    """Central-difference linearisation at :func:`trim` (module docstring); cached."""
    tp = trim(model, speed_mps, altitude_m)
    cond = _condition(model, altitude_m)
    z0 = np.array(
        [speed_mps, tp.alpha_rad, 0.0, tp.theta_rad, tp.beta_rad, 0.0, 0.0, 0.0], dtype=float
    )
    u0 = np.array(tp.controls_norm, dtype=float)
    hz = np.array([1e-3 * speed_mps, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4])
    hu = np.full(N_INPUTS, 1e-4)
    a_z = np.empty((N_STATES, N_STATES))
    b_n = np.empty((N_STATES, N_INPUTS))
    for k in range(N_STATES):
        zp, zm = z0.copy(), z0.copy()
        zp[k] += hz[k]
        zm[k] -= hz[k]
        a_z[:, k] = (cond.derivatives(zp, u0) - cond.derivatives(zm, u0)) / (2 * hz[k])
    for k in range(N_INPUTS):
        up, um = u0.copy(), u0.copy()
        up[k] += hu[k]
        um[k] -= hu[k]
        b_n[:, k] = (cond.derivatives(z0, up) - cond.derivatives(z0, um)) / (2 * hu[k])
    # Commands in norm -> surfaces in rad (local FCS slope); throttle stays normalised.
    em, am, rm = cond.maps
    b_z = b_n.copy()
    b_z[:, 0] /= em.slope_rad_per_norm(tp.elevator_rad)
    b_z[:, 2] /= am.slope_rad_per_norm(tp.aileron_rad)
    b_z[:, 3] /= rm.slope_rad_per_norm(tp.rudder_rad)
    t = _turn_compensation(speed_mps, tp.theta_rad, gravity_mps2)
    a_full = t @ a_z @ np.linalg.inv(t)
    b_full = t @ b_z
    lon, lat = slice(0, 4), slice(4, 8)
    a = np.zeros_like(a_full)
    b = np.zeros_like(b_full)
    a[lon, lon] = a_full[lon, lon]
    a[lat, lat] = a_full[lat, lat]
    b[lon, 0:2] = b_full[lon, 0:2]
    b[lat, 2:4] = b_full[lat, 2:4]
    full = np.hstack([a_full, b_full])
    kept = np.hstack([a, b])
    dropped = np.abs(full - kept).max(axis=1) / np.maximum(np.abs(kept).max(axis=1), 1e-300)
    for arr in (a_full, b_full, a, b):
        arr.setflags(write=False)
    return Linearisation(
        trim=tp, a_full=a_full, b_full=b_full, a=a, b=b, dropped_coupling=float(dropped.max())
    )


CRUISE_MPS: dict[str, float] = {"small-uav": 25.0}
"""Cruise airspeed of this package's models, m/s (small-uav: the Aerosonde's, Beard &
McLain 2012 App. E; it trims from about 15 to 39 m/s at 100 m)."""
_CRUISE_PROBES_MPS = (25.0, 50.0, 35.0, 70.0, 20.0, 100.0, 15.0, 150.0)


@functools.lru_cache(maxsize=16)
def cruise_speed_mps(model: str, altitude_m: float) -> float:
    """The airspeed ``model`` flies at unless told: :data:`CRUISE_MPS`, else the middle
    (whole m/s) of the range it trims in around the first of a few probes that trims.

    AirframeError if none trims.
    """
    if model in CRUISE_MPS:
        return CRUISE_MPS[model]
    for probe in _CRUISE_PROBES_MPS:
        try:
            trim(model, probe, altitude_m)
        except AirframeError:
            continue
        from sim_vehicle.dynamics.jsbsim_fleet import flyable_speeds

        low, high = flyable_speeds(model, altitude_m, probe)
        return float(round(0.5 * (low + high)))
    raise AirframeError(f"{model}: trims at none of {list(_CRUISE_PROBES_MPS)} m/s")


def trim_range(
    model: str, altitude_m: float, speeds_mps: Sequence[float]
) -> list[tuple[float, TrimPoint | str]]:
    """Try :func:`trim` at each speed: (speed, TrimPoint or the reason it failed)."""
    out: list[tuple[float, TrimPoint | str]] = []
    for v in speeds_mps:
        try:
            out.append((float(v), trim(model, float(v), altitude_m)))
        except AirframeError as exc:
            out.append((float(v), str(exc)))
    return out


def _ned_to_body(theta_rad: float, psi_rad: float) -> NDArray[np.float64]:
    """Direction cosines local NED -> body for wings level (phi = 0)."""
    ct, st = math.cos(theta_rad), math.sin(theta_rad)
    cp, sp = math.cos(psi_rad), math.sin(psi_rad)
    return np.array([[ct * cp, ct * sp, -st], [-sp, cp, 0.0], [st * cp, st * sp, ct]])


Stepper = Callable[[float, float, float, float], list[float]]
"""``step_norm(elevator, throttle, aileron, rudder)``: FCS commands (norm) in, one inner
step, the :data:`OUTPUTS` values out."""


def _bind_steppers(
    setters: Sequence[Callable[[float], bool]],
    getters: Sequence[Callable[[], float]],
    run: Callable[[], bool],
    substeps: int,
) -> tuple[Stepper, Callable[[], list[float]]]:
    """The per-step calls into JSBSim as closures over the property nodes, written out.

    Why written out: 14 getters called from a list comprehension cost 2.2-2.7 us
    a step on this machine, the same 14 as one list display of closure calls
    0.55 us (the comprehension's frame and the bound-method calls through a
    list); the whole step's Python around ``run()`` fell from 2.7 to 0.5 us.
    """
    s_e, s_t, s_a, s_r = setters
    g0, g1, g2, g3, g4, g5, g6, g7, g8, g9, g10, g11, g12, g13 = getters  # OUTPUTS' order

    def read() -> list[float]:
        return [g0(), g1(), g2(), g3(), g4(), g5(), g6(), g7(), g8(), g9(), g10(), g11(), g12(), g13()]  # noqa: E501  # fmt: skip

    loop = range(substeps)

    def step_norm(elevator: float, throttle: float, aileron: float, rudder: float) -> list[float]:
        s_e(elevator)
        s_t(throttle)
        s_a(aileron)
        s_r(rudder)
        for _ in loop:
            run()
        return read()

    return step_norm, read


class JsbsimAircraft:
    """One vehicle's FGFDMExec, stepped by the fleet: commands in, outputs out.

    ``step_norm(elevator, throttle, aileron, rudder)`` applies the FCS commands
    (norm), advances one inner step (``substeps`` JSBSim steps) and returns the
    :data:`OUTPUTS` values; ``read()`` returns them now. Both are closures bound
    at construction (:func:`_bind_steppers`).
    """

    step_norm: Stepper
    read: Callable[[], list[float]]

    def __init__(
        self,
        model: str,
        dt_s: float,
        substeps: int = 1,
        weather: Weather | None = None,
        turbulence_seed: int = 0,
    ) -> None:
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"substeps must be an int >= 1, got {substeps!r}")
        self.model = model
        self.substeps = substeps
        self.fdm = new_exec(model, dt_s / substeps)
        fdm = self.fdm
        fdm["ic/terrain-elevation-ft"] = 0.0
        fdm["propulsion/set-running"] = -1
        self.maps = surface_maps(model)
        self._wind_ned_fps: NDArray[np.float64] | None = None
        self._weather = weather
        self._turbulence_seed = turbulence_seed
        if weather is not None:
            wind = np.array([weather.wind_north_mps, weather.wind_east_mps, weather.wind_down_mps])
            if np.any(wind != 0.0):
                self._wind_ned_fps = wind / FT_M
        pm = fdm.get_property_manager()

        def node(name: str) -> object:
            n = pm.get_node(name)
            if n is None:
                raise AirframeError(f"{model}: no property {name}")
            return n

        self._get: list[Callable[[], float]] = [
            node(p).get_double_value  # type: ignore[attr-defined]
            for p in OUTPUTS
        ]
        self._set: list[Callable[[float], bool]] = [
            node(p).set_double_value  # type: ignore[attr-defined]
            for p in (SURFACES[0][0], THROTTLE_CMD, SURFACES[1][0], SURFACES[2][0])
        ]
        self._linear = [m.linear() for m in self.maps]
        self._run = fdm.run
        self.step_norm, self.read = _bind_steppers(self._set, self._get, fdm.run, substeps)

    def _apply_weather(self) -> None:
        """Wind and turbulence on, from now (``run_ic`` resets the wind to the IC's: none)."""
        weather = self._weather
        if weather is None:
            return
        fdm = self.fdm
        fdm["atmosphere/wind-north-fps"] = weather.wind_north_mps / FT_M
        fdm["atmosphere/wind-east-fps"] = weather.wind_east_mps / FT_M
        fdm["atmosphere/wind-down-fps"] = weather.wind_down_mps / FT_M
        kind = TURBULENCE_MODELS[weather.turbulence]
        if kind and weather.turbulence_wind_20ft_mps > 0.0:
            fdm["atmosphere/randomseed"] = float(self._turbulence_seed)
            fdm["atmosphere/turb-type"] = float(kind)
            fdm["atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps"] = (
                weather.turbulence_wind_20ft_mps / FT_M
            )
            fdm["atmosphere/turbulence/milspec/severity"] = float(weather.turbulence_severity)

    def start(self, tp: TrimPoint, heading_rad: float, altitude_m: float) -> None:
        """Put the aircraft at the trim ``tp`` (heading, altitude), engine settled."""
        fdm = self.fdm
        fdm["ic/h-sl-ft"] = altitude_m / FT_M
        fdm["ic/phi-rad"] = 0.0
        fdm["ic/theta-rad"] = tp.theta_rad
        fdm["ic/psi-true-rad"] = heading_rad
        # Air-relative trim velocity; with a steady wind the ground velocity adds it.
        v_fps = tp.speed_mps / FT_M
        u = v_fps * math.cos(tp.alpha_rad) * math.cos(tp.beta_rad)
        v = v_fps * math.sin(tp.beta_rad)
        w = v_fps * math.sin(tp.alpha_rad) * math.cos(tp.beta_rad)
        fdm["ic/u-fps"] = u
        fdm["ic/v-fps"] = v
        fdm["ic/w-fps"] = w
        for name in ("ic/p-rad_sec", "ic/q-rad_sec", "ic/r-rad_sec"):
            fdm[name] = 0.0
        for name in TRIM_CMDS:
            fdm[name] = 0.0
        e, t, a, r = tp.controls_norm
        fdm["fcs/elevator-cmd-norm"] = e
        fdm["fcs/aileron-cmd-norm"] = a
        fdm["fcs/rudder-cmd-norm"] = r
        fdm[THROTTLE_CMD] = t
        if not fdm.run_ic():
            raise AirframeError(f"{self.model}: JSBSim refused the initial condition")
        # The engine from rest to its trim RPM, in still air at the trim airspeed.
        settle_engine(fdm, from_rest=True)
        if self._wind_ned_fps is not None:
            # ic/u,v,w are ground-relative: add the wind in body axes so the air sees the trim.
            uvw = np.array([u, v, w]) + _ned_to_body(tp.theta_rad, heading_rad) @ self._wind_ned_fps
            fdm["ic/u-fps"], fdm["ic/v-fps"], fdm["ic/w-fps"] = (float(c) for c in uvw)
            fdm.run_ic()  # the RPM stays
        if self._weather is not None:
            self._apply_weather()  # after the last run_ic, which resets the wind
            # One pass of the models without integration: outputs now see the wind.
            fdm.suspend_integration()
            fdm.run()
            fdm.resume_integration()

    def command_norm(self, surface: int, rad: float) -> float:
        """FCS command for surface 0, 1, 2 (elevator, aileron, rudder) at ``rad``."""
        lin = self._linear[surface]
        if lin is not None:
            return (rad - lin[1]) / lin[0]
        return self.maps[surface].to_norm(rad)

    def step(
        self, elevator_rad: float, throttle: float, aileron_rad: float, rudder_rad: float
    ) -> list[float]:
        """Apply the four inputs, advance one inner step, return the :data:`OUTPUTS` values."""
        return self.step_norm(
            self.command_norm(0, elevator_rad),
            throttle,
            self.command_norm(1, aileron_rad),
            self.command_norm(2, rudder_rad),
        )

    def surfaces_rad(self) -> tuple[float, float, float, float]:
        """Positions now: elevator, throttle (norm), aileron, rudder, read from the FCS."""
        fdm = self.fdm
        return (
            float(fdm[SURFACES[0][1]]),
            float(fdm["fcs/throttle-pos-norm"]),
            float(fdm[SURFACES[1][1]]),
            float(fdm[SURFACES[2][1]]),
        )
