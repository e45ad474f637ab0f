"""Supervision glue: the manager's state as bus payloads, operator commands as manager actions.

:class:`Supervisor` sits between the ground loop (anything that implements
:class:`mavform.supervision.ports.GroundLoop`: the manager) and a bus
(:class:`mavform.supervision.bus.Bus`: a :class:`~mavform.supervision.bus.FleetBus`). It

- builds the documented payloads from the dataclasses of
  :mod:`mavform.supervision.schema` (``mavform.state/1``,
  ``mavform.formation/1``, ``mavform.event/1``) from the vehicles' links,
  the controller's diagnostics (e_f, e_l of eq 2, v*, omega* of eq 8, the
  avoidance increments v_v, omega_v of eq 13) and the active faults;
- answers the ``config`` (running scenario, current slots) and ``metrics``
  (live running metrics, rebuilt at most once per wall second) queryables;
- polls operator commands at the start of every manager tick (so a lockstep
  run without commands is unchanged) and carries them out: ``set_slot``
  changes a follower's slot (d_f, d_l of eq 2) at once; ``inject_fault`` /
  ``clear_fault`` travel over MAVLink like scheduled faults and are answered
  on the vehicle's COMMAND_ACK; ``hold`` stops the setpoints and sends every
  vehicle ``DO_SET_MODE`` LOITER, answered when all report LOITER; ``resume``
  zeroes the PI integrators (eq 8) and lets the links bring every vehicle
  back to OFFBOARD, answered when all fly OFFBOARD again.

Refused commands (authentication, replay) are answered and published by the
bus; the supervisor logs them in events.jsonl too. docs/supervision.md.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from mavform.laws.controller import ControllerError, ControllerOutput
from mavform.laws.neighbours import closest_pair_m
from mavform.laws.signals import VehicleState
from mavform.link.dialects import ModeRole, VehicleMode
from mavform.link.local_frame import ScenarioFrame
from mavform.outputs.metrics import SETTLE_S
from mavform.scenario.loader import Scenario
from mavform.supervision.bus import Bus
from mavform.supervision.commands import CommandKind, CommandResult, OperatorCommand
from mavform.supervision.ports import GroundLoop, LoopSettings, SlotControl, SupervisedVehicle
from mavform.supervision.schema import (
    EventMsg,
    FollowerFormation,
    FormationMsg,
    LinkHealth,
    MracStatus,
    VehicleLookahead,
    VehicleStateMsg,
)
from mavlayer.clock import SYSTEM_CLOCK, HostClock
from mavlayer.errors import MavformError
from mavlayer.geodesy import Home

log = logging.getLogger(__name__)

MAX_SLOT_OFFSET_M = 5000.0
"""Largest |d_f| or |d_l| an operator may ask for, m."""
ACK_WAIT_S = 3.0
"""Simulation time to wait for the vehicles' answer to a hold or a fault, s."""
RESUME_WAIT_S = 5.0
"""Simulation time to wait for every vehicle to fly OFFBOARD again, s."""
METRICS_CACHE_S = 1.0
"""The metrics queryable's answer is rebuilt at most this often (wall time), s."""


class SupervisionError(MavformError):
    """An operator command that cannot be carried out (answered ``failed``)."""


def set_follower_slot(
    controller: SlotControl, sysid: int, forward_m: float, lateral_m: float
) -> None:
    """Give follower ``sysid`` the slot (d_f, d_l) of eq 2; its integrators (eq 8) are zeroed.

    ``FormationController.set_slot`` validates and zeroes the integrators; its
    ControllerError (unknown follower, non-finite value) becomes a
    :class:`SupervisionError`, and nothing changes then.
    """
    try:
        controller.set_slot(sysid, forward_m, lateral_m)
    except ControllerError as exc:
        raise SupervisionError(str(exc)) from exc


FAILSAFE_MODE_NAMES = frozenset(("LOITER", "CIRCLE", "RTL"))
"""Mode names an autopilot's own failsafe goes to (PX4 AUTO.LOITER; ArduPlane LOITER, CIRCLE,
RTL; the roles in :data:`mavform.link.dialects.FAILSAFE_ROLES`)."""


def _in_role(mode: VehicleMode | None, role: ModeRole) -> bool:
    return mode is not None and mode.role is role


