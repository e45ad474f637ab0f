"""A scenario flown entirely in-process: vehicle physics + FormationController, no MAVLink.

The vehicles are a :class:`sim_vehicle.dynamics.fleet.Fleet` (the paper's aircraft,
MRAC and faults, stepped at its inner rate; on the scenario's airframes, e.g.
JSBSim's, through :func:`sim_vehicle.dynamics.airframe.make_fleet`) or, for fast tests of the outer
loop alone, a :class:`UnicycleFleet` (eq 1 kinematics that follow the
commands exactly or through first-order lags). The manager ticks at
``outer_loop.rate_hz`` (20 Hz by default): read every state, fly the traffic,
run the controller, command, then step the vehicles to the next tick. Faults
are injected at the first inner step at or after ``at_s``.

This is the benchmark's limit for the end-to-end run and the tool used to
size the bundled scenarios. Deterministic: a rerun gives identical rows.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from mavform.laws.controller import ControllerOutput
from mavform.laws.interface import make_controller
from mavform.laws.signals import Obstacle, VehicleState
from mavform.outputs.files import TimeseriesRow
from mavform.outputs.metrics import compute_metrics
from mavform.running.vehicles import check_airframes, fleet_settings, uses_jsbsim, vehicle_config
from mavform.scenario.loader import Scenario
from mavlayer.clock import SYSTEM_CLOCK, MonotonicClock
from mavlayer.errors import MavformError
from mavlayer.flight import coordinated_bank_rad
from mavlayer.heap import frozen_setup
from mavlayer.profile import ACTUATOR_NAMES

FloatArray = NDArray[np.float64]


class InProcessError(MavformError, RuntimeError):
    """A scenario that cannot be flown in-process (e.g. rates that do not divide)."""


class Vehicles(Protocol):
    """The part of the Fleet API (:class:`sim_vehicle.dynamics.fleet.Fleet`) this runner uses."""

    n: int
    dt_s: float

    def command_velocity_all(self, speed_mps: FloatArray, turn_rate_rps: FloatArray) -> None: ...
    def inject_fault(self, i: int, actuator: int, stuck_rad: float | None = None) -> None: ...
    def clear_fault(self, i: int, actuator: int) -> None: ...
    def step(self) -> None: ...

    @property
    def north_m(self) -> FloatArray: ...
    @property
    def east_m(self) -> FloatArray: ...
    @property
    def down_m(self) -> FloatArray: ...
    @property
    def heading_rad(self) -> FloatArray: ...
    @property
    def airspeed_mps(self) -> FloatArray: ...
    @property
    def bank_rad(self) -> FloatArray: ...
    @property
    def turn_rate_rps(self) -> FloatArray: ...
    @property
    def fault_mask(self) -> NDArray[np.bool_]: ...


class UnicycleFleet:
    """Eq 1 kinematics for n vehicles; speed and turn rate follow commands through lags.

    ``speed_tau_s`` and ``turn_tau_s`` are first-order lag time constants
    (0: the command is followed exactly). Faults are recorded but have no
    effect (there are no surfaces).
    """

    def __init__(
        self,
        starts: Sequence[tuple[float, float, float, float]],
        dt_s: float = 0.01,
        speed_tau_s: float = 0.0,
        turn_tau_s: float = 0.0,
    ) -> None:
        self.n = len(starts)
        self.dt_s = float(dt_s)
        self._north = np.array([s[0] for s in starts], dtype=float)
        self._east = np.array([s[1] for s in starts], dtype=float)
        self._heading = np.array([s[2] for s in starts], dtype=float)
        self._speed = np.array([s[3] for s in starts], dtype=float)
        self._turn = np.zeros(self.n)
        self._speed_cmd = self._speed.copy()
        self._turn_cmd = np.zeros(self.n)
        self._a_speed = math.exp(-self.dt_s / speed_tau_s) if speed_tau_s > 0 else 0.0
        self._a_turn = math.exp(-self.dt_s / turn_tau_s) if turn_tau_s > 0 else 0.0
        self._faults = np.zeros((self.n, 4), dtype=bool)
        self.time_s = 0.0

    def command_velocity_all(self, speed_mps: FloatArray, turn_rate_rps: FloatArray) -> None:
        """Set every vehicle's speed and turn-rate command."""
        self._speed_cmd = np.asarray(speed_mps, dtype=float).copy()
        self._turn_cmd = np.asarray(turn_rate_rps, dtype=float).copy()

    def inject_fault(self, i: int, actuator: int, stuck_rad: float | None = None) -> None:
        """Record a fault (no effect on a unicycle)."""
        self._faults[i, actuator] = True

    def clear_fault(self, i: int, actuator: int) -> None:
        """Clear a recorded fault."""
        self._faults[i, actuator] = False

    def step(self) -> None:
        """Advance by ``dt_s`` along exact arcs."""
        self._speed = self._a_speed * self._speed + (1 - self._a_speed) * self._speed_cmd
        self._turn = self._a_turn * self._turn + (1 - self._a_turn) * self._turn_cmd
        half = 0.5 * self._turn * self.dt_s
        chord = self._speed * self.dt_s * np.sinc(half / np.pi)
        self._north += chord * np.cos(self._heading + half)
        self._east += chord * np.sin(self._heading + half)
        self._heading = (self._heading + 2 * half + np.pi) % (2 * np.pi) - np.pi
        self.time_s += self.dt_s

    north_m = property(lambda self: self._north)
    east_m = property(lambda self: self._east)
    down_m = property(lambda self: np.zeros(self.n))
    heading_rad = property(lambda self: self._heading)
    airspeed_mps = property(lambda self: self._speed)
    turn_rate_rps = property(lambda self: self._turn)
    bank_rad = property(lambda self: coordinated_bank_rad(self._speed, self._turn))
    fault_mask = property(lambda self: self._faults)


