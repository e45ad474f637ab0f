"""The outer-loop law contract, and a user's own law in place of the paper's.

Every tick the ground loop (the manager end to end, the in-process runner,
the test fixtures) hands its law the same three things and takes back one
command per vehicle::

    t_s       simulation time of the tick, s
    states    {sysid: VehicleState} of every member heard from, dead-reckoned to t_s
    obstacles [Obstacle] the traffic (other UAVs are in ``states``)
      ->
    LawOutput(commands={sysid: VelocityCommand(sysid, speed_mps, turn_rate_rps)},
              diagnostics={sysid: LawDiagnostics(...)})  # optional, per follower

A scenario names the law in its ``[law]`` table (docs/testing-plugin.md)::

    [law]
    class = "my_package.laws:ProportionalLaw"   # "paper" (the default): eq 2-13
    [law.params]                                 # handed to the class as a dict
    k_p = 0.2

The class is built as ``Class(scenario, params)`` and needs one method,
``step(t_s, states, obstacles) -> LawOutput`` (a plain ``{sysid:
VelocityCommand}`` mapping is taken too); ``set_slot(sysid, forward_m,
lateral_m)``, ``reset_follower(sysid)`` and ``report_fault(sysid, active)`` (a
vehicle's actuator fault reported or cleared) are optional (without
``set_slot`` an operator's set-slot is refused). :class:`UserLawController`
wraps it into the :class:`OuterLoop` the ground loops drive, exactly like
:class:`~mavform.laws.controller.FormationController`: it dead-reckons the
states, fills in the leader's arc when the law leaves the leader out,
checks every command (a follower with a state but no command, or a
non-finite value, is a :class:`LawError`), and computes the formation errors
e_f, e_l of eq 2 itself from the scenario's slots and control point, so the
metrics of a user's law and of the paper's are measured the same way.
Commands are not clipped: the vehicles' own limits (airspeed band, bank
limit) apply to any law.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

from mavform.laws.controller import (
    ControllerError,
    ControllerOutput,
    FollowerDiagnostics,
    FormationController,
    Kernel,
    dead_reckon,
)
from mavform.laws.neighbours import nearest_other_m
from mavform.laws.signals import Obstacle, VehicleState, VelocityCommand
from mavform.laws.spec import FormationSpec
from mavlayer.errors import MavformError


class LawChoice(Protocol):
    """What the contract reads of a scenario's ``[law]`` (``mavform.scenario.loader.LawConfig``)."""

    @property
    def class_path(self) -> str:
        """``"paper"`` or ``"module:Class"``."""
        ...

    @property
    def params(self) -> Sequence[tuple[str, Any]]:
        """``[law.params]`` in file order."""
        ...

    @property
    def is_paper(self) -> bool:
        """Whether this is the paper's law."""
        ...


class LawScenario(FormationSpec, Protocol):
    """A formation that names its law: what :func:`make_controller` needs of a scenario (a
    ``mavform.scenario.loader.Scenario`` is one; the laws never import the scenario layer)."""

    @property
    def law(self) -> LawChoice:
        """The ``[law]`` table."""
        ...

    def with_avoidance(self, enabled: bool) -> LawScenario:
        """A copy with avoidance switched on or off."""
        ...


class LawError(MavformError, RuntimeError):
    """A user's law cannot be imported or built, or broke the step contract."""


@dataclass(frozen=True)
class LawDiagnostics:
    """What a user's law may report of one follower this tick (all optional)."""

    avoidance_active: bool = False
    """Whether the law is avoiding something (``avoiding`` column, avoidance events)."""
    against: str | None = None
    """Ident of what it avoids (``uav-<sysid>`` or ``traffic-<icao>``)."""
    v_star_mps: float = math.nan
    """The formation-keeping part of the speed command, m/s (the paper's v*)."""
    omega_star_rps: float = math.nan
    """The formation-keeping part of the turn-rate command, rad/s (the paper's omega*)."""
    v_v_mps: float = 0.0
    """The avoidance part of the speed command, m/s (the paper's v_v)."""
    omega_v_rps: float = 0.0
    """The avoidance part of the turn-rate command, rad/s (the paper's omega_v)."""
    saturated: bool = False
    """Whether the law limited its command."""


