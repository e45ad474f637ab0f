"""FormationController: every vehicle's state and the traffic in, every command out.

One tick of the ground-side outer loop, pure and deterministic: the leader
flies its arc (``speed_mps``, ``turn_rate_dps``); each follower runs the PI
law of eq 8 on the geometry of eq 2 relative to its own leader (another
follower in chains and trees) and adds the semi-rigid avoidance of eq 9-13
against every other UAV (faulty and lost ones included) and the traffic.
Integrators hold while avoidance acts or a command saturates (anti-windup).

States are dead-reckoned to the tick time (:func:`dead_reckon`) so that the
geometry compares positions of the same instant.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from mavform.avoidance import Avoidance
from mavform.formation import FormationLaw, max_turn_rate_rps
from mavform.geometry import formation_distances, formation_errors, wrap_angle_rad
from mavform.scenario import Scenario
from mavform.types import Obstacle, VehicleState, VelocityCommand

MAX_TICK_S = 1.0
"""Longest step the laws integrate over in one tick (after a pause), s."""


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
    return replace(
        state,
        time_s=t_s,
        north_m=state.north_m + dn,
        east_m=state.east_m + de,
        heading_rad=float(wrap_angle_rad(psi1)),
    )


def _usable(state: VehicleState | None) -> bool:
    if state is None:
        return False
    values = (
        state.time_s,
        state.north_m,
        state.east_m,
        state.heading_rad,
        state.speed_mps,
        state.turn_rate_rps,
    )
    return all(math.isfinite(v) for v in values)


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
    """Avoidance speed increment v_v, m/s (eq 12)."""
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


class FormationController:
    """The outer loop for one scenario's formation (pure, no I/O)."""

    def __init__(self, scenario: Scenario, *, avoidance: bool | None = None) -> None:
        if avoidance is not None:
            scenario = scenario.with_avoidance(avoidance)
        self.scenario = scenario
        self.leader_sysid = scenario.leader.sysid
        self.follower_sysids = tuple(f.sysid for f in scenario.followers)
        self.sysids = scenario.sysids
        self._leader_of = np.array([f.leader for f in scenario.followers], dtype=np.int64)
        self._slot_f = np.array([f.slot.forward_m for f in scenario.followers])
        self._slot_l = np.array([f.slot.lateral_m for f in scenario.followers])
        n = len(self.follower_sysids)
        self.law = FormationLaw(scenario.outer_loop, n)
        self.avoid = Avoidance(scenario.avoidance, n)
        self._speed_band = scenario.outer_loop.speed_limits_mps(scenario.leader.speed_mps)
        self._bank_limit_rad = math.radians(scenario.outer_loop.bank_limit_deg)
        self._last_t: float | None = None
        self._against: list[str | None] = [None] * n

    @property
    def nominal_dt_s(self) -> float:
        """The manager period ``1 / outer_loop.rate_hz``, s."""
        return 1.0 / self.scenario.outer_loop.rate_hz

    def reset_follower(self, sysid: int) -> None:
        """Zero a follower's integrators (e.g. when its link returns)."""
        i = self.follower_sysids.index(sysid)
        mask = np.zeros(len(self.follower_sysids), dtype=bool)
        mask[i] = True
        self.law.reset(mask)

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
        now = {
            sid: dead_reckon(s, t_s)
            for sid, s in states.items()
            if sid in self.sysids and _usable(s)
        }
        lead_cfg = self.scenario.leader
        commands = {
            self.leader_sysid: VelocityCommand(
                self.leader_sysid, lead_cfg.speed_mps, lead_cfg.turn_rate_rps
            )
        }
        n = len(self.follower_sysids)
        if n == 0:
            return ControllerOutput(t_s, commands, {})

        def arr(sids: Sequence[int], attr: str) -> np.ndarray:
            return np.array([getattr(now[s], attr) if s in now else 0.0 for s in sids])

        fs = self.follower_sysids
        ls = [int(x) for x in self._leader_of]
        have_own = np.array([s in now for s in fs])
        have_lead = np.array([s in now for s in ls])
        ok = have_own & have_lead
        north, east, psi = arr(fs, "north_m"), arr(fs, "east_m"), arr(fs, "heading_rad")
        speed = arr(fs, "speed_mps")
        l_north, l_east, l_psi = arr(ls, "north_m"), arr(ls, "east_m"), arr(ls, "heading_rad")
        l_speed = np.where(have_lead, arr(ls, "speed_mps"), lead_cfg.speed_mps)
        l_turn = np.where(have_lead, arr(ls, "turn_rate_rps"), lead_cfg.turn_rate_rps)
        d = self.scenario.outer_loop.control_point_m
        d_f, d_l = formation_distances(north, east, psi, l_north, l_east, l_psi, d)
        e_f, e_l = formation_errors(d_f, d_l, self._slot_f, self._slot_l)
        e_f = np.where(ok, e_f, 0.0)
        e_l = np.where(ok, e_l, 0.0)
        e_psi = np.where(ok, wrap_angle_rad(psi - l_psi), 0.0)

        # Avoidance first: its activity decides whether the integrators hold.
        uav_ids = [s for s in self.sysids if s in now]
        idents = [f"uav-{s}" for s in uav_ids] + [o.ident for o in traffic]
        o_north = np.array([now[s].north_m for s in uav_ids] + [o.north_m for o in traffic])
        o_east = np.array([now[s].east_m for s in uav_ids] + [o.east_m for o in traffic])
        exclude = np.zeros((n, len(idents)), dtype=bool)
        for i, s in enumerate(fs):
            if s in now:
                exclude[i, uav_ids.index(s)] = True
        av = self.avoid.step(dt, north, east, psi, o_north, o_east, exclude)
        v_v = np.where(have_own, av.speed_mps, 0.0)
        w_v = np.where(have_own, av.turn_rate_rps, 0.0)
        active = av.active & have_own

        hold = active | ~ok
        v_lo, v_hi = self._speed_band
        speed_for_limit = np.where(have_own, speed, lead_cfg.speed_mps)
        pi = self.law.step(
            dt, e_f, e_l, d_f, d_l, e_psi, l_speed, l_turn, speed_for_limit, (v_lo, v_hi), hold
        )
        v_star = np.where(ok, pi.speed_mps, lead_cfg.speed_mps)
        w_star = np.where(ok, pi.turn_rate_rps, np.where(have_own, lead_cfg.turn_rate_rps, 0.0))
        w_max = max_turn_rate_rps(speed_for_limit, self._bank_limit_rad)
        v_cmd = np.clip(v_star + v_v, v_lo, v_hi)
        w_cmd = np.clip(w_star + w_v, -w_max, w_max)

        diagnostics: dict[int, FollowerDiagnostics] = {}
        for i, s in enumerate(fs):
            idx = int(av.against_index[i])
            if not active[i]:
                self._against[i] = None
            elif idx >= 0:
                self._against[i] = idents[idx]
            status = "ok" if ok[i] else ("no_state" if not have_own[i] else "no_leader")
            commands[s] = VelocityCommand(s, float(v_cmd[i]), float(w_cmd[i]))
            diagnostics[s] = FollowerDiagnostics(
                sysid=s,
                leader=ls[i],
                status=status,
                e_f_m=float(e_f[i]) if ok[i] else math.nan,
                e_l_m=float(e_l[i]) if ok[i] else math.nan,
                v_star_mps=float(v_star[i]),
                omega_star_rps=float(w_star[i]),
                v_v_mps=float(v_v[i]),
                omega_v_rps=float(w_v[i]),
                avoidance_active=bool(active[i]),
                against=self._against[i],
                closest_m=float(av.closest_m[i]) if have_own[i] else math.inf,
                saturated=bool(pi.saturated[i]),
            )
        return ControllerOutput(t_s, commands, diagnostics)
