"""What the map page shows, as JSON: bus payloads and run files in, one frame out (pure).

The page (``mavform/web/static``) draws whatever a *frame* says; this module
builds frames. A frame (schema ``mavform.webframe/1``) holds, per fleet, every
vehicle (position, heading psi and speed v of eq 1, mode, link, faults, MRAC),
each follower's slot (d_f, d_l of eq 2) placed in the world behind its leader
and its error e_f, e_l, the avoidance state (eq 9-13: active, against whom,
the closest distance), the predicted closest approach of each vehicle to the
traffic and the other vehicles, the obstacles with their d_min and d_max rings
(eq 10-11), and the last events. :class:`FleetMap` folds the bus's payloads
(``mavform.state/1``, ``mavform.formation/1``, ``mavform.event/1`` and the
``config`` queryable's answer) into one; :mod:`mavform.web.replay` builds the
same frames from a run directory, so the page has one drawing path.

Frames use the scenario's local frame (north, east of home, metres; the page
draws east to the right and north up). Floats are rounded to what the page can
show (centimetres, 1e-4 rad) to keep 250 vehicles at 10 Hz light.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

SCHEMA_FRAME = "mavform.webframe/1"
"""Schema name of a frame sent to the page."""

STALE_S = 2.0
"""A vehicle whose last state is this much older than its fleet's newest sample is stale, s."""


@dataclass(frozen=True)
class MapOptions:
    """How much history a :class:`FleetMap` keeps and how far it predicts."""

    trail_points: int = 240
    """Trail points kept per vehicle."""
    trail_spacing_s: float = 0.5
    """Simulation time between two trail points, s."""
    events_kept: int = 200
    """Events kept (the page's log)."""
    events_per_frame: int = 30
    """The last events sent in every frame (the page merges them by ``seq``)."""
    cpa_horizon_s: float = 60.0
    """How far ahead the closest approach is predicted, s (straight lines)."""

    def __post_init__(self) -> None:
        if self.trail_points < 1 or self.events_kept < 1 or self.events_per_frame < 0:
            raise ValueError("trail_points and events_kept must be positive")
        if not (self.trail_spacing_s >= 0.0 and self.cpa_horizon_s > 0.0):
            raise ValueError("trail_spacing_s must be >= 0 and cpa_horizon_s > 0")


@dataclass(frozen=True)
class ObstacleTrack:
    """One obstacle or traffic of the scenario: a straight line at constant velocity."""

    ident: str
    """``traffic-<icao>`` (the name the avoidance uses, eq 10)."""
    north_m: float
    """North of home at t = 0, m."""
    east_m: float
    """East of home at t = 0, m."""
    north_mps: float
    """Velocity north, m/s."""
    east_mps: float
    """Velocity east, m/s."""

    def position_m(self, t_s: float) -> tuple[float, float]:
        """``(north_m, east_m)`` at ``t_s``."""
        return self.north_m + self.north_mps * t_s, self.east_m + self.east_mps * t_s


@dataclass(frozen=True)
class FleetConfigView:
    """What the map needs of a fleet's scenario (the ``config`` queryable's answer)."""

    scenario: str
    """The scenario's name."""
    leader: int | None
    """The formation's leader."""
    d_min_m: float | None
    """Avoidance's minimum distance d_min (eq 10-11), m."""
    d_max_m: float | None
    """Avoidance's activation distance d_max (eq 10), m."""
    avoidance: bool
    """Whether the avoidance term is on."""
    mrac: bool | None
    """Whether the vehicles fly the MRAC (None: not said)."""
    control_point_m: float
    """The follower's control point D ahead of its centre of mass (eq 2), m."""
    obstacles: tuple[ObstacleTrack, ...]
    """The scenario's traffic."""
    slots: Mapping[int, tuple[float, float]]
    """Each follower's slot (d_f, d_l) at the time of the answer, m."""


def _float(value: Any) -> float | None:
    # type() is: bool is no number here, and this runs ~40 times per vehicle and frame.
    if type(value) is float:
        return value if value - value == 0.0 else None  # NaN and infinities give NaN
    if type(value) is int:
        return float(value)
    return None