@dataclass(frozen=True)
class LawOutput:
    """One tick of a user's law: a command per vehicle, diagnostics per follower."""

    commands: Mapping[int, VelocityCommand]
    """Command per sysid; every follower with a state needs one (the leader may be left out)."""
    diagnostics: Mapping[int, LawDiagnostics] = field(default_factory=dict)
    """Per follower sysid (missing: :class:`LawDiagnostics` defaults)."""


@runtime_checkable
class UserLaw(Protocol):
    """What a user's law class implements (built as ``Class(scenario, params)``)."""

    def step(
        self, t_s: float, states: Mapping[int, VehicleState], obstacles: Sequence[Obstacle]
    ) -> LawOutput | Mapping[int, VelocityCommand]:
        """Commands for every vehicle at ``t_s`` (states dead-reckoned to ``t_s``)."""
        ...


class OuterLoop(Protocol):
    """The law as the ground loops drive it (the manager, in-process runs, supervision).

    :class:`~mavform.laws.controller.FormationController` (the paper's law) and
    :class:`UserLawController` (a user's) implement it.
    """

    @property
    def follower_sysids(self) -> tuple[int, ...]:
        """Every follower, in scenario order."""
        ...

    @property
    def nominal_dt_s(self) -> float:
        """The tick period ``1 / outer_loop.rate_hz``, s."""
        ...

    def step(
        self, t_s: float, states: Mapping[int, VehicleState], traffic: Sequence[Obstacle] = ()
    ) -> ControllerOutput:
        """One tick: commands for every vehicle, diagnostics for every follower."""
        ...

    def slot_of(self, sysid: int) -> tuple[float, float]:
        """The follower's slot ``(forward_m, lateral_m)`` (eq 2's d_f^d, d_l^d)."""
        ...

    def set_slot(self, sysid: int, forward_m: float, lateral_m: float) -> None:
        """Move a follower to a new slot; raises ControllerError when it cannot."""
        ...

    def reset_follower(self, sysid: int) -> None:
        """Forget a follower's integrated state (its link came back)."""
        ...

    def report_fault(self, sysid: int, active: bool) -> None:
        """A vehicle's actuator fault was reported (``active``) or cleared."""
        ...


def load_law_class(class_path: str) -> type:
    """The class named ``module:Class``; :class:`LawError` naming ``law.class`` otherwise."""
    module_name, sep, class_name = class_path.partition(":")
    if not sep or not module_name or not class_name:
        raise LawError(f"law.class: expected module:Class, got {class_path!r}")
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # any import failure of user code is the user's to read
        raise LawError(
            f"law.class: cannot import {module_name!r}: {type(exc).__name__}: {exc}"
        ) from exc
    cls = getattr(module, class_name, None)
    if not isinstance(cls, type):
        raise LawError(f"law.class: module {module_name!r} has no class {class_name!r}")
    if not callable(getattr(cls, "step", None)):
        raise LawError(f"law.class: {class_path} has no step(t_s, states, obstacles) method")
    return cls


