"""The protected law: eq 8-13 for every UAV, leader included, under a look-ahead safety filter.

``[avoidance] law = "protected"`` (the default). Per UAV and tick:

1. **Nominal command.** A follower runs the PI law of eq 8 toward its slot
   relative to its own leader's actual state (so when the leader manoeuvres
   the slots move with it). The leader flies its arc (``speed_mps``,
   ``turn_rate_dps``) and, after an avoidance turn, turns back to the heading
   the arc would have had (``leader_return_gain``).
2. **The paper's semi-rigid avoidance as the core** (eq 9-13, the same forces
   and impedance) with three changes where the paper is silent: its outputs
   are scaled per channel (``speed_scale_mps`` m/s and ``turn_scale_rps``
   rad/s per unit of force); ``Phi^-1`` is damped (``damping_ratio``, 1 by
   default: one turn away, no ring); and the side an obstacle is on is taken
   when it enters d_max and held until it is beyond ``d_max + side_hold_m``,
   so an obstacle that crosses the UAV's heading does not flip the turn.
3. **A look-ahead safety filter** (:mod:`mavform.laws.safety`) on the
   resulting (v, omega): it predicts each encounter with the traffic's and
   members' velocities and, if the manoeuvre commanded would come inside
   ``d_min + margin_m`` within ``horizon_s``, flies the nearest command (a
   turn at ``bank_limit_deg`` and a speed in the band) that does not.

Traffic goes through the input path of :mod:`mavform.laws.traffic` (bad
reports ignored and counted, tracks dead-reckoned for a bounded time);
members' velocities are estimated from their positions.

A UAV whose actuator fault is reported (:meth:`ProtectedLaw.report_fault`)
flies the leader's nominal speed, the trim its inner loop adapts best at, for
``fault_trim_hold_s`` (its turn rate is the law's, the filter may still turn
it): away from trim the MRAC's normalised adaptation is slower, and a 25 deg
stuck aileron departed in 17 of 57 sampled fault times of paper-s2 without
this (docs/outer-loop.md).

Integrators hold while the core or the filter acts or a command saturates
(anti-windup), as in the paper law.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from mavform.laws import neighbours, quiet
from mavform.laws.avoidance import ZohFloats, impedance_step, impedance_zoh, zoh_floats
from mavform.laws.geometry import wrap_angle_scalar_rad as _wrap
from mavform.laws.safety import FilterObstacle, SafetyConfig, SafetyFilter
from mavform.laws.screen import ObstacleTable, Screened, ScreenItem, screen
from mavform.laws.signals import Obstacle, VehicleState, VelocityCommand
from mavform.laws.spec import FormationSpec
from mavform.laws.traffic import MemberVelocity, TrafficInput, TrafficInputConfig
from mavlayer.flight import coordinated_turn_rate_rps_scalar
from mavlayer.records import fast_init


def _all_plus_zero(x: list[float]) -> bool:
    """Every element is ``+0.0`` (not ``-0.0``, which a later product could carry)."""
    return not any(x) and all(math.copysign(1.0, v) > 0.0 for v in x)


@fast_init
@dataclass(frozen=True)
class AvoidanceDiagnostics:
    """What the protected avoidance did for one UAV (leader included) this tick."""

    sysid: int
    """The UAV."""
    active: bool
    """The core's force (or its tail) acts, or the filter changed the command."""
    against: str | None
    """Ident of the obstacle avoided (``uav-<sysid>`` or a traffic track)."""
    closest_m: float
    """Distance to the closest obstacle now, m (inf when none)."""
    cpa_m: float
    """Predicted closest approach within the horizon at the current velocity, m (inf: none)."""
    t_cpa_s: float
    """Time to it, s (nan when none)."""
    filter_active: bool
    """The look-ahead filter changed the command."""
    feasible: bool
    """False when the filter found no command keeping d_min + margin (it flies its best)."""
    v_v_mps: float
    """The core's speed increment v_v, m/s (eq 12)."""
    omega_v_rps: float
    """The core's turn-rate increment omega_v, rad/s (eq 13)."""


@dataclass(frozen=True)
class ProtectedStep:
    """One tick of the protected law."""

    commands: dict[int, VelocityCommand]
    """Per sysid, leader included."""
    followers: dict[int, tuple]
    """Per follower sysid: the fields of ``FollowerDiagnostics`` after sysid and leader."""
    avoidance: dict[int, AvoidanceDiagnostics]
    """Per sysid with a state, leader included."""