def _int(value: Any) -> int | None:
    if isinstance(value, bool):
        return None
    if isinstance(value, int):
        return value
    if isinstance(value, str) and value.isdigit():
        return int(value)
    return None


def _dict(value: Any) -> dict[str, Any]:
    return value if isinstance(value, dict) else {}


def _r(value: Any, digits: int = 2) -> float | None:
    if type(value) is float and value - value == 0.0:
        return round(value, digits)
    f = _float(value)
    return None if f is None else round(f, digits)


def config_view(config: Mapping[str, Any]) -> FleetConfigView:
    """The map's view of a ``mavform.config/1`` answer (or :func:`scenario_json`'s dict).

    Tolerant: a missing or mistyped field gives None or a default, never an
    exception (the answer comes from the bus).
    """
    scenario = config.get("scenario") if isinstance(config.get("scenario"), dict) else config
    assert isinstance(scenario, Mapping)
    avoidance = _dict(scenario.get("avoidance"))
    outer = _dict(scenario.get("outer_loop"))
    inner = _dict(scenario.get("inner_loop"))
    obstacles = []
    for ob in scenario.get("obstacles") or []:
        if not isinstance(ob, dict):
            continue
        n, e = _float(ob.get("north_m")), _float(ob.get("east_m"))
        if n is None or e is None:
            continue
        icao = _int(ob.get("icao_address")) or 0
        obstacles.append(
            ObstacleTrack(
                ident=f"traffic-{icao:06x}",
                north_m=n,
                east_m=e,
                north_mps=_float(ob.get("north_mps")) or 0.0,
                east_mps=_float(ob.get("east_mps")) or 0.0,
            )
        )
    slots: dict[int, tuple[float, float]] = {}
    for f in scenario.get("followers") or []:
        slot = f.get("slot") if isinstance(f, dict) else None
        sid = _int(f.get("sysid")) if isinstance(f, dict) else None
        if isinstance(slot, dict) and sid is not None:
            fwd, lat = _float(slot.get("forward_m")), _float(slot.get("lateral_m"))
            if fwd is not None and lat is not None:
                slots[sid] = (fwd, lat)
    live_slots = config.get("slots")
    if isinstance(live_slots, dict):  # the manager's current slots (after set_slot)
        for key, slot in live_slots.items():
            sid = _int(key)
            if sid is not None and isinstance(slot, dict):
                fwd, lat = _float(slot.get("forward_m")), _float(slot.get("lateral_m"))
                if fwd is not None and lat is not None:
                    slots[sid] = (fwd, lat)
    leader = config.get("leader")
    if not isinstance(leader, int) and isinstance(scenario.get("leader"), dict):
        leader = scenario["leader"].get("sysid")
    info = _dict(scenario.get("info"))
    name = scenario.get("name") or info.get("name") or ""
    mrac = inner.get("mrac")
    return FleetConfigView(
        scenario=str(name),
        leader=_int(leader),
        d_min_m=_float(avoidance.get("d_min_m")),
        d_max_m=_float(avoidance.get("d_max_m")),
        avoidance=bool(avoidance.get("enabled", True)),
        mrac=mrac if isinstance(mrac, bool) else None,
        control_point_m=_float(outer.get("control_point_m")) or 0.0,
        obstacles=tuple(obstacles),
        slots=slots,
    )


def slot_point_m(
    leader_north_m: float,
    leader_east_m: float,
    leader_heading_rad: float,
    slot_forward_m: float,
    slot_lateral_m: float,
) -> tuple[float, float]:
    """Where a follower's control point belongs: the slot (d_f, d_l) in the leader's axes (eq 2).

    ``d_f > 0`` ahead of the leader, ``d_l > 0`` to its right (heading psi
    from north toward east)::

        north = x_L + d_f cos psi_L - d_l sin psi_L
        east  = y_L + d_f sin psi_L + d_l cos psi_L
    """
    c, s = math.cos(leader_heading_rad), math.sin(leader_heading_rad)
    return (
        leader_north_m + slot_forward_m * c - slot_lateral_m * s,
        leader_east_m + slot_forward_m * s + slot_lateral_m * c,
    )