def _finite(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


class UserLawController:
    """A user's law behind the :class:`OuterLoop` interface (module docstring).

    ``law`` is the user's object; ``name`` names it in errors (``module:Class``).
    """

    def __init__(self, scenario: LawScenario, law: UserLaw, name: str = "") -> None:
        self.scenario = scenario
        self.law = law
        self.name = name or type(law).__qualname__
        self.leader_sysid = scenario.leader.sysid
        self._follower_sysids = tuple(f.sysid for f in scenario.followers)
        self.sysids = scenario.sysids
        self._known = frozenset(self.sysids)
        self._leader_of = {f.sysid: f.leader for f in scenario.followers}
        self._slots = {f.sysid: (f.slot.forward_m, f.slot.lateral_m) for f in scenario.followers}
        self._d_m = float(scenario.outer_loop.control_point_m)
        lead = scenario.leader
        self._lead_cmd = VelocityCommand(lead.sysid, lead.speed_mps, lead.turn_rate_rps)

    @property
    def follower_sysids(self) -> tuple[int, ...]:
        """Every follower, in scenario order."""
        return self._follower_sysids

    @property
    def nominal_dt_s(self) -> float:
        """The tick period ``1 / outer_loop.rate_hz``, s."""
        return 1.0 / self.scenario.outer_loop.rate_hz

    def _check_follower(self, sysid: int) -> None:
        if sysid not in self._slots:
            raise ControllerError(
                f"sysid {sysid!r} is not a follower (followers: {list(self._follower_sysids)})"
            )

    def slot_of(self, sysid: int) -> tuple[float, float]:
        """The follower's slot ``(forward_m, lateral_m)``."""
        self._check_follower(sysid)
        return self._slots[sysid]

    def set_slot(self, sysid: int, forward_m: float, lateral_m: float) -> None:
        """Hand a new slot to the law (refused when the law has no ``set_slot``)."""
        self._check_follower(sysid)
        if not (_finite(forward_m) and _finite(lateral_m)):
            raise ControllerError(
                f"set_slot: must be finite numbers, got {forward_m!r}, {lateral_m!r}"
            )
        setter = getattr(self.law, "set_slot", None)
        if setter is None:
            raise ControllerError(f"law {self.name} does not take slot changes (no set_slot)")
        setter(sysid, float(forward_m), float(lateral_m))
        self._slots[sysid] = (float(forward_m), float(lateral_m))

    def reset_follower(self, sysid: int) -> None:
        """Tell the law a follower's link came back (its ``reset_follower``, if any)."""
        self._check_follower(sysid)
        reset = getattr(self.law, "reset_follower", None)
        if reset is not None:
            reset(sysid)

    def report_fault(self, sysid: int, active: bool) -> None:
        """Tell the law a vehicle's fault was reported or cleared (its ``report_fault``, if any)."""
        report = getattr(self.law, "report_fault", None)
        if report is not None:
            report(sysid, active)

    def _errors(
        self, sysid: int, now: Mapping[int, VehicleState], closest: float
    ) -> tuple[str, float, float, float]:
        """Status, e_f, e_l (eq 2) and ``closest``, the distance to the closest other UAV
        or obstacle (:func:`~mavform.laws.neighbours.nearest_other_m`)."""
        own = now.get(sysid)
        if own is None:
            return "no_state", math.nan, math.nan, math.inf
        lead = now.get(self._leader_of[sysid])
        if lead is None:
            return "no_leader", math.nan, math.nan, closest
        dx, dy = own.north_m - lead.north_m, own.east_m - lead.east_m
        ep = own.heading_rad - lead.heading_rad
        cl, sl = math.cos(lead.heading_rad), math.sin(lead.heading_rad)
        d_f = dx * cl + dy * sl + self._d_m * math.cos(ep)
        d_l = -dx * sl + dy * cl + self._d_m * math.sin(ep)
        slot_f, slot_l = self._slots[sysid]
        return "ok", d_f - slot_f, d_l - slot_l, closest

    def step(
        self, t_s: float, states: Mapping[int, VehicleState], traffic: Sequence[Obstacle] = ()
    ) -> ControllerOutput:
        """One tick of the user's law, checked and completed (module docstring)."""
        now = {
            sid: dead_reckon(s, t_s)
            for sid, s in states.items()
            if sid in self._known and _finite(s.time_s) and _finite(s.north_m)
        }
        raw = self.law.step(t_s, now, list(traffic))
        if isinstance(raw, LawOutput):
            given, diags = raw.commands, raw.diagnostics
        elif isinstance(raw, Mapping):
            given, diags = raw, {}
        else:
            raise LawError(
                f"law {self.name} at t = {t_s:.3f} s: step returned {type(raw).__name__}, "
                "expected LawOutput or {sysid: VelocityCommand}"
            )
        commands: dict[int, VelocityCommand] = {self.leader_sysid: self._lead_cmd}
        for sid, cmd in given.items():
            if sid not in self._known:
                raise LawError(f"law {self.name} at t = {t_s:.3f} s: command for unknown {sid!r}")
            if not isinstance(cmd, VelocityCommand):
                raise LawError(
                    f"law {self.name} at t = {t_s:.3f} s: command for {sid} is "
                    f"{type(cmd).__name__}, expected VelocityCommand"
                )
            if not (_finite(cmd.speed_mps) and _finite(cmd.turn_rate_rps)):
                raise LawError(
                    f"law {self.name} at t = {t_s:.3f} s: non-finite command for {sid}: "
                    f"{cmd.speed_mps!r} m/s, {cmd.turn_rate_rps!r} rad/s"
                )
            commands[sid] = VelocityCommand(sid, float(cmd.speed_mps), float(cmd.turn_rate_rps))
        diagnostics: dict[int, FollowerDiagnostics] = {}
        # Every member's closest other member or traffic, once a tick (a tree beyond a few).
        points = [(s.north_m, s.east_m) for s in now.values()]
        points += [(ob.north_m, ob.east_m) for ob in traffic]
        closest_of = dict(zip(now, nearest_other_m(points, len(now)), strict=True))
        for sid in self._follower_sysids:
            if sid in now and sid not in given:
                raise LawError(f"law {self.name} at t = {t_s:.3f} s: no command for follower {sid}")
            status, e_f, e_l, closest = self._errors(sid, now, closest_of.get(sid, math.inf))
            d = diags.get(sid) or LawDiagnostics()
            if not isinstance(d, LawDiagnostics):
                raise LawError(
                    f"law {self.name} at t = {t_s:.3f} s: diagnostics for {sid} are "
                    f"{type(d).__name__}, expected LawDiagnostics"
                )
            mine = commands.get(sid)
            v_star = d.v_star_mps if _finite(d.v_star_mps) else (mine.speed_mps if mine else 0.0)
            w_star = (
                d.omega_star_rps
                if _finite(d.omega_star_rps)
                else (mine.turn_rate_rps if mine else 0.0)
            )
            diagnostics[sid] = FollowerDiagnostics(
                sysid=sid,
                leader=self._leader_of[sid],
                status=status,
                e_f_m=e_f,
                e_l_m=e_l,
                v_star_mps=v_star,
                omega_star_rps=w_star,
                v_v_mps=float(d.v_v_mps),
                omega_v_rps=float(d.omega_v_rps),
                avoidance_active=bool(d.avoidance_active) and sid in now,
                against=d.against if d.avoidance_active else None,
                closest_m=closest,
                saturated=bool(d.saturated),
            )
        return ControllerOutput(t_s, commands, diagnostics)


def make_controller(
    scenario: LawScenario, *, avoidance: bool | None = None, kernel: Kernel = "auto"
) -> OuterLoop:
    """The scenario's law: the paper's (``[law] class = "paper"``) or the user's class.

    ``avoidance`` overrides ``[avoidance] enabled`` for either (a user's law
    reads it from the scenario it is given).
    """
    if avoidance is not None:
        scenario = scenario.with_avoidance(avoidance)
    if scenario.law.is_paper:
        return FormationController(scenario, kernel=kernel)
    cls = load_law_class(scenario.law.class_path)
    params: dict[str, Any] = dict(scenario.law.params)
    try:
        law = cls(scenario, params)
    except Exception as exc:  # the user's constructor: report it as the law's error
        raise LawError(
            f"law.class: {scenario.law.class_path}(scenario, {params!r}) failed: "
            f"{type(exc).__name__}: {exc}"
        ) from exc
    return UserLawController(scenario, law, scenario.law.class_path)


__all__ = [
    "LawChoice",
    "LawDiagnostics",
    "LawError",
    "LawOutput",
    "LawScenario",
    "OuterLoop",
    "UserLaw",
    "UserLawController",
    "load_law_class",
    "make_controller",
]