def scenario_json(scenario: Scenario) -> dict[str, Any]:
    """The scenario as a JSON-ready dict (``name`` first, then every section)."""
    return {"name": scenario.name, **dataclasses.asdict(scenario)}


def event_payload(event: Mapping[str, Any], held: bool = False) -> EventMsg:
    """A manager/link event dict (``event``, ``time_s``, ``sysid``, ...) as ``mavform.event/1``.

    ``left_offboard`` (PX4) and ``left_guided`` (ArduPlane) are the vehicle's own
    failsafe when it went to a hold or return mode (PX4's LOITER, ArduPlane's
    LOITER, CIRCLE or RTL) unless an operator hold asked for it: ``failsafe``,
    else ``mode_changed``.
    """
    kind = str(event.get("event", "info"))
    data = {k: v for k, v in event.items() if k not in ("event", "time_s", "sysid")}
    if kind in ("left_offboard", "left_guided"):
        failsafe = data.get("mode") in FAILSAFE_MODE_NAMES
        kind = "failsafe" if (not held and failsafe) else "mode_changed"
    sysid = event.get("sysid")
    who = f"vehicle {sysid}: " if sysid is not None else ""
    fields = ", ".join(f"{k}={v}" for k, v in sorted(data.items()) if v is not None)
    return EventMsg(
        t_s=float(event.get("time_s", 0.0)),
        kind=kind,
        sysid=sysid,
        detail=f"{who}{kind.replace('_', ' ')}" + (f" ({fields})" if fields else ""),
        data=data,
    )


LIVE_SCALAR_MAX = 16
"""Up to this many vehicles the distances to an obstacle are a plain loop (numpy's
per-call cost exceeds it), from there a numpy array."""


def _closest_to_m(points: list[tuple[float, float]], at: tuple[float, float]) -> float:
    """The smallest distance from one of ``points`` to ``at`` (north_m, east_m), m."""
    on, oe = at
    if len(points) <= LIVE_SCALAR_MAX:
        return min(math.hypot(n - on, e - oe) for n, e in points)
    p = np.array(points)
    return float(np.hypot(p[:, 0] - on, p[:, 1] - oe).min())


class LiveMetrics:
    """Running metrics of a flight so far, updated at the publish rate (cheap, incremental).

    Same names as metrics.json (``min_separation_m``, per follower
    ``max_abs_e_f_m`` ... after the settling time); metrics.json written at
    the end of the run from the whole time series stays authoritative.
    """

    def __init__(self, scenario: Scenario, settle_s: float = SETTLE_S) -> None:
        self.scenario = scenario
        self.settle_s = settle_s
        self.t_s = 0.0
        self.uav_uav_m = math.inf
        self.uav_obstacle_m = math.inf
        self.followers: dict[int, dict[str, float | None]] = {
            f.sysid: {
                "max_abs_e_f_m": None,
                "max_abs_e_l_m": None,
                "final_e_f_m": None,
                "final_e_l_m": None,
            }
            for f in scenario.followers
        }

    def update(
        self,
        t_s: float,
        positions: Mapping[int, tuple[float, float]],
        errors: Mapping[int, tuple[float, float]],
    ) -> None:
        """Fold in one sample: every vehicle's (north_m, east_m) and followers' (e_f, e_l)."""
        self.t_s = t_s
        points = list(positions.values())
        if len(points) >= 2:
            self.uav_uav_m = min(self.uav_uav_m, closest_pair_m(points))
        if points and self.scenario.obstacles:
            for ob in self.scenario.obstacles:
                dist = _closest_to_m(points, ob.position_m(t_s))
                self.uav_obstacle_m = min(self.uav_obstacle_m, dist)
        for sid, (e_f, e_l) in errors.items():
            rec = self.followers.get(sid)
            if rec is None or not (math.isfinite(e_f) and math.isfinite(e_l)):
                continue
            rec["final_e_f_m"], rec["final_e_l_m"] = e_f, e_l
            if t_s >= self.settle_s:
                for name, value in (("max_abs_e_f_m", e_f), ("max_abs_e_l_m", e_l)):
                    old = rec[name]
                    rec[name] = abs(value) if old is None else max(old, abs(value))

    def snapshot(self) -> dict[str, Any]:
        """The metrics so far as a JSON-ready dict."""

        def finite(x: float) -> float | None:
            return x if math.isfinite(x) else None

        return {
            "scenario": self.scenario.name,
            "final": False,
            "t_s": self.t_s,
            "duration_s": self.t_s,
            "min_separation_m": {
                "uav_uav": finite(self.uav_uav_m),
                "uav_obstacle": finite(self.uav_obstacle_m),
            },
            "followers": {str(s): dict(r) for s, r in self.followers.items()},
        }


