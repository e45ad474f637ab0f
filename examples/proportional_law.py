"""A user's own outer-loop law: proportional only, no integral terms, no avoidance.

It follows the step contract of ``mavform.laws.interface``: built as
``ProportionalLaw(scenario, params)``, and each tick ``step(t_s, states,
obstacles)`` returns a :class:`~mavform.laws.interface.LawOutput` with one
:class:`~mavform.laws.signals.VelocityCommand` per follower (the leader is
left out: it keeps flying its arc). Named in a scenario file as::

    [law]
    class = "proportional_law:ProportionalLaw"
    [law.params]
    k_p = 0.2

The geometry is the paper's eq 2 and the command the P part of its eq 8,
with the leader's speed and turn rate fed forward: without the integrators
a turning leader leaves a steady formation error, and without eq 9-13 the
followers do not give way to an obstacle. examples/test_my_law.py measures
both against the paper's law.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from mavform.laws.interface import LawDiagnostics, LawOutput
from mavform.laws.signals import Obstacle, VehicleState, VelocityCommand
from mavform.scenario.loader import Scenario


class ProportionalLaw:
    """v = cos(e_psi) a + sin(e_psi) b, omega = (-sin(e_psi) a + cos(e_psi) b) / D with
    a = -k_p e_f + v_L - d_l omega_L and b = -k_p e_l + d_f omega_L (eq 8 without k_i)."""

    def __init__(self, scenario: Scenario, params: Mapping[str, Any]) -> None:
        unknown = set(params) - {"k_p"}
        if unknown:
            raise ValueError(f"unknown parameters {sorted(unknown)} (known: k_p)")
        self.k_p = float(params.get("k_p", 0.2))
        self.slots = {f.sysid: (f.slot.forward_m, f.slot.lateral_m) for f in scenario.followers}
        self.leader_of = {f.sysid: f.leader for f in scenario.followers}
        self.d_m = scenario.outer_loop.control_point_m
        self.speed_band = scenario.outer_loop.speed_limits_mps(scenario.leader.speed_mps)
        self.bank_rad = math.radians(scenario.outer_loop.bank_limit_deg)

    def set_slot(self, sysid: int, forward_m: float, lateral_m: float) -> None:
        """An operator's new slot (``mavform command set-slot``)."""
        self.slots[sysid] = (forward_m, lateral_m)

    def step(
        self, t_s: float, states: Mapping[int, VehicleState], obstacles: Sequence[Obstacle]
    ) -> LawOutput:
        commands: dict[int, VelocityCommand] = {}
        diagnostics: dict[int, LawDiagnostics] = {}
        v_lo, v_hi = self.speed_band
        for sysid, (slot_f, slot_l) in self.slots.items():
            own = states.get(sysid)
            if own is None:
                continue
            lead = states.get(self.leader_of[sysid])
            if lead is None:  # no leader heard from: hold speed, fly straight
                commands[sysid] = VelocityCommand(sysid, own.speed_mps, 0.0)
                continue
            dx, dy = own.north_m - lead.north_m, own.east_m - lead.east_m
            e_psi = math.remainder(own.heading_rad - lead.heading_rad, math.tau)
            c, s = math.cos(lead.heading_rad), math.sin(lead.heading_rad)
            d_f = dx * c + dy * s + self.d_m * math.cos(e_psi)  # eq 2
            d_l = -dx * s + dy * c + self.d_m * math.sin(e_psi)
            a = -self.k_p * (d_f - slot_f) + lead.speed_mps - d_l * lead.turn_rate_rps
            b = -self.k_p * (d_l - slot_l) + d_f * lead.turn_rate_rps
            v = math.cos(e_psi) * a + math.sin(e_psi) * b
            w = (-math.sin(e_psi) * a + math.cos(e_psi) * b) / self.d_m
            w_max = 9.80665 * math.tan(self.bank_rad) / max(own.speed_mps, 0.1)
            v_cmd, w_cmd = min(max(v, v_lo), v_hi), min(max(w, -w_max), w_max)
            commands[sysid] = VelocityCommand(sysid, v_cmd, w_cmd)
            diagnostics[sysid] = LawDiagnostics(saturated=(v_cmd, w_cmd) != (v, w))
        return LawOutput(commands, diagnostics)
