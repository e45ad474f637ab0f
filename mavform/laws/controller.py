"""FormationController: every vehicle's state and the traffic in, every command out.

One tick of the ground-side outer loop, pure and deterministic: the leader
flies its arc (``speed_mps``, ``turn_rate_dps``); each follower runs the PI
law of eq 8 on the geometry of eq 2 relative to its own leader (another
follower in chains and trees) and adds the semi-rigid avoidance of eq 9-13
against every other UAV (faulty and lost ones included) and the traffic.
Integrators hold while avoidance acts or a command saturates (anti-windup).

States are dead-reckoned to the tick time (:func:`dead_reckon`) so that the
geometry compares positions of the same instant.

Two kernels compute the same laws: a scalar one (``math`` module, one Python
loop over followers and obstacles), cheapest for small formations, and a
vectorised one (numpy arrays over followers, the public functions of
geometry/formation/avoidance), cheapest for large ones. ``kernel="auto"``
picks by follower count (:data:`SCALAR_MAX_FOLLOWERS`); they agree to
rounding (tests/unit/test_controller.py). Figures: README.md ("Outer loop").
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from mavform.laws.avoidance import Avoidance, ZohFloats, impedance_step, zoh_floats
from mavform.laws.formation import FormationLaw, max_turn_rate_rps
from mavform.laws.geometry import (
    formation_distances,
    formation_errors,
    wrap_angle_rad,
    wrap_angle_scalar_rad,
)
from mavform.laws.protected import AvoidanceDiagnostics, ProtectedLaw
from mavform.laws.signals import Obstacle, VehicleState, VelocityCommand
from mavform.laws.spec import FormationSpec
from mavlayer.errors import MavformError
from mavlayer.flight import coordinated_turn_rate_rps_scalar
from mavlayer.records import fast_init

MAX_TICK_S = 1.0
"""Longest step the laws integrate over in one tick (after a pause), s."""

SCALAR_MAX_FOLLOWERS = 24
"""``kernel="auto"`` uses the scalar kernel up to this many followers (measured
crossover, tools/bench_controller.py), the vectorised one above."""

Kernel = Literal["auto", "scalar", "vector"]
"""Which implementation of the laws a controller runs."""

_TAU = 2.0 * math.pi


class ControllerError(MavformError, ValueError):
    """Raised for a bad controller request (unknown follower, non-finite slot)."""


def dead_reckon(state: VehicleState, t_s: float) -> VehicleState:
    """``state`` carried to time ``t_s`` along its arc (constant speed and turn rate, eq 1)."""
    dt = t_s - state.time_s
    if dt == 0.0:
        return state
    v, w, psi0 = state.speed_mps, state.turn_rate_rps, state.heading_rad
    psi1 = psi0 + w * dt
    if abs(w * dt) > 1e-9:
        dn = v / w * (math.sin(psi1) - math.sin(psi0))
        de = v / w * (math.cos(psi0) - math.cos(psi1))
    else:
        dn = v * dt * math.cos(psi0)
        de = v * dt * math.sin(psi0)
    # The record built directly: dataclasses.replace cost 4.8 % of a 250-UAV manager's thread.
    return VehicleState(
        state.sysid,
        t_s,
        state.north_m + dn,
        state.east_m + de,
        state.down_m,
        wrap_angle_scalar_rad(psi1),
        v,
        w,
        state.bank_rad,
    )


def _usable(state: VehicleState | None) -> bool:
    if state is None:
        return False
    fin = math.isfinite
    return (
        fin(state.time_s)
        and fin(state.north_m)
        and fin(state.east_m)
        and fin(state.heading_rad)
        and fin(state.speed_mps)
        and fin(state.turn_rate_rps)
    )


@fast_init
@dataclass(frozen=True)
class FollowerDiagnostics:
    """What one follower's laws did this tick (for logs and the bus)."""

    sysid: int
    """The follower."""
    leader: int
    """The vehicle it follows."""
    status: str
    """``ok``; ``no_state`` (own state missing); ``no_leader`` (its leader's missing)."""
    e_f_m: float
    """Forward formation error e_f, m (NaN unless ok)."""
    e_l_m: float
    """Lateral formation error e_l, m (NaN unless ok)."""
    v_star_mps: float
    """PI speed command v*, m/s (eq 8)."""
    omega_star_rps: float
    """PI turn-rate command omega*, rad/s (eq 8)."""
    v_v_mps: float
    """Avoidance speed increment v_v, m/s (eq 13)."""
    omega_v_rps: float
    """Avoidance turn-rate increment omega_v, rad/s (eq 13)."""
    avoidance_active: bool
    """Whether avoidance acts (a force, or its filtered tail)."""
    against: str | None
    """Ident of the obstacle avoided (``uav-<sysid>`` or ``traffic-<icao>``)."""
    closest_m: float
    """Distance to the closest obstacle, m (inf when none)."""
    saturated: bool
    """Whether the PI command hit a limit."""