def _initial(scenario: Scenario) -> list[tuple[float, float, float, float, float]]:
    out = []
    for sid in scenario.sysids:
        s = scenario.start_of(sid)
        speed = scenario.leader.speed_mps if s.speed_mps is None else s.speed_mps
        out.append((s.north_m, s.east_m, math.radians(s.heading_deg), speed, s.down_m))
    return out


def make_vehicles(scenario: Scenario, kind: Literal["fleet", "unicycle"] = "fleet") -> Vehicles:
    """The scenario's vehicles, in ``scenario.sysids`` order."""
    starts = _initial(scenario)
    if kind == "unicycle":
        # Exact arcs: one step per manager tick loses nothing for a unicycle.
        return UnicycleFleet([s[:4] for s in starts], dt_s=1.0 / scenario.outer_loop.rate_hz)
    if kind != "fleet":
        raise InProcessError(f"unknown vehicle model {kind!r} (fleet | unicycle)")
    from sim_vehicle.dynamics.airframe import AirframeError, make_fleet
    from sim_vehicle.dynamics.fleet import Fleet, InitialState

    initial = [
        InitialState(north_m=n, east_m=e, down_m=d, heading_rad=h, speed_mps=v)
        for n, e, h, v, d in starts
    ]
    if not uses_jsbsim(scenario):
        return Fleet(vehicle_config(scenario), initial)  # the paper's airframe, as always
    check_airframes(scenario)
    jsbsim, weather = fleet_settings(scenario)
    try:
        fleet = make_fleet(
            vehicle_config(scenario),
            initial,
            scenario.airframes,
            weather=weather,
            jsbsim=jsbsim,
            vehicle_keys=scenario.sysids,
        )
    except AirframeError as exc:
        raise InProcessError(str(exc)) from exc
    return fleet


@dataclass(frozen=True)
class InProcessResult:
    """What an in-process run produced."""

    rows: list[TimeseriesRow]
    """One row per manager tick and vehicle (timeseries.csv columns)."""
    metrics: dict[str, Any]
    """metrics.json (:func:`mavform.outputs.metrics.compute_metrics`)."""
    wall_s: float
    """Wall time of the flight loop, s."""


def traffic_at(scenario: Scenario, t_s: float) -> list[Obstacle]:
    """The scenario's obstacles reported at ``t_s`` (straight lines, from ``reported_from_s``)."""
    out = []
    for ob in scenario.obstacles:
        if t_s < ob.reported_from_s - 1e-9:
            continue
        n, e = ob.position_m(t_s)
        out.append(Obstacle(ob.ident, "traffic", n, e, ob.north_mps, ob.east_mps))
    return out


def _states(v: Vehicles, sysids: Sequence[int], t_s: float) -> dict[int, VehicleState]:
    n, e, d = v.north_m, v.east_m, v.down_m
    h, s, w, b = v.heading_rad, v.airspeed_mps, v.turn_rate_rps, v.bank_rad
    return {
        sid: VehicleState(
            sid,
            t_s,
            float(n[i]),
            float(e[i]),
            float(d[i]),
            float(h[i]),
            float(s[i]),
            float(w[i]),
            float(b[i]),
        )
        for i, sid in enumerate(sysids)
    }


