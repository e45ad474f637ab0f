"""Can every slot be held in the leader's steady turn? Speed and bank each slot needs.

In a steady turn the leader flies a circle of radius ``R = v_L / omega_L``
about a centre on the inside of the turn, and a formation that holds its
slots (eq 2, ``e = 0``) turns as a rigid body about that centre at
``omega_L``: a vehicle at distance ``r`` from the centre flies ``|omega_L| r``
and banks ``atan(v omega_L / g)`` (the coordinated turn,
``mavlayer.flight``). A follower's slot is given in its own leader's frame
(forward along that leader's heading, lateral to its right), and a
sub-leader's heading in the turn is the tangent of its own circle, so trees
of sub-leaders are walked from the root outwards.

A slot is **infeasible** when the speed it needs is outside the speed band
of the outer loop (``outer_loop.speed_min/max``) or the bank it needs is
above ``outer_loop.bank_limit_deg``; it is **marginal** when the speed is
within :data:`MARGIN` of the band's edge. The loader refuses the first
(naming ``follower[k].slot``) and warns about the second
(docs/scenarios.md, docs/scale.md). A straight leader (``omega_L = 0``)
needs ``v_L`` everywhere: always feasible.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from mavlayer.flight import GRAVITY_MPS2

MARGIN = 0.1
"""A needed speed within this fraction of the band's width from an edge is marginal."""


@dataclass(frozen=True)
class SlotNeed:
    """What one follower needs to hold its slot in the leader's steady turn."""

    sysid: int
    index: int
    """Position of the follower in the file's ``[[follower]]`` list (0-based)."""
    speed_mps: float
    """Speed on its circle, ``|omega_L| r``."""
    bank_deg: float
    """Coordinated bank at that speed and ``omega_L``."""
    radius_m: float
    """Distance from the turn's centre."""


@dataclass(frozen=True)
class SlotVerdict:
    """A slot's need against the limits: ``problem`` says what is wrong, if anything."""

    need: SlotNeed
    feasible: bool
    marginal: bool
    problem: str
    """Empty when feasible and not marginal."""


def slot_needs(
    leader_sysid: int,
    leader_speed_mps: float,
    turn_rate_rps: float,
    followers: Sequence[tuple[int, int, float, float]],
    *,
    gravity_mps2: float = GRAVITY_MPS2,
) -> list[SlotNeed]:
    """Speed, bank and radius of every follower ``(sysid, leader, forward_m, lateral_m)``.

    Works in the root leader's frame at the instant considered (x forward, y
    right, centre of the turn at ``(0, v_L / omega_L)``); followers may come in
    any order, each needs its own leader placed first (the loader has checked
    the chains). A straight leader gives ``v_L`` and zero bank everywhere.
    """
    omega = turn_rate_rps
    if omega == 0.0:
        return [
            SlotNeed(sid, k, leader_speed_mps, 0.0, math.inf)
            for k, (sid, _lead, _f, _l) in enumerate(followers)
        ]
    centre_y = leader_speed_mps / omega
    placed: dict[int, tuple[float, float, float]] = {leader_sysid: (0.0, 0.0, 0.0)}
    """sysid -> (x, y, heading) in the root leader's frame."""
    by_sysid = {sid: (lead, f, lat) for sid, lead, f, lat in followers}

    def place(sid: int) -> tuple[float, float, float]:
        chain = []
        cur = sid
        while cur not in placed:
            chain.append(cur)
            cur = by_sysid[cur][0]
        for node in reversed(chain):
            lead, fwd, lat = by_sysid[node]
            lx, ly, lpsi = placed[lead]
            x = lx + fwd * math.cos(lpsi) - lat * math.sin(lpsi)
            y = ly + fwd * math.sin(lpsi) + lat * math.cos(lpsi)
            # Rigid rotation about the centre: velocity = omega * J (p - c), J(a, b) = (-b, a).
            dx, dy = x, y - centre_y
            vx, vy = -omega * dy, omega * dx
            placed[node] = (x, y, math.atan2(vy, vx))
        return placed[sid]

    needs = []
    for k, (sid, _lead, _f, _l) in enumerate(followers):
        x, y, _psi = place(sid)
        radius = math.hypot(x, y - centre_y)
        speed = abs(omega) * radius
        bank = math.degrees(math.atan(speed * abs(omega) / gravity_mps2))
        needs.append(SlotNeed(sid, k, speed, bank, radius))
    return needs


def judge(
    needs: Sequence[SlotNeed],
    speed_band_mps: tuple[float, float],
    bank_limit_deg: float,
    *,
    margin: float = MARGIN,
) -> list[SlotVerdict]:
    """Each need against the speed band and the bank limit."""
    lo, hi = speed_band_mps
    edge = margin * (hi - lo)
    verdicts = []
    for need in needs:
        v = need.speed_mps
        problem = ""
        feasible = True
        marginal = False
        if v > hi:
            feasible = False
            problem = f"needs {v:.1f} m/s in the leader's turn, above the speed band's {hi:.1f} m/s"
        elif v < lo:
            feasible = False
            problem = f"needs {v:.1f} m/s in the leader's turn, below the speed band's {lo:.1f} m/s"
        elif need.bank_deg > bank_limit_deg:
            feasible = False
            problem = (
                f"needs {v:.1f} m/s and a {need.bank_deg:.1f} deg bank in the leader's turn, "
                f"above the bank limit {bank_limit_deg:.1f} deg"
            )
        elif v > hi - edge or v < lo + edge:
            marginal = True
            problem = (
                f"needs {v:.1f} m/s in the leader's turn, close to the speed band "
                f"{lo:.1f}..{hi:.1f} m/s (no margin left to correct errors)"
            )
        verdicts.append(SlotVerdict(need, feasible, marginal, problem))
    return verdicts


def fastest_feasible_turn_dps(
    leader_sysid: int,
    leader_speed_mps: float,
    followers: Sequence[tuple[int, int, float, float]],
    speed_band_mps: tuple[float, float],
    bank_limit_deg: float,
    sign: float = 1.0,
) -> float:
    """The largest ``|omega_L|`` (deg/s, bisected to 0.001) at which every slot is feasible."""
    lo_dps, hi_dps = 0.0, 90.0
    for _ in range(40):
        mid = 0.5 * (lo_dps + hi_dps)
        needs = slot_needs(leader_sysid, leader_speed_mps, sign * math.radians(mid), followers)
        if all(v.feasible for v in judge(needs, speed_band_mps, bank_limit_deg, margin=0.0)):
            lo_dps = mid
        else:
            hi_dps = mid
        if hi_dps - lo_dps < 1e-3:
            break
    return lo_dps


def describe(verdicts: Sequence[SlotVerdict], keys: Mapping[int, str]) -> list[str]:
    """One line per infeasible or marginal slot, naming its key (``keys``: sysid -> key)."""
    return [
        f"{keys.get(v.need.sysid, str(v.need.sysid))} (sysid {v.need.sysid}): {v.problem}"
        for v in verdicts
        if v.problem
    ]