@dataclass(frozen=True)
class ControllerOutput:
    """One tick's commands (every vehicle) and diagnostics (every follower)."""

    time_s: float
    """Tick time, s."""
    commands: dict[int, VelocityCommand]
    """Command per sysid, leader included."""
    diagnostics: dict[int, FollowerDiagnostics]
    """Per follower sysid."""
    avoidance: dict[int, AvoidanceDiagnostics] = field(default_factory=dict)
    """Per sysid, leader included: what the protected law's avoidance did (empty: paper law)."""


@dataclass(frozen=True)
class _Tick:
    """One tick's inputs to a kernel (followers in ``follower_sysids`` order)."""

    dt_s: float
    own: list[VehicleState | None]
    """Each follower's state at the tick time (None: missing)."""
    lead: list[VehicleState | None]
    """Its leader's state (None: missing)."""
    obstacle_north_m: list[float]
    obstacle_east_m: list[float]
    self_column: list[int]
    """Each follower's own column in the obstacle lists (-1: none)."""


@dataclass(frozen=True)
class _Laws:
    """One tick's outputs of a kernel, one list entry per follower."""

    e_f_m: list[float]
    e_l_m: list[float]
    v_star_mps: list[float]
    omega_star_rps: list[float]
    v_v_mps: list[float]
    omega_v_rps: list[float]
    active: list[bool]
    against_index: list[int]
    closest_m: list[float]
    saturated: list[bool]
    v_cmd_mps: list[float]
    omega_cmd_rps: list[float]


class _Common:
    """Configuration both kernels read (scenario constants, slots)."""

    def __init__(self, scenario: FormationSpec) -> None:
        ol = scenario.outer_loop
        self.n = len(scenario.followers)
        self.slot_f = [float(f.slot.forward_m) for f in scenario.followers]
        self.slot_l = [float(f.slot.lateral_m) for f in scenario.followers]
        self.lead_speed = float(scenario.leader.speed_mps)
        self.lead_turn = float(scenario.leader.turn_rate_rps)
        self.speed_band = ol.speed_limits_mps(scenario.leader.speed_mps)
        self.bank_rad = math.radians(ol.bank_limit_deg)
        self.d_m = float(ol.control_point_m)