def control_point_m(
    north_m: float, east_m: float, heading_rad: float, distance_m: float
) -> tuple[float, float]:
    """The control point D ahead of a follower's centre of mass along its heading (eq 2)."""
    return (
        north_m + distance_m * math.cos(heading_rad),
        east_m + distance_m * math.sin(heading_rad),
    )


def closest_approach(
    rel_north_m: float,
    rel_east_m: float,
    rel_north_mps: float,
    rel_east_mps: float,
    horizon_s: float,
) -> tuple[float, float]:
    """``(t_s, distance_m)`` of the closest approach of two straight-line tracks.

    ``rel_*`` is the other's position and velocity minus one's own;
    ``t = -(p . v) / |v|^2`` clamped to ``[0, horizon_s]`` (0 when they do not
    close), distance ``|p + v t|``.
    """
    v2 = rel_north_mps * rel_north_mps + rel_east_mps * rel_east_mps
    t = 0.0
    if v2 > 1e-12:
        t = min(
            max(-(rel_north_m * rel_north_mps + rel_east_m * rel_east_mps) / v2, 0.0), horizon_s
        )
    return t, math.hypot(rel_north_m + rel_north_mps * t, rel_east_m + rel_east_mps * t)


def closest_approaches(
    own: np.ndarray, others: np.ndarray, horizon_s: float, exclude_self: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each row of ``own``, the row of ``others`` with the closest predicted approach.

    Rows are ``(north_m, east_m, north_mps, east_mps)``. Returns the index into
    ``others``, the time and the distance (vectorised :func:`closest_approach`);
    with ``exclude_self`` the two arrays are the same vehicles and a vehicle
    is never its own threat. Index -1 (distance inf) when there is none.
    """
    n = own.shape[0]
    if n == 0 or others.shape[0] == 0:
        empty = np.full(n, np.inf)
        return np.full(n, -1), empty.copy(), empty
    # Per component (n, m) arrays and squared distances: half the work of (n, m, 2) ones.
    dpn = others[None, :, 0] - own[:, None, 0]
    dpe = others[None, :, 1] - own[:, None, 1]
    dvn = others[None, :, 2] - own[:, None, 2]
    dve = others[None, :, 3] - own[:, None, 3]
    v2 = dvn * dvn + dve * dve
    closing = -(dpn * dvn + dpe * dve)
    t = np.divide(closing, v2, out=np.zeros_like(v2), where=v2 > 1e-12)
    np.clip(t, 0.0, horizon_s, out=t)
    dn = dpn + dvn * t
    de = dpe + dve * t
    d2 = dn * dn + de * de
    if exclude_self:
        d2[np.diag_indices(n)] = np.inf
    idx = d2.argmin(axis=1)
    rows = np.arange(n)
    best_d = np.sqrt(d2[rows, idx])
    return np.where(np.isfinite(best_d), idx, -1), t[rows, idx], best_d


def _velocity(state: Mapping[str, Any]) -> tuple[float, float] | None:
    v, psi = _float(state.get("speed_mps")), _float(state.get("heading_rad"))
    if v is None or psi is None:
        return None
    return v * math.cos(psi), v * math.sin(psi)


def fleet_frame(
    fleet: str,
    states: Mapping[int, Mapping[str, Any]],
    formation: Mapping[str, Any] | None,
    config: FleetConfigView | None,
    *,
    trails: Mapping[int, Sequence[tuple[float, float]]] | None = None,
    horizon_s: float = 60.0,
) -> dict[str, Any]:
    """One fleet of a frame from its latest states, formation and scenario (pure).

    ``states`` are ``mavform.state/1`` objects by sysid, ``formation`` the
    latest ``mavform.formation/1`` (or None). Slots come from the formation
    (the manager's current ones), else from the config. ``cpa`` of a vehicle
    is its predicted closest approach (within ``horizon_s``) to traffic or
    another vehicle, given when it falls within d_max (or 2 d_min when d_max
    is unknown), else null.
    """
    form = formation or {}
    followers: dict[int, Mapping[str, Any]] = {}
    for f in form.get("followers") or []:
        if isinstance(f, dict) and _int(f.get("sysid")) is not None:
            followers[int(f["sysid"])] = f
    t_values = [t for s in states.values() if (t := _float(s.get("t_s"))) is not None]
    form_t = _float(form.get("t_s"))
    if form_t is not None:
        t_values.append(form_t)
    t_s = max(t_values) if t_values else None
    leader = _int(form.get("leader"))
    if leader is None and config is not None:
        leader = config.leader
    d_max = config.d_max_m if config is not None else None
    d_min = config.d_min_m if config is not None else None
    threat_m = d_max if d_max is not None else (2.0 * d_min if d_min is not None else 100.0)
    ctrl_d = config.control_point_m if config is not None else 0.0

    obstacles = []
    if config is not None and t_s is not None:
        for ob in config.obstacles:
            n, e = ob.position_m(t_s)
            obstacles.append(
                {
                    "ident": ob.ident,
                    "north_m": round(n, 2),
                    "east_m": round(e, 2),
                    "north_mps": round(ob.north_mps, 3),
                    "east_mps": round(ob.east_mps, 3),
                }
            )

    # Straight-line tracks of the vehicles with a known position and velocity.
    tracked: list[int] = []
    rows: list[tuple[float, float, float, float]] = []
    for sid, s in states.items():
        pn, pe, vel = _float(s.get("north_m")), _float(s.get("east_m")), _velocity(s)
        if pn is not None and pe is not None and vel is not None:
            tracked.append(sid)
            rows.append((pn, pe, vel[0], vel[1]))
    own = np.array(rows, dtype=float).reshape(-1, 4)
    traffic = np.array(
        [(o["north_m"], o["east_m"], o["north_mps"], o["east_mps"]) for o in obstacles],
        dtype=float,
    ).reshape(-1, 4)
    cpa: dict[int, dict[str, Any]] = {}
    if own.shape[0]:
        for others, names, same in (
            (traffic, [o["ident"] for o in obstacles], False),
            (own, [f"uav-{s}" for s in tracked], True),
        ):
            idx, t_c, d_c = closest_approaches(own, others, horizon_s, exclude_self=same)
            for i, sid in enumerate(tracked):
                j = int(idx[i])
                if j < 0 or not d_c[i] <= threat_m:
                    continue
                old = cpa.get(sid)
                if old is not None and old["d_m"] <= d_c[i]:
                    continue
                tc = float(t_c[i])
                cpa[sid] = {
                    "against": names[j],
                    "t_s": round(tc, 2),
                    "d_m": round(float(d_c[i]), 2),
                    "north_m": round(float(own[i, 0] + own[i, 2] * tc), 2),
                    "east_m": round(float(own[i, 1] + own[i, 3] * tc), 2),
                    "other_north_m": round(float(others[j, 0] + others[j, 2] * tc), 2),
                    "other_east_m": round(float(others[j, 1] + others[j, 3] * tc), 2),
                }

    vehicles = []
    for sid in sorted(states):
        s = states[sid]
        link = _dict(s.get("link"))
        mrac = _dict(s.get("mrac"))
        faults = s.get("faults")
        st_t = _float(s.get("t_s"))
        v: dict[str, Any] = {
            "sysid": sid,
            "role": str(s.get("role") or ("leader" if sid == leader else "follower")),
            "t_s": st_t,
            "stale": bool(st_t is not None and t_s is not None and t_s - st_t > STALE_S),
            "north_m": _r(s.get("north_m")),
            "east_m": _r(s.get("east_m")),
            "alt_m": _r(s.get("alt_m"), 1),
            "heading_rad": _r(s.get("heading_rad"), 4),
            "speed_mps": _r(s.get("speed_mps")),
            "bank_rad": _r(s.get("bank_rad"), 4),
            "mode": str(s.get("mode") or "unknown"),
            "armed": bool(s.get("armed")),
            "link_ok": bool(link.get("ok", True)),
            "link_age_s": _r(link.get("last_rx_age_s")),
            "link_losses": _int(link.get("losses")) or 0,
            "faults": [str(x) for x in faults] if isinstance(faults, list) else [],
            "mrac": bool(mrac.get("enabled", False)),
            "mrac_gain_norm": _r(mrac.get("gain_norm"), 3),
            "cpa": cpa.get(sid),
            "slot": None,
        }
        f = followers.get(sid)
        slot: tuple[float, float] | None = None
        if f is not None:
            fwd, lat = _float(f.get("slot_forward_m")), _float(f.get("slot_lateral_m"))
            if fwd is not None and lat is not None:
                slot = (fwd, lat)
            against = f.get("avoidance_against")
            v.update(
                leader=_int(f.get("leader")),
                status=str(f.get("status") or "ok"),
                e_f_m=_r(f.get("e_f_m")),
                e_l_m=_r(f.get("e_l_m")),
                v_star_mps=_r(f.get("v_star_mps")),
                omega_star_rps=_r(f.get("omega_star_rps"), 4),
                v_v_mps=_r(f.get("v_v_mps")),
                omega_v_rps=_r(f.get("omega_v_rps"), 4),
                avoiding=bool(f.get("avoidance_active")),
                against=[str(a) for a in against] if isinstance(against, list) else [],
                closest_m=_r(f.get("closest_m"), 1),
            )
        if slot is None and config is not None and sid in config.slots and sid != leader:
            slot = config.slots[sid]
        lead_sid = v.get("leader") or leader
        lead = states.get(lead_sid) if lead_sid is not None else None
        if slot is not None and lead is not None:
            ln, le = _float(lead.get("north_m")), _float(lead.get("east_m"))
            lpsi = _float(lead.get("heading_rad"))
            if ln is not None and le is not None and lpsi is not None:
                sn, se = slot_point_m(ln, le, lpsi, slot[0], slot[1])
                v["slot"] = {
                    "forward_m": slot[0],
                    "lateral_m": slot[1],
                    "north_m": round(sn, 2),
                    "east_m": round(se, 2),
                }
                fn, fe = _float(s.get("north_m")), _float(s.get("east_m"))
                psi = _float(s.get("heading_rad"))
                if fn is not None and fe is not None and psi is not None:
                    cn, ce = control_point_m(fn, fe, psi, ctrl_d)
                    v["control_north_m"], v["control_east_m"] = round(cn, 2), round(ce, 2)
                    v["error_m"] = round(math.hypot(cn - sn, ce - se), 2)
        if trails is not None:
            v["trail"] = [[round(n, 1), round(e, 1)] for n, e in trails.get(sid, ())]
        vehicles.append(v)

    return {
        "fleet": fleet,
        "scenario": config.scenario if config is not None else None,
        "t_s": t_s,
        "leader": leader,
        "hold": bool(form.get("hold", False)),
        "d_min_m": d_min,
        "d_max_m": d_max,
        "avoidance": config.avoidance if config is not None else None,
        "configured": config is not None,
        "vehicles": vehicles,
        "obstacles": obstacles,
    }


def event_view(fleet: str, seq: int, event: Mapping[str, Any]) -> dict[str, Any]:
    """One event of the log: ``mavform.event/1`` reduced to what the page lists."""
    return {
        "seq": seq,
        "fleet": fleet,
        "t_s": _r(event.get("t_s"), 2),
        "kind": str(event.get("kind", "info")),
        "sysid": _int(event.get("sysid")),
        "detail": str(event.get("detail", ""))[:200],
    }


def make_frame(
    mode: str,
    fleets: Iterable[dict[str, Any]],
    events: Sequence[dict[str, Any]],
    *,
    full: bool,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The whole frame: ``mode`` (``live`` / ``replay``), fleets, events and ``full``.

    ``full`` frames carry trails and replace the page's event log; the others
    carry the last events only (merged by ``seq``).
    """
    fleet_list = list(fleets)
    return {
        "schema": SCHEMA_FRAME,
        "mode": mode,
        "full": full,
        "t_s": max((f["t_s"] for f in fleet_list if f["t_s"] is not None), default=None),
        "fleets": fleet_list,
        "events": list(events),
        **(extra or {}),
    }


class FleetMap:
    """The latest of every fleet on the bus, folded from decoded payloads (pure, not locked).

    :meth:`ingest` takes one decoded payload and its key; :meth:`set_config`
    the ``config`` answer of a fleet; :meth:`frame` builds the page's frame.
    ``version`` grows with every change, so a server sends only new frames.
    """

    def __init__(self, options: MapOptions | None = None) -> None:
        self.options = options or MapOptions()
        self.states: dict[str, dict[int, dict[str, Any]]] = {}
        """Latest ``mavform.state/1`` per fleet and sysid."""
        self.formations: dict[str, dict[str, Any]] = {}
        """Latest ``mavform.formation/1`` per fleet."""
        self.configs: dict[str, FleetConfigView] = {}
        """Each fleet's scenario, once its ``config`` was answered."""
        self.trails: dict[tuple[str, int], deque[tuple[float, float, float]]] = {}
        self.events: deque[dict[str, Any]] = deque(maxlen=self.options.events_kept)
        self.version = 0
        """Changes so far."""
        self.received = 0
        """Payloads taken."""
        self.ignored = 0
        """Payloads on keys or of schemas this map does not know."""
        self._seq = 0

    @property
    def fleets(self) -> list[str]:
        """Every fleet seen, sorted."""
        return sorted(set(self.states) | set(self.formations) | set(self.configs))

    def unconfigured(self) -> list[str]:
        """Fleets seen on the bus whose ``config`` is still unknown."""
        return [f for f in self.fleets if f not in self.configs]

    def ingest(self, key: str, payload: dict[str, Any]) -> bool:
        """Take one decoded payload from ``key`` (``mavform/<fleet>/...``); it is kept, not copied.

        Returns True when it ends a manager tick (a formation: the states of
        the tick came before it), so a server can push at once.
        """
        parts = key.split("/")
        if len(parts) < 3 or parts[0] != "mavform":
            self.ignored += 1
            return False
        fleet, kind = parts[1], parts[2]
        schema = payload.get("schema")
        if kind == "vehicle" and len(parts) == 5 and schema == "mavform.state/1":
            sid = _int(payload.get("sysid"))
            if sid is None:
                self.ignored += 1
                return False
            self.states.setdefault(fleet, {})[sid] = payload
            self._trail(fleet, sid, payload)
            tick_end = False
        elif kind == "formation" and schema == "mavform.formation/1":
            self.formations[fleet] = payload
            tick_end = True
        elif kind == "events" and schema == "mavform.event/1":
            self._seq += 1
            self.events.append(event_view(fleet, self._seq, payload))
            tick_end = False
        else:
            self.ignored += 1
            return False
        self.received += 1
        self.version += 1
        return tick_end

    def _trail(self, fleet: str, sysid: int, state: Mapping[str, Any]) -> None:
        t, n, e = (_float(state.get(k)) for k in ("t_s", "north_m", "east_m"))
        if t is None or n is None or e is None:
            return
        trail = self.trails.get((fleet, sysid))
        if trail is None:
            trail = self.trails[(fleet, sysid)] = deque(maxlen=self.options.trail_points)
        if trail and t < trail[-1][0]:
            trail.clear()  # time went back: a new run on the same fleet name
        if not trail or t - trail[-1][0] >= self.options.trail_spacing_s:
            trail.append((t, n, e))

    def set_config(self, fleet: str, config: Mapping[str, Any]) -> None:
        """Take the fleet's ``config`` answer (obstacles, d_min, d_max, slots)."""
        self.configs[fleet] = config_view(config)
        self.version += 1

    def frame(self, *, full: bool, extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """The page's frame of every fleet (``full``: with trails and the whole event log)."""
        fleets = []
        for fleet in self.fleets:
            states = self.states.get(fleet, {})
            trails = None
            if full:
                trails = {
                    sid: [(n, e) for _, n, e in self.trails.get((fleet, sid), ())] for sid in states
                }
            fleets.append(
                fleet_frame(
                    fleet,
                    states,
                    self.formations.get(fleet),
                    self.configs.get(fleet),
                    trails=trails,
                    horizon_s=self.options.cpa_horizon_s,
                )
            )
        events = list(self.events)
        if not full:
            events = events[len(events) - self.options.events_per_frame :]
        stats = {"received": self.received, "ignored": self.ignored}
        return make_frame(
            "live", fleets, events, full=full, extra={"stats": stats, **(extra or {})}
        )