@dataclass(slots=True)
class _Nominal:
    """One UAV's nominal command of a tick and what the filter and diagnostics need of it.

    Not frozen: built once per UAV and tick and never changed (a frozen record's
    ``__init__`` costs 4x, :mod:`mavlayer.records`)."""

    own: VehicleState
    w_max: float
    i_own: int
    near_i: list[int] | None
    v_v: float
    w_v: float
    core_active: bool
    core_nearest: str | None
    closest: float
    lo: float
    hi: float
    saturated: bool
    ok: bool
    e_f: float
    e_l: float
    v_star: float
    w_star: float
    v_nom: float
    w_nom: float


class ProtectedLaw:
    """The protected law for one scenario's formation (module docstring)."""

    def __init__(self, scenario: FormationSpec) -> None:
        av, ol = scenario.avoidance, scenario.outer_loop
        self.config = av
        self.sysids = scenario.sysids
        self.leader_sysid = scenario.leader.sysid
        self.follower_sysids = tuple(f.sysid for f in scenario.followers)
        self._leader_of = {f.sysid: f.leader for f in scenario.followers}
        self.slot_f = {f.sysid: float(f.slot.forward_m) for f in scenario.followers}
        self.slot_l = {f.sysid: float(f.slot.lateral_m) for f in scenario.followers}
        self.k1p, self.k1i, self.k2p, self.k2i = ol.k1p, ol.k1i, ol.k2p, ol.k2i
        self.anti_windup = ol.anti_windup
        self.d_m = float(ol.control_point_m)
        self.lead_speed = float(scenario.leader.speed_mps)
        self.lead_turn = float(scenario.leader.turn_rate_rps)
        self.speed_band = ol.speed_limits_mps(scenario.leader.speed_mps)
        self.bank_rad = math.radians(min(ol.bank_limit_deg, av.bank_limit_deg))
        self.lateral_max_mps = self.lead_speed * math.sin(math.radians(av.rejoin_intercept_deg))
        self.rejoin_rate_rps = math.radians(av.rejoin_turn_rate_dps)
        self.slot_rate_mps = av.slot_rate_ratio * self.lead_speed
        self.int_f = {s: 0.0 for s in self.follower_sysids}
        self.int_l = {s: 0.0 for s in self.follower_sysids}
        # The core (eq 10-13): forces, side hold, damped impedance per UAV.
        self.d_max = av.d_max_m
        self.force_gain = av.force_gain
        self.alpha = av.alpha
        imp = av.protected_impedance
        self._impedance = imp
        self.omega_n = math.sqrt(imp.k_e / imp.k_i)
        self._zoh: dict[float, ZohFloats] = {}
        self.filt = {s: [0.0] * 8 for s in self.sysids}
        self.core_sides: dict[tuple[int, str], bool] = {}
        """Whether each obstacle within reach is held on the right (True) of each UAV."""
        self.safety = SafetyFilter(
            SafetyConfig(
                d_safe_m=av.d_min_m + av.margin_m,
                horizon_s=av.horizon_s,
                member_horizon_s=av.member_horizon_s,
                preview_s=av.preview_s,
                bank_limit_rad=math.radians(min(av.bank_limit_deg, ol.bank_limit_deg)),
                reaction_s=av.reaction_s,
            )
        )
        self.traffic_input = TrafficInput(
            TrafficInputConfig(max_speed_mps=av.traffic_max_speed_mps, coast_s=av.traffic_coast_s)
        )
        self.members = MemberVelocity()
        self._psi_ref: float | None = None
        self._against: dict[int, str | None] = {s: None for s in self.sysids}
        lo, hi = self.speed_band
        self.trim_speed_mps = min(max(self.lead_speed, lo), hi)
        """The speed a UAV with a reported fault flies (the leader's nominal, in the band)."""
        self._fault_reported: set[int] = set()
        self._fault_since: dict[int, float] = {}
        self.index_min_members = neighbours.MEMBER_INDEX_MIN
        """Members from which each UAV sees only the members that can matter to it."""
        self.quiet_batch = True
        """From ``index_min_members`` members, the quiet followers' nominal commands are
        computed together (:mod:`mavform.laws.quiet`; False: one by one, the same bits)."""
        self.clear_batch = True
        """UAVs the screen finds clear fly the nominal with the closest approach of
        :meth:`SafetyFilter.clear_look_ahead` (False: :meth:`SafetyFilter.step`, the same bits)."""
        self._at_rest: set[int] = set(self.sysids)
        """UAVs whose core impedance state is exactly zero (``+0.0`` throughout); kept
        while :attr:`_batching`, emptied on a tick without it."""
        self._batching = False
        """This tick computes the quiet followers' nominals together."""
        self._pi_gains = quiet.PiGains(
            float(self.k1p),
            float(self.k1i),
            float(self.k2p),
            float(self.k2i),
            self.d_m,
            self.slot_rate_mps,
            self.lateral_max_mps,
            self.rejoin_rate_rps,
            float(self.speed_band[0]),
            float(self.speed_band[1]),
        )
        self._rest_outputs: dict[float, tuple[float, float, bool] | None] = {}

    def report_fault(self, sysid: int, active: bool) -> None:
        """A UAV's actuator fault was reported (``active``) or cleared.

        From the next tick the UAV flies :attr:`trim_speed_mps` for
        ``fault_trim_hold_s``; a clear ends the hold.
        """
        if active:
            self._fault_reported.add(sysid)
        else:
            self._fault_reported.discard(sysid)
            self._fault_since.pop(sysid, None)

    def _trim_hold(self, sysid: int, t_s: float) -> bool:
        """Whether ``sysid`` flies its trim speed this tick (a fault reported, hold running)."""
        if sysid in self._fault_reported:
            self._fault_reported.discard(sysid)
            self._fault_since[sysid] = t_s
        since = self._fault_since.get(sysid)
        if since is None:
            return False
        if t_s - since >= self.config.fault_trim_hold_s:
            del self._fault_since[sysid]
            return False
        return True

    def reset_follower(self, sysid: int) -> None:
        """Zero a follower's integrators (its slot changed, or its link returned)."""
        self.int_f[sysid] = 0.0
        self.int_l[sysid] = 0.0
        self.members.forget(sysid)

    def set_slot(self, sysid: int, forward_m: float, lateral_m: float) -> None:
        """Move a follower's slot (eq 2's d_f^d, d_l^d) and zero its integrators."""
        self.slot_f[sysid] = forward_m
        self.slot_l[sysid] = lateral_m
        self.reset_follower(sysid)

    def _matrices(self, dt_s: float) -> ZohFloats:
        key = round(float(dt_s), 9)
        mats = self._zoh.get(key)
        if mats is None:
            ad, bd = impedance_zoh(self._impedance, key)
            mats = zoh_floats(ad, bd)
            self._zoh[key] = mats
        return mats

    def _force(self, d: float) -> float:
        if not d < self.d_max:
            return 0.0
        return float(self.force_gain * (self.d_max - d) ** self.alpha)

    def _core(
        self,
        sysid: int,
        own: VehicleState,
        obstacles: Sequence[tuple[str, float, float]],
        dt: float,
        enabled: bool,
        closest_m: float = math.inf,
    ) -> tuple[float, float, bool, str | None, float]:
        """Eq 10-13, held sides, damped Phi^-1: (v_v, omega_v, active, nearest, closest).

        ``closest_m``: the closest of the obstacles not in ``obstacles`` (inf: none).
        """
        cfg = self.config
        n, e, psi = own.north_m, own.east_m, own.heading_rad
        best_l = best_r = math.inf
        closest = closest_m
        who_l: str | None = None
        who_r: str | None = None
        release = self.d_max + cfg.side_hold_m
        members = cfg.core_members
        for ident, on, oe in obstacles:
            dn, de = on - n, oe - e
            d = math.hypot(dn, de)
            if d < closest:
                closest = d
            if not members and ident.startswith("uav-"):
                continue  # members: the look-ahead's (it predicts their motion)
            key = (sysid, ident)
            if d < self.d_max:
                right = self.core_sides.get(key)
                if right is None:
                    right = _wrap(math.atan2(de, dn) - psi) >= 0.0
                    self.core_sides[key] = right
                if right and d < best_r:
                    best_r, who_r = d, ident
                elif not right and d < best_l:
                    best_l, who_l = d, ident
            elif d > release:
                self.core_sides.pop(key, None)
        if enabled:
            f_l, f_r = self._force(best_l), self._force(best_r)
        else:
            f_l = f_r = 0.0
        x = self.filt[sysid]
        y2, y2d, y3, y3d = impedance_step(x, f_l, f_r, self._matrices(dt))
        if self._batching:
            if _all_plus_zero(x):
                self._at_rest.add(sysid)
            else:
                self._at_rest.discard(sysid)
        in_range = f_l > 0.0 or f_r > 0.0
        v_v, w_v, active = self._core_outputs(y2, y2d, y3, y3d, in_range)
        nearest = who_r if best_r <= best_l else who_l
        return v_v, w_v, active, nearest if in_range else None, closest

    def _core_outputs(
        self, y2: float, y2d: float, y3: float, y3d: float, in_range: bool
    ) -> tuple[float, float, bool]:
        """The core's (v_v, omega_v, active) from its impedance outputs (eq 12-13, scaled)."""
        cfg = self.config
        wn = self.omega_n
        amp = max(math.hypot(y2, y2d / wn), math.hypot(y3, y3d / wn))
        active = in_range or amp > cfg.active_threshold
        v_v = cfg.speed_scale_mps * max(y2, 0.0)
        w_v = cfg.turn_scale_rps * y3
        return v_v, w_v, active

    def _rest(self, dt: float) -> tuple[float, float, bool] | None:
        """The core's outputs for a UAV at rest and out of reach (no force), or None.

        None when a zero state is not a fixed point of the step (it always is for a
        stable impedance: every sum holds a ``+0.0`` term), so no UAV is batched.
        """
        mats = self._matrices(dt)
        key = round(float(dt), 9)
        if key not in self._rest_outputs:
            x = [0.0] * 8
            y = impedance_step(x, 0.0, 0.0, mats)
            ok = _all_plus_zero(x) and _all_plus_zero(list(y))
            self._rest_outputs[key] = self._core_outputs(*y, False) if ok else None
        return self._rest_outputs[key]

    def _members_that_matter(
        self, now: Mapping[int, VehicleState], member_vel: Mapping[int, tuple[float, float]]
    ) -> tuple[list[list[int]] | None, list[float] | None]:
        """Per member (``now``'s order), the other members that can change its command.

        With them, unless ``core_members``, each member's distance to its nearest
        other member (:func:`neighbours.nearest_member_m`): all the core needs of
        the members then, so that it loops over the traffic only.

        ``None`` (every member matters) below :data:`neighbours.MEMBER_INDEX_MIN`
        members or when a state or velocity is not finite. Beyond the radius a
        member cannot: enter the filter's near set (``d_safe + (v_o + v_hi) H_m``),
        be its closest approach (beyond the nearest member's distance plus
        ``(v_o + v) H_m``, the most two straight tracks close in ``H_m``), be the
        core's closest obstacle, or (``core_members``) be within its side release
        distance. Only members are left out: the traffic is always seen.
        """
        n = len(now)
        if n < self.index_min_members:
            return None, None
        cfg = self.config
        h_m = self.safety.config.member_horizon_s
        v_o = max((math.hypot(vn, ve) for vn, ve in member_vel.values()), default=0.0)
        if not math.isfinite(v_o):
            return None, None
        v_hi = max(self.speed_band[1], self.trim_speed_mps)
        floor = self.safety.config.d_safe_m + (v_o + v_hi) * h_m
        if cfg.core_members:
            floor = max(floor, self.d_max + cfg.side_hold_m)
        states = list(now.values())
        north = np.array([st.north_m for st in states])
        east = np.array([st.east_m for st in states])
        found = neighbours.neighbourhoods(
            north,
            east,
            np.full(n, floor),
            np.array([(v_o + abs(st.speed_mps)) * h_m for st in states]),
            nearest=not cfg.core_members,
        )
        return (None, None) if found is None else found

    def _release_core_sides(self, sysid: int, seen: Sequence[tuple[str, float, float]]) -> None:
        """Drop the core sides ``sysid`` holds on members left out this tick (beyond release)."""
        if not self.core_sides:
            return
        kept = {p[0] for p in seen}
        for key in [k for k in self.core_sides if k[0] == sysid and k[1].startswith("uav-")]:
            if key[1] not in kept:
                del self.core_sides[key]

    def step(
        self,
        t_s: float,
        dt: float,
        now: Mapping[int, VehicleState],
        raw: Mapping[int, VehicleState],
        traffic: Sequence[Obstacle],
    ) -> ProtectedStep:
        """Commands for every UAV from states carried to ``t_s`` (``now``) and the traffic.

        ``raw`` are the same states as received (not dead-reckoned): they feed
        the members' velocity estimates.
        """
        cfg = self.config
        enabled = cfg.enabled
        tracks = self.traffic_input.update(t_s, traffic)
        # Every member's position now and its velocity for the look-ahead.
        member_vel: dict[int, tuple[float, float]] = {}
        for sid, st in now.items():
            r = raw.get(sid, st)
            reported = (
                st.speed_mps * math.cos(st.heading_rad),
                st.speed_mps * math.sin(st.heading_rad),
            )
            member_vel[sid] = self.members.update(sid, r.time_s, r.north_m, r.east_m, reported)
        member_pos = [(f"uav-{sid}", st.north_m, st.east_m) for sid, st in now.items()]
        track_pos = [(o.ident, o.north_m, o.east_m) for o in tracks]
        # The filter's obstacles, made once a tick: each UAV sees the other members that
        # can matter to it (all of them in a small formation), then the traffic (the same
        # objects, in the same order, for every UAV).
        member_obs: list[FilterObstacle] = []
        track_obs: list[FilterObstacle] = []
        live: set[object] = set()
        if enabled:
            member_obs = [
                FilterObstacle(f"uav-{o}", st.north_m, st.east_m, *member_vel[o], True)
                for o, st in now.items()
            ]
            track_obs = [
                FilterObstacle(t.ident, t.north_m, t.east_m, t.north_mps, t.east_mps)
                for t in tracks
            ]
            live = {ob.key for ob in member_obs} | {ob.key for ob in track_obs}
            self.safety.note_members(ob.key for ob in member_obs)
        index = {sid: i for i, sid in enumerate(now)}
        matter, nearest_m = self._members_that_matter(now, member_vel)
        lead_state = now.get(self.leader_sysid)
        if self._psi_ref is None and lead_state is not None:
            self._psi_ref = lead_state.heading_rad
        elif self._psi_ref is not None:
            self._psi_ref = _wrap(self._psi_ref + self.lead_turn * dt)
        # Pass 1: every UAV's nominal command (core, PI law). It reads and writes only that
        # UAV's own state, as does the filter, so the filter can run after all of them.
        # From MEMBER_INDEX_MIN members the quiet followers' nominals come from one batch.
        self._batching = self.quiet_batch and nearest_m is not None
        batch: dict[int, _Nominal] = {}
        if self._batching and nearest_m is not None:
            batch = self._quiet_nominals(now, dt, enabled, matter, nearest_m, index, track_pos)
        else:
            self._at_rest.clear()
        nominal: dict[int, _Nominal] = {}
        for sid in self.sysids:
            own = now.get(sid)
            if own is not None:
                nom_q = batch.get(sid)
                nominal[sid] = (
                    nom_q
                    if nom_q is not None
                    else self._nominal(
                        sid,
                        own,
                        now,
                        t_s,
                        dt,
                        enabled,
                        matter,
                        nearest_m,
                        index,
                        member_pos,
                        track_pos,
                    )
                )
        # Pass 2: from MEMBER_INDEX_MIN members, one screen of every UAV's obstacles.
        screened: dict[int, Screened] = {}
        if enabled and matter is not None:
            table = ObstacleTable.of(self.safety.config, member_obs + track_obs)
            n_members = len(member_obs)
            traffic_rows = list(range(n_members, n_members + len(track_obs)))
            items = []
            for sid, nom in nominal.items():
                own = nom.own
                rows = (
                    nom.near_i
                    if nom.near_i is not None
                    else [j for j in range(n_members) if j != nom.i_own]
                )
                items.append(
                    ScreenItem(
                        sid,
                        own.north_m,
                        own.east_m,
                        own.heading_rad,
                        own.speed_mps,
                        nom.v_nom,
                        nom.w_nom,
                        (nom.lo, nom.hi),
                        rows + traffic_rows,
                    )
                )
            screened = dict(
                zip(
                    nominal,
                    screen(self.safety.config, self.safety.sides, table, items),
                    strict=True,
                )
            )
        # Pass 3: the look-ahead filter, the integrators, the diagnostics.
        commands: dict[int, VelocityCommand] = {}
        followers: dict[int, tuple] = {}
        avoidance: dict[int, AvoidanceDiagnostics] = {}
        for sid in self.sysids:
            nom_or_none = nominal.get(sid)
            is_leader = sid == self.leader_sysid
            if nom_or_none is None:
                # No state: fly on as the paper law does (the arc; followers at v_L).
                if is_leader:
                    commands[sid] = VelocityCommand(sid, self.lead_speed, self.lead_turn)
                else:
                    commands[sid] = VelocityCommand(sid, self.lead_speed, 0.0)
                    followers[sid] = self._follower_tuple(
                        "no_state",
                        math.nan,
                        math.nan,
                        self.lead_speed,
                        0.0,
                        0.0,
                        0.0,
                        False,
                        None,
                        math.inf,
                        False,
                    )
                continue
            nom = nom_or_none
            own = nom.own
            lo_i, hi_i, w_max = nom.lo, nom.hi, nom.w_max
            if enabled:
                near_hint = clear = False
                pre = screened.get(sid)
                if pre is not None:
                    obs, near_hint, clear = pre
                else:
                    obs = self._filter_obstacles(nom, member_obs, track_obs)
                if clear and self.clear_batch:
                    # The filter's decision would be the nominal (SafetyFilter.clear_look_ahead).
                    v_cmd, w_cmd = nom.v_nom, nom.w_nom
                    f_active, feasible, engaged, f_against = False, True, False, None
                    cpa_m, t_cpa = self.safety.clear_look_ahead(
                        own.north_m, own.east_m, own.heading_rad, own.speed_mps, obs
                    )
                else:
                    dec = self.safety.step(
                        sid,
                        own.north_m,
                        own.east_m,
                        own.heading_rad,
                        own.speed_mps,
                        nom.v_nom,
                        nom.w_nom,
                        (lo_i, hi_i),
                        obs,
                        live_keys=live,
                        near_hint=near_hint,
                        members_noted=True,
                    )
                    v_cmd, w_cmd = dec.speed_mps, dec.turn_rate_rps
                    f_active, feasible = dec.active, dec.feasible
                    cpa_m, t_cpa = dec.cpa_m, dec.t_cpa_s
                    engaged = bool(dec.engaged)
                    f_against = dec.against if engaged else None
            else:
                v_cmd, w_cmd = nom.v_nom, nom.w_nom
                f_active, feasible, cpa_m, t_cpa = False, True, math.inf, math.nan
                engaged, f_against = False, None
            v_cmd = min(max(v_cmd, lo_i), hi_i)
            w_cmd = max(-w_max, min(w_max, w_cmd))
            # Avoiding: the core's force acts, or an encounter is held (the filter may
            # fly the nominal, but the formation yields until the obstacle is behind).
            active = nom.core_active or engaged or f_active
            if not active:
                self._against[sid] = None
            elif f_against is not None:
                self._against[sid] = str(f_against)
            elif nom.core_nearest is not None:
                self._against[sid] = nom.core_nearest
            ok, e_f, e_l = nom.ok, nom.e_f, nom.e_l
            if not is_leader:
                if not self.anti_windup or not (nom.saturated or active or not ok):
                    self.int_f[sid] += (e_f if ok else 0.0) * dt
                    self.int_l[sid] += (e_l if ok else 0.0) * dt
                followers[sid] = self._follower_tuple(
                    "ok" if ok else "no_leader",
                    e_f,
                    e_l,
                    nom.v_star if ok else self.lead_speed,
                    nom.w_star if ok else self.lead_turn,
                    nom.v_v,
                    nom.w_v,
                    active,
                    self._against[sid],
                    nom.closest,
                    nom.saturated,
                )
            commands[sid] = VelocityCommand(sid, v_cmd, w_cmd)
            avoidance[sid] = AvoidanceDiagnostics(
                sid,
                active,
                self._against[sid],
                nom.closest,
                cpa_m,
                t_cpa,
                f_active,
                feasible,
                nom.v_v,
                nom.w_v,
            )
        return ProtectedStep(commands, followers, avoidance)

    @staticmethod
    def _filter_obstacles(
        nom: _Nominal, member_obs: list[FilterObstacle], track_obs: list[FilterObstacle]
    ) -> list[FilterObstacle]:
        """The filter's obstacles for one UAV: the members that can matter, then the traffic."""
        if nom.near_i is None:
            obs = [ob for j, ob in enumerate(member_obs) if j != nom.i_own]
        else:
            obs = [member_obs[j] for j in nom.near_i]
        obs += track_obs
        return obs

    def _nominal(
        self,
        sid: int,
        own: VehicleState,
        now: Mapping[int, VehicleState],
        t_s: float,
        dt: float,
        enabled: bool,
        matter: list[list[int]] | None,
        nearest_m: list[float] | None,
        index: Mapping[int, int],
        member_pos: list[tuple[str, float, float]],
        track_pos: list[tuple[str, float, float]],
    ) -> _Nominal:
        """One UAV's nominal command: the core (eq 10-13) and the PI law (eq 8) or the arc.

        ``nearest_m`` (when the members' nearest distances are known and the core
        ignores members): the core sees the traffic only, from that closest distance.
        """
        cfg = self.config
        v_lo, v_hi = self.speed_band
        is_leader = sid == self.leader_sysid
        w_max = float(
            coordinated_turn_rate_rps_scalar(own.speed_mps, self.bank_rad, min_speed_mps=0.1)
        )
        i_own = index[sid]
        near_i = matter[i_own] if matter is not None else None
        closest_member = math.inf
        if nearest_m is not None:
            # The core does not act on members (not core_members): of them it needs only
            # the closest distance, and no side is held on a member to release.
            others = track_pos
            closest_member = nearest_m[i_own]
        elif near_i is None:
            others = [p for j, p in enumerate(member_pos) if j != i_own] + track_pos
        else:
            others = [member_pos[j] for j in near_i]
            self._release_core_sides(sid, others)
            others += track_pos
        v_v, w_v, core_active, core_nearest, closest = self._core(
            sid, own, others, dt, enabled, closest_member
        )
        # A reported fault: the speed held at trim while the MRAC accommodates it (the
        # filter keeps the heading to bend; the PI's forward demand is not flown).
        trim_hold = self._trim_hold(sid, t_s)
        lo_i, hi_i = (self.trim_speed_mps,) * 2 if trim_hold else (v_lo, v_hi)
        saturated = False
        ok = True
        e_f = e_l = math.nan
        # In an encounter with traffic the formation yields: no return to the planned
        # heading (leader) and no error feedback (followers fly parallel to their
        # leader), while the filter holds a side against traffic or traffic is within
        # d_max (the core's force acts): a UAV never chases its slot alongside traffic.
        # Against members the formation law keeps acting (the filter bends it): two
        # members that must swap sides then pass each other instead of flying on
        # side by side.
        near_traffic = core_nearest is not None and not core_nearest.startswith("uav-")
        yielding = enabled and (self.safety.holds(sid, traffic_only=True) or near_traffic)
        if is_leader:
            err = 0.0 if self._psi_ref is None else _wrap(self._psi_ref - own.heading_rad)
            v_star = self.lead_speed
            w_star = self.lead_turn + (0.0 if yielding else cfg.leader_return_gain * err)
        else:
            lead = now.get(self._leader_of[sid])
            ok = lead is not None
            if lead is not None:
                v_star, w_star, saturated, e_f, e_l = self._pi(sid, own, lead, w_max, yielding)
            else:
                v_star, w_star = self.lead_speed, self.lead_turn
        saturated = saturated or trim_hold
        v_nom = min(max(v_star + v_v, lo_i), hi_i)
        w_nom = max(-w_max, min(w_max, w_star + w_v))
        return _Nominal(
            own,
            w_max,
            i_own,
            near_i,
            v_v,
            w_v,
            core_active,
            core_nearest,
            closest,
            lo_i,
            hi_i,
            saturated,
            ok,
            e_f,
            e_l,
            v_star,
            w_star,
            v_nom,
            w_nom,
        )

    def _quiet_nominals(
        self,
        now: Mapping[int, VehicleState],
        dt: float,
        enabled: bool,
        matter: list[list[int]] | None,
        nearest_m: list[float],
        index: Mapping[int, int],
        track_pos: list[tuple[str, float, float]],
    ) -> dict[int, _Nominal]:
        """The nominals of the quiet followers (:mod:`mavform.laws.quiet`), by sysid.

        Quiet: its state and its leader's known and finite, its core at rest
        (:attr:`_at_rest`) and holding no side, no traffic within ``d_max``, no
        fault held at trim, no side held by the filter against traffic (so it does
        not yield). For it :meth:`_nominal` would change no state and give the
        core's rest outputs and the PI law's command; these are those bits.
        The others are left to :meth:`_nominal`.
        """
        rest = self._rest(dt)
        if rest is None:
            return {}
        v_v, w_v, core_active = rest
        at_rest = self._at_rest
        # Out of the batch, before any array: sides held by the core, faults held at trim,
        # sides held by the filter against traffic (the UAV yields).
        out_of_it: set[Hashable] = {key[0] for key in self.core_sides}
        out_of_it |= self._fault_reported
        out_of_it |= self._fault_since.keys()
        if enabled:
            holds = self.safety.holds
            out_of_it |= {u for u in self.safety.holding() if holds(u, traffic_only=True)}
        leader_of = self._leader_of
        sids: list[int] = []
        owns: list[VehicleState] = []
        leads: list[VehicleState] = []
        for sid in self.follower_sysids:
            if sid not in at_rest or sid in out_of_it:
                continue
            own = now.get(sid)
            lead = now.get(leader_of[sid])
            if own is None or lead is None:
                continue
            sids.append(sid)
            owns.append(own)
            leads.append(lead)
        if not sids:
            return {}
        own_a = np.array(
            [(st.north_m, st.east_m, st.heading_rad, st.speed_mps) for st in owns], dtype=float
        ).reshape(len(sids), 4)
        lead_a = np.array(
            [
                (st.north_m, st.east_m, st.heading_rad, st.speed_mps, st.turn_rate_rps)
                for st in leads
            ],
            dtype=float,
        ).reshape(len(sids), 5)
        finite = np.isfinite(own_a).all(axis=1) & np.isfinite(lead_a).all(axis=1)
        closest_l = [nearest_m[index[sid]] for sid in sids]
        if track_pos:
            # The core's loop (_core) over the traffic: the closest distance, and whether
            # any traffic is within d_max (then the core takes a side: not quiet).
            d_max = self.d_max
            hypot = math.hypot
            for k, (own, ok) in enumerate(zip(owns, finite.tolist(), strict=True)):
                if not ok:
                    continue
                n, e = own.north_m, own.east_m
                closest = closest_l[k]
                for ident, on, oe in track_pos:
                    d = hypot(on - n, oe - e)
                    if d < closest:
                        closest = d
                    if ident.startswith("uav-"):
                        continue
                    if d < d_max:
                        finite[k] = False
                        break
                closest_l[k] = closest
        if not finite.all():
            keep = np.flatnonzero(finite)
            if keep.size == 0:
                return {}
            picked = keep.tolist()
            sids = [sids[k] for k in picked]
            owns = [owns[k] for k in picked]
            closest_l = [closest_l[k] for k in picked]
            own_a, lead_a = own_a[keep], lead_a[keep]
        w_max = coordinated_turn_rate_rps_scalar(own_a[:, 3], self.bank_rad, min_speed_mps=0.1)
        assert isinstance(w_max, np.ndarray)
        pi = quiet.pi_law(
            self._pi_gains,
            quiet.PiInputs(
                own_a[:, 0],
                own_a[:, 1],
                own_a[:, 2],
                lead_a[:, 0],
                lead_a[:, 1],
                lead_a[:, 2],
                lead_a[:, 3],
                lead_a[:, 4],
                np.array([self.slot_f[s] for s in sids]),
                np.array([self.slot_l[s] for s in sids]),
                np.array([self.int_f[s] for s in sids]),
                np.array([self.int_l[s] for s in sids]),
                w_max,
            ),
        )
        v_lo, v_hi = self.speed_band
        v_nom = quiet.py_min(quiet.py_max(pi.v_star_mps + v_v, v_lo), v_hi)
        w_nom = quiet.py_max(-w_max, quiet.py_min(w_max, pi.omega_star_rps + w_v))
        out: dict[int, _Nominal] = {}
        for sid, own, closest, w_m, sat, e_f, e_l, v_s, w_s, v_n, w_n in zip(
            sids,
            owns,
            closest_l,
            w_max.tolist(),
            pi.saturated.tolist(),
            pi.e_f_m.tolist(),
            pi.e_l_m.tolist(),
            pi.v_star_mps.tolist(),
            pi.omega_star_rps.tolist(),
            v_nom.tolist(),
            w_nom.tolist(),
            strict=True,
        ):
            i_own = index[sid]
            out[sid] = _Nominal(
                own,
                w_m,
                i_own,
                matter[i_own] if matter is not None else None,
                v_v,
                w_v,
                core_active,
                None,
                closest,
                v_lo,
                v_hi,
                sat,
                True,
                e_f,
                e_l,
                v_s,
                w_s,
                v_n,
                w_n,
            )
        return out

    @staticmethod
    def _follower_tuple(*fields: object) -> tuple:
        return fields

    def _pi(
        self, sid: int, own: VehicleState, lead: VehicleState, w_max: float, yielding: bool
    ) -> tuple[float, float, bool, float, float]:
        """Eq 2 and eq 8 (corrected) with limits: (v*, omega*, saturated, e_f, e_l).

        ``yielding``: the error feedback is left out (only the leader's motion is
        fed forward), so the follower flies parallel to its leader.
        """
        dx, dy = own.north_m - lead.north_m, own.east_m - lead.east_m
        ep = own.heading_rad - lead.heading_rad
        cl, sl = math.cos(lead.heading_rad), math.sin(lead.heading_rad)
        dm = self.d_m
        d_f = dx * cl + dy * sl + dm * math.cos(ep)
        d_l = -dx * sl + dy * cl + dm * math.sin(ep)
        e_f, e_l = d_f - self.slot_f[sid], d_l - self.slot_l[sid]
        e_psi = _wrap(ep)
        lw = lead.turn_rate_rps
        # The leader's turn moves the slot at d_l omega_L, d_f omega_L: bounded, so a
        # leader that jinks to avoid does not swing its followers beyond what they can fly.
        ff_f = max(-self.slot_rate_mps, min(self.slot_rate_mps, -d_l * lw))
        ff_l = max(-self.slot_rate_mps, min(self.slot_rate_mps, d_f * lw))
        a_fb = 0.0 if yielding else -(self.k1p * e_f + self.k1i * self.int_f[sid])
        # The forward demand bounded to the speed band: a follower ahead of its slot
        # slows down to wait for it, it never turns around to fly back to it.
        v_lo, v_hi = self.speed_band
        a_ff = lead.speed_mps + ff_f
        a_lim = max(v_lo - a_ff, min(v_hi - a_ff, a_fb))
        a = a_lim + a_ff
        # The lateral correction bounded to a rejoin intercept (a saturation: integrators hold).
        b_fb = 0.0 if yielding else -(self.k2p * e_l + self.k2i * self.int_l[sid])
        b_lim = max(-self.lateral_max_mps, min(self.lateral_max_mps, b_fb))
        b = b_lim + ff_l
        ce, se = math.cos(e_psi), math.sin(e_psi)
        v_raw = ce * a + se * b
        w_raw = (-se * a + ce * b) / dm
        v_pi = min(max(v_raw, v_lo), v_hi)
        w_lim = min(w_max, self.rejoin_rate_rps)
        w_pi = min(max(w_raw, -w_lim), w_lim)
        saturated = v_pi != v_raw or w_pi != w_raw or b_lim != b_fb or a_lim != a_fb
        return v_pi, w_pi, saturated, e_f, e_l