class _VectorKernel:
    """The laws as numpy arrays over followers (geometry, eq 8, eq 9-13)."""

    def __init__(self, scenario: FormationSpec, common: _Common) -> None:
        self.c = common
        self.law = FormationLaw(scenario.outer_loop, common.n)
        self.avoid = Avoidance(scenario.avoidance, common.n)

    def reset(self, i: int) -> None:
        self.law.int_e_f_ms[i] = 0.0
        self.law.int_e_l_ms[i] = 0.0

    def step(self, tick: _Tick) -> _Laws:
        c = self.c
        n = c.n
        own, lead = tick.own, tick.lead
        have_own = np.array([s is not None for s in own])
        have_lead = np.array([s is not None for s in lead])
        ok = have_own & have_lead
        zero = (0.0, 0.0, 0.0, 0.0, 0.0)
        o = np.array(
            [
                zero if s is None else (s.north_m, s.east_m, s.heading_rad, s.speed_mps, 0.0)
                for s in own
            ],
            dtype=float,
        ).reshape(n, 5)
        ld = np.array(
            [
                zero
                if s is None
                else (s.north_m, s.east_m, s.heading_rad, s.speed_mps, s.turn_rate_rps)
                for s in lead
            ],
            dtype=float,
        ).reshape(n, 5)
        north, east, psi, speed = o[:, 0], o[:, 1], o[:, 2], o[:, 3]
        l_north, l_east, l_psi = ld[:, 0], ld[:, 1], ld[:, 2]
        l_speed = np.where(have_lead, ld[:, 3], c.lead_speed)
        l_turn = np.where(have_lead, ld[:, 4], c.lead_turn)
        d_f, d_l = formation_distances(north, east, psi, l_north, l_east, l_psi, c.d_m)
        e_f, e_l = formation_errors(d_f, d_l, c.slot_f, c.slot_l)
        e_f = np.where(ok, e_f, 0.0)
        e_l = np.where(ok, e_l, 0.0)
        e_psi = np.where(ok, wrap_angle_rad(psi - l_psi), 0.0)

        # Avoidance first: its activity decides whether the integrators hold.
        m = len(tick.obstacle_north_m)
        exclude = np.zeros((n, m), dtype=bool)
        cols = np.array(tick.self_column, dtype=np.int64)
        rows = np.flatnonzero(cols >= 0)
        exclude[rows, cols[rows]] = True
        # A follower not heard yet has no position: NaN keeps every distance from it
        # invalid, so no force charges its filters (zeros would put it at the origin).
        av = self.avoid.step(
            tick.dt_s,
            np.where(have_own, north, np.nan),
            np.where(have_own, east, np.nan),
            psi,
            np.array(tick.obstacle_north_m, dtype=float),
            np.array(tick.obstacle_east_m, dtype=float),
            exclude,
        )
        v_v = np.where(have_own, av.speed_mps, 0.0)
        w_v = np.where(have_own, av.turn_rate_rps, 0.0)
        active = av.active & have_own

        hold = active | ~ok
        v_lo, v_hi = c.speed_band
        speed_for_limit = np.where(have_own, speed, c.lead_speed)
        pi = self.law.step(
            tick.dt_s,
            e_f,
            e_l,
            d_f,
            d_l,
            e_psi,
            l_speed,
            l_turn,
            speed_for_limit,
            (v_lo, v_hi),
            hold,
        )
        v_star = np.where(ok, pi.speed_mps, c.lead_speed)
        w_star = np.where(ok, pi.turn_rate_rps, np.where(have_own, c.lead_turn, 0.0))
        w_max = max_turn_rate_rps(speed_for_limit, c.bank_rad)
        v_cmd = np.clip(v_star + v_v, v_lo, v_hi)
        w_cmd = np.clip(w_star + w_v, -w_max, w_max)
        return _Laws(
            e_f_m=e_f.tolist(),
            e_l_m=e_l.tolist(),
            v_star_mps=v_star.tolist(),
            omega_star_rps=w_star.tolist(),
            v_v_mps=v_v.tolist(),
            omega_v_rps=w_v.tolist(),
            active=active.tolist(),
            against_index=av.against_index.tolist(),
            closest_m=np.where(have_own, av.closest_m, math.inf).tolist(),
            saturated=pi.saturated.tolist(),
            v_cmd_mps=v_cmd.tolist(),
            omega_cmd_rps=w_cmd.tolist(),
        )