@dataclass
class _Waiting:
    """An accepted command whose answer waits on the vehicles."""

    command: OperatorCommand
    check: Callable[[], tuple[str, str] | None]
    """None while undecided, else (status, detail)."""
    deadline_s: float
    """Simulation time after which it is answered ``failed``."""
    timeout_detail: str


def _ack_after(
    acks: Sequence[tuple[int, int]], start: int, mav_cmd: int
) -> tuple[bool, int] | None:
    """(accepted, result) of the first final ACK of ``mav_cmd`` at index >= ``start``."""
    for cmd, result in acks[start:]:
        if cmd == mav_cmd and result != mavlink2.MAV_RESULT_IN_PROGRESS:
            return result == mavlink2.MAV_RESULT_ACCEPTED, result
    return None


SPREAD_MIN_VEHICLES = 32
"""From this many vehicles a publish period's states leave over its ticks
(:meth:`Supervisor.publish`); fewer go at once, with the formation."""

_StateFacts = tuple[
    int,  # sysid
    VehicleState | None,
    bool,  # link ok
    float | None,  # last rx age, s
    int,  # rx messages
    int,  # rejected
    int,  # losses
    float | None,  # MRAC gain norm
    str,  # mode name
    bool,  # armed
    tuple[str, ...],  # active faults
]
"""What one vehicle's ``mavform.state/1`` says, taken at its period's tick."""


def publish_parts(n_vehicles: int, ticks_per_period: int) -> int:
    """Into how many ticks' parts one publish period's vehicle states are cut.

    One below :data:`SPREAD_MIN_VEHICLES` vehicles (a small fleet's states and
    formation leave together); else one part per tick of the period, so the
    cost of building and putting 250 payloads is spread evenly instead of
    falling on every other manager tick.
    """
    if n_vehicles < SPREAD_MIN_VEHICLES:
        return 1
    return max(1, min(ticks_per_period, n_vehicles))


@dataclass
class _Period:
    """One publish period in progress: every message's content, taken at its first tick."""

    t_s: float
    leader: int
    parts: deque[list[_StateFacts]]
    """The vehicle states still to send, one list per tick."""
    output: ControllerOutput
    positions: dict[int, tuple[float, float]]
    slots: dict[int, tuple[float, float]]
    held: bool


