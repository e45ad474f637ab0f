"""``JsbsimFleet``: the same inner loop flying n JSBSim airframes (airframe ``jsbsim:MODEL``).

Same guidance, prefilter, nominal design (nominal.py), reference model and
MRAC (mrac.py, eq 14-18), actuator limits and eq 5 faults (faults.py) and the
same public API as :class:`~sim_vehicle.dynamics.fleet.Fleet` (docs/architecture.md);
only the plant differs. At start-up the airframe is trimmed at the fleet's
trim speed and the design altitude and linearised to the paper's 8 states
(jsbsim_model.py), and that (A, B) is the model the LQR, the reference model
and the Lyapunov P are made on. The MRAC then flies a plant that is not its
model: the 6-DOF nonlinear JSBSim airframe, one ``FGFDMExec`` per vehicle.

What the linear airframe assumed and this one does not:

- **altitude**: eq 1 holds altitude by construction; here lift must balance
  weight, more so in a turn (load factor 1/cos(phi)). An altitude hold
  (PD plus a slow integral) sets the pitch reference ``theta_ref``, which the
  linear airframe leaves at 0; the extra angle of attack a level turn needs,
  ``(CL_trim / CL_alpha)(1/cos(phi) - 1)`` with ``CL_trim / CL_alpha ~
  (g / V) / -Z_alpha`` from the linearisation, is taken out of the alpha state
  (as the turn's body rates are out of p, q, r), so a coordinated level turn
  is an equilibrium of the state the MRAC sees;
- **the track**: position integrates JSBSim's ground velocity, so side force
  and wind move the track. Under a stuck aileron the rudder holds the wings
  level by sideslip, and sideslip and rudder make a side force the linear
  kinematics (psi' = g tan(phi) / v) do not have: on small-uav a 20 deg
  aileron, wings level, is a 7.4 deg/s flat turn at 0.31 g (sideslip -7 deg,
  rudder -24 deg). ``heading_rad`` is the course over ground (eq 1's psi),
  body yaw is ``yaw_rad``;
- **the engine**: thrust follows the throttle through the propeller's RPM
  (time constant about 0.4 s), which the design model residualises. With the
  linear airframe's adaptation gain (20) a 2 m/s speed step became a throttle
  limit cycle between its stops; this airframe's default is 5, with a dead
  zone of 0.01 (:class:`JsbsimOptions`);
- **the ground**: a vehicle that leaves the design envelope is latched
  ``departed`` and keeps flying (no adaptation from then on, as on the linear
  airframe), but nothing freezes it: one that reaches the ground is latched
  ``crashed`` and stops there.

State fed to the MRAC (perturbations from the design trim): true airspeed,
load-compensated angle of attack, turn-compensated body rates
(jsbsim_model.py), pitch, sideslip, bank. ``config`` is the effective
configuration (the JSBSim options' MRAC gain and dead zone in it).
Surfaces in ``actuator_rad``/``command_rad`` and stuck angles given to
:meth:`JsbsimFleet.inject_fault` are absolute deflections (the linear
airframe's trim deflection is 0, so both mean the same there); the throttle
stays the perturbation from trim.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.random import default_rng
from numpy.typing import NDArray

from sim_vehicle.dynamics import jsbsim_model as jm
from sim_vehicle.dynamics.aircraft import (
    IDX_ALPHA,
    IDX_BETA,
    IDX_P,
    IDX_PHI,
    IDX_Q,
    IDX_R,
    IDX_THETA,
    IDX_U,
    AircraftModel,
)
from sim_vehicle.dynamics.airframe import JSBSIM_PREFIX, AirframeError
from sim_vehicle.dynamics.faults import ActuatorLimits
from sim_vehicle.dynamics.fleet import _U, _X, _XM, Fleet, InitialState, VehicleConfig
from sim_vehicle.dynamics.guidance import GuidanceLimits
from sim_vehicle.dynamics.mrac import vec_mat
from sim_vehicle.dynamics.weather import Weather

_DEG = math.pi / 180.0
_FT = jm.FT_M
_MAX_TAN_BANK_RAD = 80.0 * _DEG
_MAX_LOAD_BANK_RAD = 70.0 * _DEG


@dataclass(frozen=True)
class JsbsimOptions:
    """Settings of the JSBSim airframe that the linear airframe does not have."""

    home_height_m: float = 100.0
    """Height of home above the terrain, m: ``down_m = 0`` flies this high."""
    substeps: int = 1
    """JSBSim integration steps per inner step (1: JSBSim at the inner rate, 100 Hz by
    default). With the linear airframe's MRAC tuning (gamma 20, dead zone 1e-3) JSBSim at
    100 Hz made the adapted loop chatter between the surface limits in a 60 deg turn (its
    rectangular-Euler rotational integration departs from the ZOH design model at the roll
    mode) and 2 substeps cured it; with this airframe's tuning (``mrac_gamma``,
    ``mrac_dead_zone``) 1 and 2 fly the same (tools/bench_airframes.py)."""
    altitude_p_rad_per_m: float = 0.01
    """Altitude hold: pitch reference per metre of altitude error."""
    altitude_d_rad_per_mps: float = 0.02
    """Altitude hold: pitch reference per m/s of climb (damping)."""
    altitude_i_rad_per_m_s: float = 0.0005
    """Altitude hold: integral gain."""
    max_pitch_ref_rad: float = 15.0 * _DEG
    """Altitude hold: limit of the pitch reference (perturbation from trim)."""
    mrac_gamma: float | None = 5.0
    """MRAC adaptation gain on this airframe (None = the VehicleConfig's, 20). At 20 the
    unmodelled propeller lag (RPM time constant about 0.4 s, residualised in the design
    model) turns a 2 m/s speed step into a throttle limit cycle between its stops."""
    mrac_dead_zone: float | None = 0.01
    """MRAC dead zone on |e| on this airframe (None = the VehicleConfig's, 1e-3): above the
    round-off of the trim, below the errors a fault makes."""
    speed_range_mps: tuple[float, float] | None = None
    """Speed commands' range, m/s; None = the trimmable range (lowest x 1.2 .. highest)
    intersected with the VehicleConfig factors."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.home_height_m) and self.home_height_m > 0.0):
            raise ValueError("home_height_m must be positive")
        if isinstance(self.substeps, bool) or not isinstance(self.substeps, int):
            raise ValueError("substeps must be an int")
        if not 1 <= self.substeps <= 100:
            raise ValueError("substeps must be 1..100")
        for name in (
            "altitude_p_rad_per_m",
            "altitude_d_rad_per_mps",
            "altitude_i_rad_per_m_s",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0")
        if not 0.0 < self.max_pitch_ref_rad < math.pi / 2:
            raise ValueError("max_pitch_ref_rad must be in (0, pi/2)")
        for name in ("mrac_gamma", "mrac_dead_zone"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, or None")
        if self.speed_range_mps is not None:
            lo, hi = self.speed_range_mps
            if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo <= hi):
                raise ValueError("speed_range_mps must be (low, high) with 0 < low <= high")


@functools.lru_cache(maxsize=32)
def flyable_speeds(model: str, altitude_m: float, cruise_mps: float) -> tuple[float, float]:
    """(lowest, highest) speed ``model`` trims at near ``altitude_m`` (bisection, 0.5 m/s).

    ``cruise_mps`` must trim (it is where the search starts).
    """
    jm.trim(model, cruise_mps, altitude_m)

    def ok(v: float) -> bool:
        try:
            jm.trim(model, round(v, 3), altitude_m)
        except AirframeError:
            return False
        return True

    def edge(inside: float, outside: float) -> float:
        while abs(outside - inside) > 0.5:
            mid = 0.5 * (inside + outside)
            if ok(mid):
                inside = mid
            else:
                outside = mid
        return inside

    low = 0.5 * cruise_mps
    while ok(low) and low > 1.0:
        low *= 0.5
    high = 2.0 * cruise_mps
    while ok(high) and high < 1000.0:
        high *= 2.0
    return edge(cruise_mps, low), edge(cruise_mps, high)


def speed_range(model: str, config: VehicleConfig, options: JsbsimOptions) -> tuple[float, float]:
    """The speed commands' range of ``model`` flown with ``config`` and ``options``, m/s:
    ``options.speed_range_mps``, else the trimmable range (lowest x 1.2 .. highest), within
    the config's factors around its trim speed. AirframeError if the trim is outside it."""
    v = config.trim_speed_mps
    lo, hi = config.min_speed_factor * v, config.max_speed_factor * v
    rng = options.speed_range_mps
    if rng is None:
        low, high = flyable_speeds(model, options.home_height_m, v)
        rng = (min(1.2 * low, v), high)
    lo, hi = max(lo, rng[0]), min(hi, rng[1])
    if not lo <= v <= hi:
        raise AirframeError(f"trim speed {v:g} m/s outside the speed range {lo:g}..{hi:g} m/s")
    return lo, hi


class JsbsimFleet(Fleet):
    """n JSBSim airframes behind the inner loop of :class:`Fleet` (module docstring).

    Each vehicle starts trimmed, straight and wings level at its own speed and
    altitude (``home_height_m - down_m``); an initial ``bank_rad`` is its first
    bank command, which it rolls into at once. AirframeError if the model is
    unknown or cannot trim there, or a vehicle starts under the ground.
    """

    def __init__(
        self,
        config: VehicleConfig,
        initial: Sequence[InitialState],
        model: str,
        *,
        weather: Weather | None = None,
        options: JsbsimOptions | None = None,
        vehicle_keys: Sequence[int] | None = None,
    ) -> None:
        self.options = JsbsimOptions() if options is None else options
        self.weather = weather
        self.model = model
        if len(initial) < 1:
            raise ValueError("a fleet needs at least one vehicle")
        home = self.options.home_height_m
        for k, s0 in enumerate(initial):
            if not home - s0.down_m > 0.0:
                raise AirframeError(
                    f"vehicle {k} starts {s0.down_m:g} m below home, at or under the ground "
                    f"(home is {home:g} m above it)"
                )
        self._lin = jm.linearise(model, config.trim_speed_mps, home, config.gravity_mps2)
        self._design_trim = self._lin.trim
        # CL_trim / CL_alpha ~ (g / V) / -Z_alpha: the extra alpha per unit of extra load factor.
        z_alpha = float(self._lin.a[IDX_ALPHA, IDX_ALPHA])
        if not z_alpha < 0.0:
            raise AirframeError(f"{model}: no lift-curve slope at trim (Z_alpha = {z_alpha:g})")
        self._alpha_per_load = config.gravity_mps2 / config.trim_speed_mps / -z_alpha
        o = self.options
        if o.mrac_gamma is not None:
            config = replace(config, mrac_gamma=o.mrac_gamma)
        if o.mrac_dead_zone is not None:
            config = replace(config, mrac_dead_zone=o.mrac_dead_zone)
        super().__init__(config, initial)
        tp = self._design_trim
        n = self.n
        self._trim_u = np.array([tp.elevator_rad, tp.throttle, tp.aileron_rad, tp.rudder_rad])
        self._trim_u_list = self._trim_u.tolist()
        self._surface_abs_limit = [(m.lower_rad, m.upper_rad) for m in jm.surface_maps(model)]
        # Plant blocks of the fused product are JSBSim's now: the product advances xm only.
        self._fused[_X, _X] = 0.0
        self._fused[_U, _X] = 0.0
        self._fused[_XM, _XM] = self._design.am.T
        # Per-vehicle JSBSim executives, each at its own trim (speed, altitude), heading.
        seeds = self._turbulence_seeds(weather, n, vehicle_keys)
        self._aircraft: list[jm.JsbsimAircraft] = []
        for k, s0 in enumerate(initial):
            speed = config.trim_speed_mps if s0.speed_mps is None else float(s0.speed_mps)
            altitude = home - s0.down_m
            tp_k = jm.trim(model, speed, altitude)
            ac = jm.JsbsimAircraft(
                model,
                self.dt_s,
                substeps=self.options.substeps,
                weather=weather,
                turbulence_seed=int(seeds[k]),
            )
            ac.start(tp_k, s0.heading_rad, altitude)
            self._aircraft.append(ac)
        # Outputs and per-vehicle state beyond the linear fleet's.
        self._crashed = np.zeros(n, dtype=bool)
        self._any_crashed = False
        self._vn = np.zeros(n)
        self._ve = np.zeros(n)
        self._climb = np.zeros(n)
        self._yaw = np.zeros(n)
        self._theta_abs = np.zeros(n)
        self._body_rates = np.zeros((3, n))
        self._h_ref = np.array([home - s0.down_m for s0 in initial], dtype=float)
        self._h_int = np.zeros(n)
        self._maps = jm.surface_maps(model)
        self._map_lines = [m.linear() for m in self._maps]
        self._live = list(range(n))
        self._steppers = [ac.step_norm for ac in self._aircraft]
        self._outs = [ac.read() for ac in self._aircraft]
        self._absorb(np.array(self._outs), first=True)
        self._r[:] = self._r_cmd
        for i in range(n):
            self._mrac.reset(i, self._x[i], self._r[i])
        # Actual inputs at start: each vehicle's own trim, as perturbations of the design trim.
        for k, s0 in enumerate(initial):
            speed = config.trim_speed_mps if s0.speed_mps is None else float(s0.speed_mps)
            tp_k = jm.trim(model, speed, home - s0.down_m)
            own = np.array([tp_k.elevator_rad, tp_k.throttle, tp_k.aileron_rad, tp_k.rudder_rad])
            self._actuator[k] = own - self._trim_u
            self._command[k] = self._actuator[k]

    @staticmethod
    def _turbulence_seeds(weather: Weather | None, n: int, keys: Sequence[int] | None) -> list[int]:
        """JSBSim's random seed per vehicle: from ``default_rng([seed, key])`` for each key
        (a vehicle's air does not depend on who else the fleet holds), else vehicle k of
        ``default_rng(seed)``'s first n draws."""
        seed = 0 if weather is None else weather.seed
        if keys is None:
            return [int(v) for v in default_rng(seed).integers(0, 2**31 - 1, n)]
        if len(keys) != n:
            raise AirframeError(f"{len(keys)} vehicle keys for {n} vehicles")
        return [int(default_rng([seed, int(k)]).integers(0, 2**31 - 1)) for k in keys]

    # -- airframe hooks -------------------------------------------------------------------------

    def _design_model(self) -> AircraftModel:
        return AircraftModel(
            trim_speed_mps=self.config.trim_speed_mps,
            gravity_mps2=self.config.gravity_mps2,
            a=np.array(self._lin.a),
            b=np.array(self._lin.b),
        )

    def _actuator_limits(self) -> ActuatorLimits:
        config = self.config
        tp = self._lin.trim
        s = config.surface_limit_rad
        lo_e, hi_e, lo_a, hi_a, lo_r, hi_r = (
            v for m in jm.surface_maps(self.model) for v in (m.lower_rad, m.upper_rad)
        )
        throttle_lo = max(config.throttle_min, -tp.throttle)
        throttle_hi = min(config.throttle_max, 1.0 - tp.throttle)
        return ActuatorLimits(
            lower=(
                max(-s, lo_e) - tp.elevator_rad,
                throttle_lo,
                max(-s, lo_a) - tp.aileron_rad,
                max(-s, lo_r) - tp.rudder_rad,
            ),
            upper=(
                min(s, hi_e) - tp.elevator_rad,
                throttle_hi,
                min(s, hi_a) - tp.aileron_rad,
                min(s, hi_r) - tp.rudder_rad,
            ),
        )

    def _guidance_limits(self) -> GuidanceLimits:
        config = self.config
        lo, hi = speed_range(self.model, config, self.options)
        return GuidanceLimits(
            trim_speed_mps=config.trim_speed_mps,
            gravity_mps2=config.gravity_mps2,
            min_speed_mps=lo,
            max_speed_mps=hi,
            max_bank_rad=config.max_bank_rad,
        )

    # -- commands beyond the linear airframe's --------------------------------------------------

    def command_altitude(self, i: int, down_m: float) -> None:
        """Altitude setpoint of vehicle ``i`` as a position below home, m (ValueError on NaN)."""
        i = self._index(i)
        if not math.isfinite(down_m):
            raise ValueError(f"down_m must be finite, got {down_m}")
        target = self.options.home_height_m - float(down_m)
        if target <= 0.0:
            raise ValueError(f"altitude setpoint {down_m} m below home is under the ground")
        self._h_ref[i] = target

    def inject_fault(self, i: int, actuator: int, stuck_rad: float | None = None) -> None:
        """Stick ``actuator`` (0..3 = e, T, a, r) of vehicle ``i`` (eq 5).

        ``stuck_rad`` is the absolute surface deflection (None: where it is now);
        for the throttle, the perturbation from trim as on the linear airframe.
        """
        i = self._index(i)
        j = self._actuator_index(actuator)
        if stuck_rad is None:
            pert = float(self._actuator[i, j])
        else:
            value = float(stuck_rad)
            if not math.isfinite(value):
                raise ValueError(f"stuck value must be finite, got {stuck_rad}")
            if j == 1:
                if not self._limits.lower[1] <= value <= self._limits.upper[1]:
                    raise ValueError(f"stuck throttle {value} outside its range")
                pert = value
            else:
                lo, hi = self._surface_abs_limit[(0, 0, 1, 2)[j]]
                limit = self.config.stuck_limit_rad
                if abs(value) > limit or not lo <= value <= hi:
                    raise ValueError(
                        f"stuck deflection {value} rad beyond +/-{limit} or the surface's range"
                    )
                pert = value - self._trim_u_list[j]
        self._stuck[i, j] = pert
        self._fault_mask[i, j] = True
        self._faulted = True

    def set_adaptive(self, i: int, on: bool) -> None:
        """As :meth:`Fleet.set_adaptive`; a crashed vehicle stays without adaptation."""
        super().set_adaptive(i, on)
        if self._crashed[i]:
            self._mrac.adaptive[i] = False

    # -- stepping -------------------------------------------------------------------------------

    def step(self) -> None:
        """Advance every vehicle by ``dt_s`` (the JSBSim airframes by ``substeps`` steps)."""
        self._holds()
        self._inner_command()
        vec_mat(self._rows, self._fused, self._next)  # reference model xm (eq 14)
        np.copyto(self._mrac.w_prev, self._w)  # before x moves on (e_k+1 pairs with w_k)
        small = self._small
        commands = self._fcs_commands_scalar() if small else self._fcs_commands().tolist()
        outs = self._outs
        steppers = self._steppers
        for k in self._live:
            e, t, a, r = commands[k]
            outs[k] = steppers[k](e, t, a, r)
        self._xm[:] = self._next[:, _XM]
        if small:
            self._absorb_scalar(outs)
        else:
            self._absorb(np.array(outs))
        if self._any_departed or self._leaves_envelope(self._x):
            self._latch_departures()
        self._steps += 1

    def _fcs_commands(self) -> NDArray[np.float64]:
        """(n, 4) FCS commands (norm) of the actual inputs: e, T, a, r."""
        cmd: NDArray[np.float64] = self._actuator + self._trim_u
        for col, (m, line) in zip(
            (0, 2, 3), zip(self._maps, self._map_lines, strict=True), strict=True
        ):
            if line is not None:
                cmd[:, col] = (cmd[:, col] - line[1]) / line[0]
            else:
                cmd[:, col] = np.interp(cmd[:, col], m.rad, m.norm)
        return cmd

    def _fcs_commands_scalar(self) -> list[list[float]]:
        """:meth:`_fcs_commands` on floats, for small fleets."""
        trim = self._trim_u_list
        lines = self._map_lines
        maps = self._maps
        rows = []
        for e, t, a, r in self._actuator.tolist():
            row = [e + trim[0], t + trim[1], a + trim[2], r + trim[3]]
            for col, m, line in (
                (0, maps[0], lines[0]),
                (2, maps[1], lines[1]),
                (3, maps[2], lines[2]),
            ):
                row[col] = (
                    (row[col] - line[1]) / line[0] if line is not None else m.to_norm(row[col])
                )
            rows.append(row)
        return rows

    def _holds(self) -> None:
        """Altitude hold: the reference's theta (module docstring)."""
        if self._small:
            self._holds_scalar()
            return
        o = self.options
        dt = self.dt_s
        h_err = self._h_ref + self._down - o.home_height_m  # h_ref - h, h = home - down
        self._h_int += o.altitude_i_rad_per_m_s * h_err * dt
        lim = o.max_pitch_ref_rad
        np.clip(self._h_int, -lim, lim, out=self._h_int)
        theta_ref = o.altitude_p_rad_per_m * h_err - o.altitude_d_rad_per_mps * self._climb
        theta_ref += self._h_int
        np.clip(theta_ref, -lim, lim, out=theta_ref)
        self._r_cmd[:, 1] = theta_ref
        self._update_prefilter_input()

    def _holds_scalar(self) -> None:
        """:meth:`_holds` on floats."""
        o = self.options
        dt = self.dt_s
        lim = o.max_pitch_ref_rad
        a = self._prefilter_a
        h_int = self._h_int.tolist()
        climbs = self._climb.tolist()
        for k, (h_ref, down) in enumerate(
            zip(self._h_ref.tolist(), self._down.tolist(), strict=True)
        ):
            h_err = h_ref + down - o.home_height_m
            hi = min(max(h_int[k] + o.altitude_i_rad_per_m_s * h_err * dt, -lim), lim)
            h_int[k] = hi
            theta_ref = o.altitude_p_rad_per_m * h_err - o.altitude_d_rad_per_mps * climbs[k] + hi
            theta_ref = min(max(theta_ref, -lim), lim)
            self._r_cmd[k, 1] = theta_ref
            self._r_cmd_in[k, 1] = (1.0 - a) * theta_ref if a else theta_ref
        self._h_int[:] = h_int

    def _absorb_scalar(self, outs: list[list[float]]) -> None:
        """:meth:`_absorb` on floats, one vehicle at a time (small fleets)."""
        tp = self._design_trim
        g = self.config.gravity_mps2
        home = self.options.home_height_m
        half = 0.5 * self.dt_s
        min_speed = self._min_speed
        c_load = self._alpha_per_load
        two_pi = 2.0 * math.pi
        for k in self._live:
            out = outs[k]
            if not all(math.isfinite(v) for v in out) or out[jm.OUT_H_SL] <= 0.0:
                self._crash(k)
                continue
            vt = out[jm.OUT_VT] * _FT
            phi, theta = out[jm.OUT_PHI], out[jm.OUT_THETA]
            p, q, r = out[jm.OUT_P], out[jm.OUT_Q], out[jm.OUT_R]
            bank = min(max(phi, -_MAX_TAN_BANK_RAD), _MAX_TAN_BANK_RAD)
            w_c = g * math.tan(bank) / max(vt, min_speed)
            ct = math.cos(theta)
            sp, cp = math.sin(phi), math.cos(phi)
            load = 1.0 / math.cos(min(abs(phi), _MAX_LOAD_BANK_RAD)) - 1.0
            self._x[k] = (
                vt - tp.speed_mps,
                out[jm.OUT_ALPHA] - tp.alpha_rad - c_load * load,
                q - w_c * sp * ct,
                theta - tp.theta_rad,
                out[jm.OUT_BETA] - tp.beta_rad,
                p + w_c * math.sin(theta),
                r - w_c * cp * ct,
                phi,
            )
            vn, ve = out[jm.OUT_VN] * _FT, out[jm.OUT_VE] * _FT
            psi = (out[jm.OUT_PSI] + math.pi) % two_pi - math.pi
            course = math.atan2(ve, vn) if math.hypot(vn, ve) > 0.5 else psi
            vn0, ve0 = float(self._vn[k]), float(self._ve[k])
            self._kin[:, k] = (
                float(self._north[k]) + half * (vn0 + vn),
                float(self._east[k]) + half * (ve0 + ve),
                course,
                vt,
                out[jm.OUT_PSIDOT],
            )
            self._vn[k] = vn
            self._ve[k] = ve
            self._climb[k] = -out[jm.OUT_VD] * _FT
            self._down[k] = home - out[jm.OUT_H_SL] * _FT
            self._yaw[k] = psi
            self._theta_abs[k] = theta
            self._body_rates[:, k] = (p, q, r)

    def _absorb(self, out: NDArray[np.float64], first: bool = False) -> None:
        """JSBSim outputs (n, len(OUTPUTS)) -> state x, kinematics, flags (crashed rows stay)."""
        tp = self._design_trim
        g = self.config.gravity_mps2
        live = np.isfinite(out).all(axis=1)
        h_sl = out[:, jm.OUT_H_SL] * _FT
        if not first:
            hit = live & (h_sl <= 0.0) & ~self._crashed
            bad = ~live & ~self._crashed
            for k in np.flatnonzero(hit | bad):
                self._crash(int(k))
        if self._any_crashed:
            live &= ~self._crashed
            if not live.any():
                return
            out = out[live]
        vt = out[:, jm.OUT_VT] * _FT
        phi, theta = out[:, jm.OUT_PHI], out[:, jm.OUT_THETA]
        p, q, r = out[:, jm.OUT_P], out[:, jm.OUT_Q], out[:, jm.OUT_R]
        # Turn compensation (jsbsim_model.py): a coordinated level turn has p~ = q~ = r~ = 0.
        bank = np.clip(phi, -_MAX_TAN_BANK_RAD, _MAX_TAN_BANK_RAD)
        w_c = g * np.tan(bank) / np.maximum(vt, self._min_speed)
        ct = np.cos(theta)
        x = np.empty((len(vt), 8))
        x[:, IDX_U] = vt - tp.speed_mps
        # Load factor: level flight at bank phi needs 1/cos(phi) times the trim lift.
        load = 1.0 / np.cos(np.minimum(np.abs(phi), _MAX_LOAD_BANK_RAD)) - 1.0
        x[:, IDX_ALPHA] = out[:, jm.OUT_ALPHA] - tp.alpha_rad - self._alpha_per_load * load
        x[:, IDX_Q] = q - w_c * np.sin(phi) * ct
        x[:, IDX_THETA] = theta - tp.theta_rad
        x[:, IDX_BETA] = out[:, jm.OUT_BETA] - tp.beta_rad
        x[:, IDX_P] = p + w_c * np.sin(theta)
        x[:, IDX_R] = r - w_c * np.cos(phi) * ct
        x[:, IDX_PHI] = phi
        vn, ve = out[:, jm.OUT_VN] * _FT, out[:, jm.OUT_VE] * _FT
        psi = np.mod(out[:, jm.OUT_PSI] + np.pi, 2.0 * np.pi) - np.pi
        course = np.where(np.hypot(vn, ve) > 0.5, np.arctan2(ve, vn), psi)
        sel = slice(None) if not self._any_crashed else live
        self._x[sel] = x
        if not first:
            # Trapezoid on JSBSim's ground velocity (wind and sideslip move the track).
            half = 0.5 * self.dt_s
            self._north[sel] += half * (self._vn[sel] + vn)
            self._east[sel] += half * (self._ve[sel] + ve)
        self._vn[sel] = vn
        self._ve[sel] = ve
        self._climb[sel] = -out[:, jm.OUT_VD] * _FT
        self._down[sel] = self.options.home_height_m - h_sl[sel]
        self._yaw[sel] = psi
        self._heading[sel] = course
        self._speed[sel] = vt
        self._turn[sel] = out[:, jm.OUT_PSIDOT]
        self._theta_abs[sel] = theta
        self._body_rates[0, sel] = p
        self._body_rates[1, sel] = q
        self._body_rates[2, sel] = r

    def _crash(self, k: int) -> None:
        """Latch vehicle k crashed: it stays where it hit, still (also ``departed``)."""
        self._crashed[k] = True
        self._any_crashed = True
        self._departed[k] = True
        self._any_departed = True
        self._live = [i for i in self._live if i != k]
        self._mrac.adaptive[k] = False
        self._speed[k] = 0.0
        self._turn[k] = 0.0
        self._vn[k] = self._ve[k] = self._climb[k] = 0.0
        self._body_rates[:, k] = 0.0

    def _latch_departures(self) -> None:
        out = ~np.all(np.abs(self._x) <= self._envelope, axis=1)
        self._departed |= out
        self._any_departed = bool(self._departed.any())
        self._mrac.adaptive[self._departed] = False

    # -- read-only views beyond / instead of the linear airframe's ------------------------------

    @property
    def airframe(self) -> str:
        """ "jsbsim:MODEL"."""
        return f"{JSBSIM_PREFIX}{self.model}"

    @property
    def linearisation(self) -> jm.Linearisation:
        """The trim and (A, B) the inner loop was designed on."""
        return self._lin

    @property
    def crashed(self) -> NDArray[np.bool_]:
        """(n,) True once a vehicle reached the ground (latched; it stops there)."""
        return self._ro(self._crashed)

    @property
    def pitch_rad(self) -> NDArray[np.float64]:
        """(n,) pitch theta, radians (absolute; the trim pitch is ``linearisation.trim``)."""
        return self._ro(self._theta_abs)

    @property
    def roll_rate_rps(self) -> NDArray[np.float64]:
        """(n,) body roll rate p, rad/s."""
        return self._ro(self._body_rates[0])

    @property
    def pitch_rate_rps(self) -> NDArray[np.float64]:
        """(n,) body pitch rate q, rad/s."""
        return self._ro(self._body_rates[1])

    @property
    def yaw_rate_rps(self) -> NDArray[np.float64]:
        """(n,) body yaw rate r, rad/s."""
        return self._ro(self._body_rates[2])

    @property
    def yaw_rad(self) -> NDArray[np.float64]:
        """(n,) body yaw (attitude psi) in [-pi, pi); ``heading_rad`` is the course."""
        return self._ro(self._yaw)

    @property
    def velocity_north_mps(self) -> NDArray[np.float64]:
        """(n,) ground velocity north, m/s (JSBSim's, wind included)."""
        return self._ro(self._vn)

    @property
    def velocity_east_mps(self) -> NDArray[np.float64]:
        """(n,) ground velocity east, m/s."""
        return self._ro(self._ve)

    @property
    def climb_mps(self) -> NDArray[np.float64]:
        """(n,) rate of climb, m/s."""
        return self._ro(self._climb)

    @property
    def actuator_rad(self) -> NDArray[np.float64]:
        """(n, 4) actual inputs after limits and faults (eq 5): surfaces absolute, rad;
        throttle as the perturbation from trim."""
        out = self._actuator + self._trim_u
        out[:, 1] = self._actuator[:, 1]
        return self._ro(out)

    @property
    def command_rad(self) -> NDArray[np.float64]:
        """(n, 4) MRAC command v after limits, before faults, as ``actuator_rad``."""
        out = self._command + self._trim_u
        out[:, 1] = self._command[:, 1]
        return self._ro(out)

    @property
    def throttle_norm(self) -> NDArray[np.float64]:
        """(n,) throttle, normalised 0..1 (JSBSim's ``fcs/throttle-cmd-norm``)."""
        return self._ro(self._actuator[:, 1] + self._trim_u[1])

    @property
    def altitude_setpoint_down_m(self) -> NDArray[np.float64]:
        """(n,) altitude hold's target as a position below home, m."""
        return self._ro(self.options.home_height_m - self._h_ref)