class _ScalarKernel:
    """The same laws, one follower and one obstacle at a time with ``math``.

    Each expression mirrors the vectorised functions (geometry.formation_distances,
    formation.pi_command and FormationLaw.step, avoidance.closest_left_right,
    repulsive_force and Avoidance.step) so that both agree to rounding.
    """

    def __init__(self, scenario: FormationSpec, common: _Common) -> None:
        self.c = common
        ol, av = scenario.outer_loop, scenario.avoidance
        # FormationLaw validates the configuration (D > 0); its state is unused.
        FormationLaw(ol, 0)
        self.k1p, self.k1i, self.k2p, self.k2i = ol.k1p, ol.k1i, ol.k2p, ol.k2i
        self.anti_windup = ol.anti_windup
        self.int_f = [0.0] * common.n
        self.int_l = [0.0] * common.n
        self.enabled = av.enabled
        self.d_max = av.d_max_m
        self.alpha = av.alpha
        self.force_gain = av.force_gain
        self.scale = av.output_scale
        self.threshold = av.active_threshold
        imp = av.impedance
        self.omega_n = math.sqrt(imp.k_e / imp.k_i)
        self._zoh = Avoidance(av, 0).filters  # ZOH matrices, cached per step
        self._zoh_floats: dict[float, ZohFloats] = {}
        # Filter states per follower: y, y' of psi_cL, psi_cR, v_v, omega_v.
        self.filt = [[0.0] * 8 for _ in range(common.n)]

    def reset(self, i: int) -> None:
        self.int_f[i] = 0.0
        self.int_l[i] = 0.0

    def _matrices(self, dt_s: float) -> ZohFloats:
        key = round(float(dt_s), 9)
        mats = self._zoh_floats.get(key)
        if mats is None:
            ad, bd = self._zoh.matrices(dt_s)
            mats = zoh_floats(ad, bd)
            self._zoh_floats[key] = mats
        return mats

    def _force(self, d: float) -> float:
        if not d < self.d_max:
            return 0.0
        gap = self.d_max - d
        return self.force_gain * (gap * gap if self.alpha == 2.0 else gap**self.alpha)

    def step(self, tick: _Tick) -> _Laws:
        c = self.c
        sin, cos, hypot, atan2 = math.sin, math.cos, math.hypot, math.atan2
        pi_, tau, inf = math.pi, _TAU, math.inf
        dt = tick.dt_s
        zoh = self._matrices(dt)
        o_n, o_e = tick.obstacle_north_m, tick.obstacle_east_m
        m = len(o_n)
        v_lo, v_hi = c.speed_band
        bank_limit = c.bank_rad
        dm = c.d_m
        d_max = self.d_max
        out = _Laws([], [], [], [], [], [], [], [], [], [], [], [])
        for i in range(c.n):
            own, lead = tick.own[i], tick.lead[i]
            have_own = own is not None
            ok = have_own and lead is not None
            if own is not None:
                n, e, psi, spd = own.north_m, own.east_m, own.heading_rad, own.speed_mps
            else:
                n = e = psi = spd = 0.0
            if lead is not None:
                ln, le, lpsi = lead.north_m, lead.east_m, lead.heading_rad
                lspd, lw = lead.speed_mps, lead.turn_rate_rps
            else:
                ln = le = lpsi = 0.0
                lspd, lw = c.lead_speed, c.lead_turn
            # eq 2 (corrected)
            dx, dy, ep = n - ln, e - le, psi - lpsi
            cl, sl = cos(lpsi), sin(lpsi)
            d_f = dx * cl + dy * sl + dm * cos(ep)
            d_l = -dx * sl + dy * cl + dm * sin(ep)
            if ok:
                e_f, e_l = d_f - c.slot_f[i], d_l - c.slot_l[i]
                e_psi = (ep + pi_) % tau - pi_
            else:
                e_f = e_l = e_psi = 0.0

            # eq 10: closest obstacle on each side within d_max (first index
            # wins ties; beyond d_max there is no force and no side needed).
            best_l = best_r = closest = inf
            i_l = i_r = -1
            own_col = tick.self_column[i]
            for j in range(m):
                if j == own_col:
                    continue
                dn, de = o_n[j] - n, o_e[j] - e
                d = hypot(dn, de)
                if d < closest:  # never NaN or inf
                    closest = d
                if not (d < d_max and (d < best_l or d < best_r)):
                    continue
                if (atan2(de, dn) - psi + pi_) % tau - pi_ >= 0.0:
                    if d < best_r:
                        best_r, i_r = d, j
                elif d < best_l:
                    best_l, i_l = d, j
            if self.enabled and have_own:  # no position, no force (see _VectorKernel)
                f_l, f_r = self._force(best_l), self._force(best_r)
            else:
                f_l = f_r = 0.0
            # eq 12 and 13 through the exact ZOH of Phi^-1; v_v sees this tick's psi_c.
            y2, y2d, y3, y3d = impedance_step(self.filt[i], f_l, f_r, zoh)
            in_range = f_l > 0.0 or f_r > 0.0
            wn = self.omega_n
            amp2 = math.sqrt(y2**2 + (y2d / wn) ** 2)
            amp3 = math.sqrt(y3**2 + (y3d / wn) ** 2)
            active = have_own and (in_range or max(amp2, amp3) > self.threshold)
            if have_own:
                v_v = self.scale * max(float(y2), 0.0)
                w_v = self.scale * float(y3)
            else:
                v_v = w_v = 0.0
                closest = inf
            nearest = i_r if best_r <= best_l else i_l
            against = nearest if in_range else -1

            # eq 8 (corrected) with limits and conditional integration.
            a = -(self.k1p * e_f + self.k1i * self.int_f[i]) + lspd - d_l * lw
            b = -(self.k2p * e_l + self.k2i * self.int_l[i]) + d_f * lw
            ce, se = cos(e_psi), sin(e_psi)
            v_raw = ce * a + se * b
            w_raw = (-se * a + ce * b) / dm
            speed_for_limit = spd if have_own else c.lead_speed
            w_max = float(
                coordinated_turn_rate_rps_scalar(speed_for_limit, bank_limit, min_speed_mps=0.1)
            )
            v_pi = min(max(v_raw, v_lo), v_hi)
            w_pi = min(max(w_raw, -w_max), w_max)
            saturated = v_pi != v_raw or w_pi != w_raw
            if not self.anti_windup or not (saturated or active or not ok):
                self.int_f[i] += e_f * dt
                self.int_l[i] += e_l * dt
            if ok:
                v_star, w_star = float(v_pi), float(w_pi)
            else:
                v_star = c.lead_speed
                w_star = c.lead_turn if have_own else 0.0
            out.e_f_m.append(e_f)
            out.e_l_m.append(e_l)
            out.v_star_mps.append(v_star)
            out.omega_star_rps.append(w_star)
            out.v_v_mps.append(v_v)
            out.omega_v_rps.append(w_v)
            out.active.append(active)
            out.against_index.append(against)
            out.closest_m.append(closest)
            out.saturated.append(saturated)
            out.v_cmd_mps.append(min(max(v_star + v_v, v_lo), v_hi))
            out.omega_cmd_rps.append(min(max(w_star + w_v, -w_max), w_max))
        return out