def _rows(
    out: ControllerOutput,
    states: dict[int, VehicleState],
    fault_mask: NDArray[np.bool_],
    sysids: Sequence[int],
    leader: int,
) -> list[TimeseriesRow]:
    rows = []

    def val(x: float) -> float | None:
        return x if math.isfinite(x) else None

    for i, sid in enumerate(sysids):
        st = states[sid]
        cmd = out.commands[sid]
        dg = out.diagnostics.get(sid)
        av = out.avoidance.get(sid)
        fault = "+".join(ACTUATOR_NAMES[j] for j in range(4) if fault_mask[i, j])
        if av is not None:
            avoiding = int(av.active)
            lookahead: dict[str, Any] = {
                "cpa_m": val(av.cpa_m),
                "t_cpa_s": val(av.t_cpa_s),
                "filter_active": int(av.filter_active),
                "against": av.against or "",
            }
        else:
            avoiding = int(dg.avoidance_active) if dg else 0
            lookahead = {}

        rows.append(
            TimeseriesRow(
                time_s=out.time_s,
                sysid=sid,
                role="leader" if sid == leader else "follower",
                north_m=st.north_m,
                east_m=st.east_m,
                down_m=st.down_m,
                heading_rad=st.heading_rad,
                speed_mps=st.speed_mps,
                bank_rad=st.bank_rad,
                turn_rate_rps=st.turn_rate_rps,
                e_f_m=val(dg.e_f_m) if dg else None,
                e_l_m=val(dg.e_l_m) if dg else None,
                v_star_mps=dg.v_star_mps if dg else None,
                omega_star_rps=dg.omega_star_rps if dg else None,
                v_v_mps=dg.v_v_mps if dg else None,
                omega_v_rps=dg.omega_v_rps if dg else None,
                v_cmd_mps=cmd.speed_mps,
                omega_cmd_rps=cmd.turn_rate_rps,
                avoiding=avoiding,
                fault=fault,
                mode="OFFBOARD",
                armed=1,
                link_ok=1,
                **lookahead,
            )
        )
    return rows


def run_inprocess(
    scenario: Scenario,
    *,
    avoidance: bool | None = None,
    mrac: bool | None = None,
    vehicles: Literal["fleet", "unicycle"] = "fleet",
    law: str | None = None,
    clock: MonotonicClock = SYSTEM_CLOCK,
    should_stop: Callable[[], bool] | None = None,
    pipeline: bool = False,
) -> InProcessResult:
    """Fly ``scenario`` for its ``duration_s``; ``avoidance``/``mrac``/``law`` override the file.

    The law is the scenario's ``[law]`` (:func:`mavform.laws.interface.make_controller`);
    ``law`` picks the built-in law's avoidance (``[avoidance] law``: paper | protected).
    ``clock`` only times the flight loop (:attr:`InProcessResult.wall_s`);
    ``should_stop()``, asked once per tick, ends the flight early (a campaign's timeout).
    ``pipeline``: the commands computed at a tick are flown from the next one (one tick
    of uplink delay, as ``mavform run --pipeline`` flies them).
    """
    if avoidance is not None:
        scenario = scenario.with_avoidance(avoidance)
    if law is not None:
        scenario = scenario.with_law(law)
    if mrac is not None:
        scenario = scenario.with_mrac(mrac)
    fleet = make_vehicles(scenario, vehicles)
    controller = make_controller(scenario)
    sysids = scenario.sysids
    index = {sid: i for i, sid in enumerate(sysids)}
    tick_s = controller.nominal_dt_s
    inner = tick_s / fleet.dt_s
    n_inner = round(inner)
    if n_inner < 1 or abs(inner - n_inner) > 1e-9:
        raise InProcessError(
            f"outer_loop.rate_hz: manager period {tick_s} s is not a multiple of the "
            f"inner step {fleet.dt_s} s"
        )
    n_ticks = round(scenario.info.duration_s / tick_s)
    events = sorted(
        [(f.at_s, 1, k) for k, f in enumerate(scenario.faults)]
        + [(f.clear_s, 0, k) for k, f in enumerate(scenario.faults) if f.clear_s is not None]
    )
    ev = 0
    rows: list[TimeseriesRow] = []
    start = clock.monotonic_s()
    with frozen_setup():  # the set-up out of the collector's full passes (mavlayer.heap)
        step_count = 0
        delayed: tuple[np.ndarray, np.ndarray] | None = None
        for k in range(n_ticks + 1):
            if should_stop is not None and should_stop():
                break
            t = k * tick_s
            states = _states(fleet, sysids, t)
            out = controller.step(t, states, traffic_at(scenario, t))
            speeds = np.array([out.commands[s].speed_mps for s in sysids])
            turns = np.array([out.commands[s].turn_rate_rps for s in sysids])
            if pipeline:
                if delayed is not None:
                    fleet.command_velocity_all(*delayed)
                delayed = (speeds, turns)
            else:
                fleet.command_velocity_all(speeds, turns)
            rows.extend(_rows(out, states, fleet.fault_mask, sysids, scenario.leader.sysid))
            if k == n_ticks:
                break
            for _ in range(n_inner):
                t_inner = step_count * fleet.dt_s
                while ev < len(events) and events[ev][0] <= t_inner + 1e-9:
                    _, is_inject, fk = events[ev]
                    f = scenario.faults[fk]
                    i = index[f.sysid]
                    if is_inject:
                        stuck = None if f.stuck_deg is None else math.radians(f.stuck_deg)
                        fleet.inject_fault(i, f.actuator_index, stuck)
                        controller.report_fault(f.sysid, True)
                    else:
                        fleet.clear_fault(i, f.actuator_index)
                        controller.report_fault(f.sysid, bool(fleet.fault_mask[i].any()))
                    ev += 1
                fleet.step()
                step_count += 1
    elapsed = clock.monotonic_s() - start
    metrics = compute_metrics(rows, scenario, wall_s=elapsed)
    return InProcessResult(rows=rows, metrics=metrics, wall_s=elapsed)