class Supervisor:
    """The ground loop's supervision side (publishing, queryables, operator commands).

    ``clock`` is the host's (wall) clock; it only paces the ``metrics``
    queryable's cache, never anything a lockstep run logs.
    """

    def __init__(
        self,
        loop: GroundLoop,
        bus: Bus | None,
        settings: LoopSettings,
        *,
        fleet: str | None = None,
        clock: HostClock = SYSTEM_CLOCK,
    ) -> None:
        self.loop = loop
        self.bus = bus
        self.active = bus is not None
        """False: nothing is built or published (no bus configured)."""
        self._clock = clock
        scenario = loop.scenario
        self.fleet = fleet or (bus.fleet if bus is not None else None) or scenario.name
        self.held = False
        """True between an operator's hold and resume."""
        self.slots: dict[int, tuple[float, float]] = {
            f.sysid: (f.slot.forward_m, f.slot.lateral_m) for f in scenario.followers
        }
        """Current slot (d_f, d_l) of every follower, m (replaced, never mutated: read by zenoh)."""
        self._leader_of = {f.sysid: f.leader for f in scenario.followers}
        home = scenario.home
        self._frame = ScenarioFrame(Home(home.lat_deg, home.lon_deg, home.alt_m))
        self._waiting: list[_Waiting] = []
        self._lock = threading.Lock()
        self.live = LiveMetrics(scenario)
        self._metrics_cache: tuple[float, dict[str, Any]] | None = None
        self.accepted = 0
        """Operator commands accepted (carried out or not)."""
        self.refused = 0
        """Operator commands refused by the bus and logged here."""
        self._config_static = {
            "fleet": self.fleet,
            "scenario": scenario_json(scenario),
            "vehicles": len(scenario.sysids),
            "leader": scenario.leader.sysid,
            "lockstep": settings.lockstep,
            "tick_hz": settings.tick_hz,
            "publish_hz": settings.publish_hz,
            "profile": settings.profile,
            "avoidance": settings.avoidance,
            "ftc": settings.ftc,
        }
        self._ftc = settings.ftc
        self._ticks_per_publish = max(1, math.ceil(settings.tick_hz / settings.publish_hz - 1e-9))
        """Manager ticks in one publish period (2 at 20 and 10 Hz)."""
        self._period: _Period | None = None
        """The publish period whose parts are still being sent (None: none)."""

    # --- queryables ---------------------------------------------------------

    def start(self) -> None:
        """Serve the ``config`` and ``metrics`` queryables."""
        if self.bus is None:
            return
        self.bus.serve_config(self.config_now)
        self.bus.serve_metrics(self.metrics_now)

    def config_now(self) -> dict[str, Any]:
        """The running scenario, its current slots and hold state (zenoh thread)."""
        slots = self.slots
        return {
            **self._config_static,
            "hold": self.held,
            "slots": {str(s): {"forward_m": f, "lateral_m": lat} for s, (f, lat) in slots.items()},
        }

    def metrics_now(self) -> dict[str, Any]:
        """The metrics so far, rebuilt at most once per :data:`METRICS_CACHE_S` (zenoh thread)."""
        now = self._clock.monotonic_s()
        with self._lock:
            cache = self._metrics_cache
            if cache is not None and now - cache[0] < METRICS_CACHE_S:
                return cache[1]
            snap = self.live.snapshot()
            snap["vehicles_lost"] = sorted(self.loop.vehicles_lost)
            snap["faults_active"] = {
                str(s): sorted(a) for s, a in self.loop.active_faults.items() if a
            }
            snap["hold"] = self.held
            snap["commands"] = {"accepted": self.accepted, "refused": self.refused}
            self._metrics_cache = (now, snap)
            return snap

    # --- events -------------------------------------------------------------

    def publish_event(self, event: Mapping[str, Any]) -> None:
        """Put one manager/link event on the bus as ``mavform.event/1``."""
        if self.bus is not None:
            self.bus.publish_event(event_payload(event, self.held).to_dict())

    # --- publishing ---------------------------------------------------------

    def publish(self, output: ControllerOutput, states: Mapping[int, VehicleState]) -> None:
        """Start a publish period: every vehicle's state and the formation at the loop's time.

        What the messages say is taken now (documented schemas, ``t_s`` on the
        simulation-time grid). From :data:`SPREAD_MIN_VEHICLES` vehicles they
        leave over the period's ticks (:func:`publish_parts`): the first part
        now, one more at each :meth:`publish_next`, the formation with the
        last, after every state of its time. Fewer vehicles go at once. A
        period still owing parts is sent out first. Only the messages someone
        subscribes to are built (:meth:`Bus.state_wanted`, asked here for the
        period; :meth:`Bus.formation_wanted`, asked when the formation is due):
        with nobody watching, a period costs its live metrics alone.
        """
        bus = self.bus
        if bus is None:
            return
        self.flush_published()
        loop = self.loop
        t_s = round(loop.now_s(), 3)
        leader = loop.scenario.leader.sysid
        faults = loop.active_faults
        facts: list[_StateFacts] = []
        positions: dict[int, tuple[float, float]] = {}
        wanted = bus.state_wanted
        for sid, link in loop.sessions.items():
            st = states.get(sid)
            if st is not None:
                positions[sid] = (st.north_m, st.east_m)
            if not wanted(sid):
                continue  # nobody subscribes to it: its message is not built
            hb = link.last_heartbeat_s
            c = link.counters
            mode = link.mode
            facts.append(
                (
                    sid,
                    st,
                    link.link_ok,
                    None if hb is None else round(t_s - hb, 3),
                    c.rx_messages,
                    c.rx_bad + c.rx_rejected,
                    c.losses,
                    link.mrac_gain_norm,
                    mode.name if mode is not None else "unknown",
                    link.armed,
                    tuple(sorted(faults.get(sid, ()))),
                )
            )
        n_parts = publish_parts(len(facts), self._ticks_per_publish)
        size = -(-len(facts) // n_parts) if facts else 1
        parts = deque(facts[k : k + size] for k in range(0, len(facts), size))
        self._period = _Period(t_s, leader, parts, output, positions, self.slots, self.held)
        self.publish_next()

    def publish_next(self) -> None:
        """The next part of the period in progress (its formation with the last); else nothing."""
        period = self._period
        bus = self.bus
        if period is None or bus is None:
            return
        if period.parts:
            for msg in self._state_msgs(period.parts.popleft(), period.t_s, period.leader):
                bus.publish_state(msg.sysid, msg.to_dict())
        if not period.parts:
            self._period = None
            self._publish_formation(period)

    def flush_published(self) -> None:
        """Send whatever the period in progress still owes (before a new one, at the end)."""
        while self._period is not None:
            self.publish_next()

    def _publish_formation(self, period: _Period) -> None:
        """The period's formation, if anyone subscribes to it; the live metrics either way."""
        assert self.bus is not None
        output = period.output
        if self.bus.formation_wanted():
            self.bus.publish_formation(self._formation_msg(period).to_dict())
        errors = {sid: (d.e_f_m, d.e_l_m) for sid, d in output.diagnostics.items()}
        with self._lock:
            self.live.update(period.t_s, period.positions, errors)

    def _formation_msg(self, period: _Period) -> FormationMsg:
        """``mavform.formation/1`` of ``period`` (the controller's diagnostics, its slots)."""
        output = period.output
        followers = []
        slots = period.slots
        for sid, d in output.diagnostics.items():
            fwd, lat = slots.get(sid, (math.nan, math.nan))
            followers.append(
                FollowerFormation(
                    sysid=sid,
                    leader=d.leader,
                    status=d.status,
                    slot_forward_m=fwd,
                    slot_lateral_m=lat,
                    e_f_m=d.e_f_m,
                    e_l_m=d.e_l_m,
                    v_star_mps=d.v_star_mps,
                    omega_star_rps=d.omega_star_rps,
                    v_v_mps=d.v_v_mps,
                    omega_v_rps=d.omega_v_rps,
                    avoidance_active=d.avoidance_active,
                    avoidance_against=(d.against,) if d.against else (),
                    closest_m=d.closest_m if math.isfinite(d.closest_m) else None,
                )
            )
        lookahead = tuple(
            VehicleLookahead(
                sysid=sid,
                avoiding=av.active,
                against=av.against,
                cpa_m=av.cpa_m if math.isfinite(av.cpa_m) else None,
                t_cpa_s=av.t_cpa_s if math.isfinite(av.t_cpa_s) else None,
                filter_active=av.filter_active,
            )
            for sid, av in sorted(output.avoidance.items())
        )
        return FormationMsg(period.t_s, period.leader, tuple(followers), period.held, lookahead)

    def _state_msgs(
        self, facts: Sequence[_StateFacts], t_s: float, leader: int
    ) -> list[VehicleStateMsg]:
        """``mavform.state/1`` of each vehicle of ``facts`` (positions null until known).

        The geodetic positions of the part are one conversion
        (:meth:`ScenarioFrame.to_geodetic_many`, the point path's values).
        """
        known = [f[1] for f in facts if f[1] is not None]
        geo = iter(
            zip(
                *self._frame.to_geodetic_many(
                    [st.north_m for st in known],
                    [st.east_m for st in known],
                    [st.down_m for st in known],
                ),
                strict=True,
            )
        )
        ftc = self._ftc
        out = []
        for sid, st, ok, age_s, rx, rejected, losses, gain, mode, armed, faults in facts:
            north = east = down = lat = lon = alt = speed = heading = bank = turn = None
            if st is not None:
                lat, lon, alt = next(geo)
                north, east, down = st.north_m, st.east_m, st.down_m
                speed, heading, bank = st.speed_mps, st.heading_rad, st.bank_rad
                turn = st.turn_rate_rps
            out.append(
                VehicleStateMsg(
                    sysid=sid,
                    t_s=t_s,
                    north_m=north,
                    east_m=east,
                    down_m=down,
                    lat_deg=lat,
                    lon_deg=lon,
                    alt_m=alt,
                    speed_mps=speed,
                    heading_rad=heading,
                    bank_rad=bank,
                    mode=mode,
                    armed=armed,
                    link=LinkHealth(
                        ok=ok,
                        last_rx_age_s=age_s,
                        rx_messages=rx,
                        rejected=rejected,
                        losses=losses,
                    ),
                    # NAMED_VALUE_FLOAT MRAC_DEV (2 Hz): null until the vehicle sent one.
                    mrac=MracStatus(enabled=ftc, gain_norm=gain),
                    role="leader" if sid == leader else "follower",
                    faults=faults,
                    turn_rate_rps=turn,
                )
            )
        return out

    # --- operator commands --------------------------------------------------

    def before_tick(self) -> None:
        """At a tick boundary: log refusals, carry out new commands, answer finished ones."""
        bus = self.bus
        if bus is None:
            return
        for r in bus.take_refused():
            self.refused += 1
            self.loop.record_event({"event": "command_refused", **r}, publish=False)
        for command in bus.poll_commands():
            self._execute(command)
        self._check_waiting()

    def _answer(self, command: OperatorCommand, status: str, detail: str) -> None:
        self.loop.record_event(
            {
                "event": "command_result",
                "command_id": command.command_id,
                "kind": command.kind.value,
                "status": status,
                "detail": detail,
            }
        )
        if self.bus is not None:
            self.bus.answer(command, CommandResult(command.command_id, status, detail))

    def _execute(self, command: OperatorCommand) -> None:
        self.accepted += 1
        self.loop.record_event(
            {
                "event": "command_accepted",
                "sysid": command.sysid,
                "command_id": command.command_id,
                "kind": command.kind.value,
                "operator": command.operator,
                "authenticated": command.authenticated,
            }
        )
        handlers = {
            CommandKind.SET_SLOT: self._set_slot,
            CommandKind.INJECT_FAULT: self._inject_fault,
            CommandKind.CLEAR_FAULT: self._clear_fault,
            CommandKind.HOLD: self._hold,
            CommandKind.RESUME: self._resume,
        }
        try:
            detail = handlers[command.kind](command)
        except (SupervisionError, ValueError) as exc:
            self._answer(command, "failed", str(exc))
            return
        if detail is not None:
            self._answer(command, "done", detail)

    def _wait(
        self, command: OperatorCommand, check: Callable[[], tuple[str, str] | None], wait_s: float
    ) -> None:
        self._waiting.append(
            _Waiting(command, check, self.loop.now_s() + wait_s, f"no answer within {wait_s} s")
        )

    def _check_waiting(self) -> None:
        now = self.loop.now_s()
        still: list[_Waiting] = []
        for w in self._waiting:
            verdict = w.check()
            if verdict is None and now > w.deadline_s:
                verdict = ("failed", w.timeout_detail)
            if verdict is None:
                still.append(w)
            else:
                self._answer(w.command, *verdict)
        self._waiting = still

    def _set_slot(self, command: OperatorCommand) -> str:
        sid, fwd, lat = command.sysid, command.forward_m, command.lateral_m
        assert sid is not None and fwd is not None and lat is not None  # parsed set_slot
        if sid not in self.slots:
            raise SupervisionError(f"vehicle {sid} is not a follower")
        if max(abs(fwd), abs(lat)) > MAX_SLOT_OFFSET_M:
            raise SupervisionError(f"slot offsets must be within +-{MAX_SLOT_OFFSET_M:.0f} m")
        d_min = self.loop.scenario.avoidance.d_min_m
        leader = self._leader_of[sid]
        siblings = [(0.0, 0.0, f"leader {leader}")] + [
            (f, lt, f"follower {s}")
            for s, (f, lt) in self.slots.items()
            if s != sid and self._leader_of[s] == leader
        ]
        for f, lt, who in siblings:
            if math.hypot(fwd - f, lat - lt) < d_min:
                raise SupervisionError(f"slot within d_min = {d_min:.0f} m of {who}'s")
        old = self.slots[sid]
        set_follower_slot(self.loop.controller, sid, fwd, lat)
        self.slots = {**self.slots, sid: (fwd, lat)}
        self.loop.record_event(
            {
                "event": "slot_changed",
                "sysid": sid,
                "forward_m": fwd,
                "lateral_m": lat,
                "previous": list(old),
            }
        )
        return f"follower {sid} slot ({fwd:g}, {lat:g}) m, was ({old[0]:g}, {old[1]:g})"

    def _link(self, sysid: int | None) -> SupervisedVehicle:
        link = self.loop.sessions.get(sysid) if sysid is not None else None
        if link is None:
            raise SupervisionError(f"no vehicle {sysid} in this fleet")
        return link

    def _fault_ack(self, command: OperatorCommand, start: int, done: str) -> None:
        link = self._link(command.sysid)

        def check() -> tuple[str, str] | None:
            ack = _ack_after(link.acks, start, mavlink2.MAV_CMD_INJECT_FAILURE)
            if ack is None:
                return None
            if ack[0]:
                return ("done", done)
            return ("failed", f"vehicle {command.sysid} refused (MAV_RESULT {ack[1]})")

        self._wait(command, check, ACK_WAIT_S)

    def _inject_fault(self, command: OperatorCommand) -> None:
        link = self._link(command.sysid)
        assert command.sysid is not None and command.actuator is not None
        start = len(link.acks)
        self.loop.send_fault(command.sysid, command.actuator, command.stuck_deg)
        at = "where it is" if command.stuck_deg is None else f"{command.stuck_deg:g} deg"
        self._fault_ack(command, start, f"vehicle {command.sysid} {command.actuator} stuck at {at}")

    def _clear_fault(self, command: OperatorCommand) -> None:
        link = self._link(command.sysid)
        assert command.sysid is not None and command.actuator is not None
        start = len(link.acks)
        self.loop.send_fault_clear(command.sysid, command.actuator)
        self._fault_ack(command, start, f"vehicle {command.sysid} {command.actuator} released")

    def _hold(self, command: OperatorCommand) -> str | None:
        if self.held:
            return "already holding"
        self.held = True
        starts: dict[int, int] = {}
        for sid, link in self.loop.sessions.items():
            link.set_command(None)  # no setpoints: the link's bring-up stays quiet
            if link.link_ok:
                starts[sid] = len(link.acks)
                link.request_mode(ModeRole.HOLD)
        self.loop.record_event({"event": "hold", "vehicles": sorted(starts)})
        links = self.loop.sessions

        def check() -> tuple[str, str] | None:
            for sid, start in starts.items():
                ack = _ack_after(links[sid].acks, start, mavlink2.MAV_CMD_DO_SET_MODE)
                if ack is not None and not ack[0]:
                    return ("failed", f"vehicle {sid} refused LOITER (MAV_RESULT {ack[1]})")
            if all(_in_role(links[s].mode, ModeRole.HOLD) for s in starts):
                return ("done", f"vehicles {sorted(starts)} in LOITER")
            return None

        self._wait(command, check, ACK_WAIT_S)
        return None

    def _resume(self, command: OperatorCommand) -> str | None:
        if not self.held and not any(lk.released for lk in self.loop.sessions.values()):
            return "not holding"
        self.held = False
        controller = self.loop.controller
        for sid in controller.follower_sysids:
            controller.reset_follower(sid)
        links = self.loop.sessions
        released = sorted(s for s, lk in links.items() if lk.released)
        for sid in released:
            links[sid].resume()  # taken by a GCS: the operator gives it back to the manager
        self.loop.record_event({"event": "resume", **({"released": released} if released else {})})
        up = [s for s, lk in links.items() if lk.link_ok]

        def check() -> tuple[str, str] | None:
            if all(links[s].flying and _in_role(links[s].mode, ModeRole.CONTROL) for s in up):
                return ("done", f"vehicles {up} back in OFFBOARD")
            return None

        self._wait(command, check, RESUME_WAIT_S)
        return None

    def close(self) -> None:
        """Send what the last publish period owes; answer every command still waiting."""
        self.flush_published()
        for w in self._waiting:
            self._answer(w.command, "failed", "the run ended before the vehicles confirmed")
        self._waiting = []


__all__ = [
    "SPREAD_MIN_VEHICLES",
    "LiveMetrics",
    "SupervisionError",
    "Supervisor",
    "event_payload",
    "publish_parts",
    "scenario_json",
    "set_follower_slot",
]