class FormationController:
    """The outer loop for one scenario's formation (pure, no I/O).

    ``kernel`` chooses the implementation: ``"scalar"``, ``"vector"`` or
    ``"auto"`` (scalar up to :data:`SCALAR_MAX_FOLLOWERS` followers).
    """

    def __init__(
        self, scenario: FormationSpec, *, avoidance: bool | None = None, kernel: Kernel = "auto"
    ) -> None:
        if avoidance is not None:
            scenario = scenario.with_avoidance(avoidance)
        if kernel not in ("auto", "scalar", "vector"):
            raise ControllerError(f"kernel: {kernel!r} is not one of auto, scalar, vector")
        self.scenario = scenario
        self.leader_sysid = scenario.leader.sysid
        self.follower_sysids = tuple(f.sysid for f in scenario.followers)
        self.sysids = scenario.sysids
        self._sysid_set = frozenset(self.sysids)
        self._index = {s: i for i, s in enumerate(self.follower_sysids)}
        self._leaders = [f.leader for f in scenario.followers]
        n = len(self.follower_sysids)
        if kernel == "auto":
            kernel = "scalar" if n <= SCALAR_MAX_FOLLOWERS else "vector"
        self.kernel: Kernel = kernel
        """The kernel in use, ``"scalar"`` or ``"vector"``."""
        self._c = _Common(scenario)
        self._k: _ScalarKernel | _VectorKernel = (
            _ScalarKernel(scenario, self._c)
            if kernel == "scalar"
            else _VectorKernel(scenario, self._c)
        )
        self.law = scenario.avoidance.law
        """``paper`` (eq 9-13 alone, the kernels above) or ``protected``."""
        self._protected = ProtectedLaw(scenario) if self.law == "protected" else None
        lead_cfg = scenario.leader
        self._lead_cmd = VelocityCommand(
            self.leader_sysid, lead_cfg.speed_mps, lead_cfg.turn_rate_rps
        )
        self._last_t: float | None = None
        self._against: list[str | None] = [None] * n

    @property
    def traffic_counters(self) -> dict[str, int]:
        """What the protected law's traffic input refused or repaired so far (empty: paper law)."""
        if self._protected is None:
            return {}
        return self._protected.traffic_input.counters.as_dict()

    @property
    def nominal_dt_s(self) -> float:
        """The manager period ``1 / outer_loop.rate_hz``, s."""
        return 1.0 / self.scenario.outer_loop.rate_hz

    def _follower_index(self, sysid: int) -> int:
        i = self._index.get(sysid)
        if i is None:
            raise ControllerError(
                f"sysid {sysid!r} is not a follower (followers: {list(self.follower_sysids)})"
            )
        return i

    def reset_follower(self, sysid: int) -> None:
        """Zero a follower's integrators (e.g. when its link returns)."""
        self._k.reset(self._follower_index(sysid))
        if self._protected is not None:
            self._protected.reset_follower(sysid)

    def report_fault(self, sysid: int, active: bool) -> None:
        """A vehicle's actuator fault was reported (``active``) or cleared.

        The protected law flies that vehicle at its trim speed for
        ``avoidance.fault_trim_hold_s`` (:meth:`ProtectedLaw.report_fault`); the
        paper's law flies as printed and ignores it. Unknown sysids are ignored.
        """
        if self._protected is not None and sysid in self._sysid_set:
            self._protected.report_fault(sysid, active)

    def slot_of(self, sysid: int) -> tuple[float, float]:
        """The follower's current slot ``(forward_m, lateral_m)`` (eq 2's d_f^d, d_l^d)."""
        i = self._follower_index(sysid)
        return self._c.slot_f[i], self._c.slot_l[i]

    def set_slot(self, sysid: int, forward_m: float, lateral_m: float) -> None:
        """Move a follower to a new slot (an operator command) and zero its integrators.

        The slot is eq 2's ``(d_f^d, d_l^d)`` relative to the follower's own
        leader. Raises :class:`ControllerError` (a ValueError) for an unknown
        follower or a non-finite value; nothing changes then.
        """
        i = self._follower_index(sysid)
        values = []
        for name, v in (("forward_m", forward_m), ("lateral_m", lateral_m)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ControllerError(f"set_slot {name}: must be a finite number, got {v!r}")
            values.append(float(v))
        self._c.slot_f[i], self._c.slot_l[i] = values
        self._k.reset(i)
        if self._protected is not None:
            self._protected.set_slot(sysid, values[0], values[1])

    def step(
        self,
        t_s: float,
        states: Mapping[int, VehicleState],
        traffic: Sequence[Obstacle] = (),
    ) -> ControllerOutput:
        """Commands for every vehicle at time ``t_s`` from the latest states and traffic."""
        dt = self.nominal_dt_s if self._last_t is None else t_s - self._last_t
        dt = min(max(dt, 0.0), MAX_TICK_S)
        self._last_t = t_s
        known = self._sysid_set
        now = {sid: dead_reckon(s, t_s) for sid, s in states.items() if sid in known and _usable(s)}
        if self._protected is not None:
            return self._step_protected(t_s, dt, now, states, traffic)
        commands = {self.leader_sysid: self._lead_cmd}
        fs = self.follower_sysids
        if not fs:
            return ControllerOutput(t_s, commands, {})
        get = now.get
        uav_ids = [s for s in self.sysids if s in now]
        column = {s: j for j, s in enumerate(uav_ids)}
        tick = _Tick(
            dt_s=dt,
            own=[get(s) for s in fs],
            lead=[get(s) for s in self._leaders],
            obstacle_north_m=[now[s].north_m for s in uav_ids] + [o.north_m for o in traffic],
            obstacle_east_m=[now[s].east_m for s in uav_ids] + [o.east_m for o in traffic],
            self_column=[column.get(s, -1) for s in fs],
        )
        r = self._k.step(tick)
        n_uav = len(uav_ids)
        diagnostics: dict[int, FollowerDiagnostics] = {}
        for i, s in enumerate(fs):
            have_own = tick.own[i] is not None
            ok = have_own and tick.lead[i] is not None
            idx = r.against_index[i]
            if not r.active[i]:
                self._against[i] = None
            elif idx >= 0:
                self._against[i] = (
                    f"uav-{uav_ids[idx]}" if idx < n_uav else traffic[idx - n_uav].ident
                )
            commands[s] = VelocityCommand(s, r.v_cmd_mps[i], r.omega_cmd_rps[i])
            diagnostics[s] = FollowerDiagnostics(  # positional: cheaper per follower
                s,
                self._leaders[i],
                "ok" if ok else ("no_state" if not have_own else "no_leader"),
                r.e_f_m[i] if ok else math.nan,
                r.e_l_m[i] if ok else math.nan,
                r.v_star_mps[i],
                r.omega_star_rps[i],
                r.v_v_mps[i],
                r.omega_v_rps[i],
                r.active[i],
                self._against[i],
                r.closest_m[i],
                r.saturated[i],
            )
        return ControllerOutput(t_s, commands, diagnostics)

    def _step_protected(
        self,
        t_s: float,
        dt: float,
        now: dict[int, VehicleState],
        states: Mapping[int, VehicleState],
        traffic: Sequence[Obstacle],
    ) -> ControllerOutput:
        assert self._protected is not None
        r = self._protected.step(t_s, dt, now, states, traffic)
        diagnostics = {
            s: FollowerDiagnostics(s, self._leaders[i], *r.followers[s])
            for i, s in enumerate(self.follower_sysids)
        }
        return ControllerOutput(t_s, r.commands, diagnostics, r.avoidance)
