"""Big formations that are easy to write: slots of common shapes and their scenario TOML.

:func:`shape_offsets` places N followers behind (or beside) a leader at the
origin, in the leader's frame (``forward_m``, ``lateral_m`` of eq 2:
negative forward is behind, positive lateral is right):

- ``vee``: pairs at ``(-k s, -k s)`` and ``(-k s, +k s)``, k = 1, 2, ... (the
  paper's triangle is the vee of 2 with s = 100 m);
- ``echelon``: ``(-k s, +k s)`` (``echelon-left``: ``-k s`` lateral);
- ``line``: line abreast, ``(0, -k s)`` and ``(0, +k s)`` alternately;
- ``column``: ``(-k s, 0)``;
- ``grid``: rows of ``ceil(sqrt(N + 1))`` vehicles s apart, the leader in the
  middle of the front row, rows s apart behind it.

:func:`assign_leaders` turns any placement into a tree of sub-leaders: with
a fan-out B each vehicle leads at most B others, every follower takes the
closest vehicle ahead of it (or level with it, nearer the leader) that still has
room, and its slot is its offset from that sub-leader. Fan-out 0 has every
follower follow the leader directly (the paper's structure).

:func:`scenario_toml` writes a whole scenario (leader path, followers
starting on their slots, optional ``[outer_loop]`` band) that
:func:`mavform.scenario.loader.parse_scenario` accepts; ``mavform scenario
new`` is its command line (docs/scale.md).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from mavform.scenario.loader import ScenarioError
from mavlayer.profile import MAX_VEHICLE_SYSID

SHAPES: tuple[str, ...] = ("vee", "echelon", "echelon-left", "line", "column", "grid")
"""Shapes :func:`shape_offsets` knows."""

MAX_FOLLOWERS = MAX_VEHICLE_SYSID - 1
"""Followers one scenario can hold: vehicle sysids are 1..250 (as sim-vehicle takes them), one
is the leader's."""


@dataclass(frozen=True)
class PlacedFollower:
    """One follower of a generated formation."""

    sysid: int
    leader: int
    """Whom it follows: the leader's sysid or a sub-leader's."""
    forward_m: float
    """Slot ahead of its own leader (negative: behind), m."""
    lateral_m: float
    """Slot right of its own leader, m."""
    north_m: float
    """Where the slot is at t = 0 (the leader at the origin heading north), m."""
    east_m: float


def shape_offsets(shape: str, n: int, spacing_m: float) -> list[tuple[float, float]]:
    """``n`` follower positions ``(forward_m, lateral_m)`` relative to the leader."""
    if shape not in SHAPES:
        raise ScenarioError(f"shape: expected one of {', '.join(SHAPES)}, got {shape!r}")
    if not 1 <= n <= MAX_FOLLOWERS:
        raise ScenarioError(f"followers: expected 1..{MAX_FOLLOWERS}, got {n}")
    if not (spacing_m > 0.0 and math.isfinite(spacing_m)):
        raise ScenarioError(f"spacing_m: must be a positive number, got {spacing_m}")
    s = spacing_m
    out: list[tuple[float, float]] = []
    if shape == "grid":
        cols = math.ceil(math.sqrt(n + 1))
        middle = (cols - 1) // 2
        cell = 0
        while len(out) < n:
            row, col = divmod(cell, cols)
            cell += 1
            if row == 0 and col == middle:
                continue  # the leader's place
            out.append((-row * s, (col - middle) * s))
        return out
    for k in range(n):
        pair, side = divmod(k, 2)
        rank = k + 1
        if shape == "vee":
            d = (pair + 1) * s
            out.append((-d, -d if side == 0 else d))
        elif shape == "echelon":
            out.append((-rank * s, rank * s))
        elif shape == "echelon-left":
            out.append((-rank * s, -rank * s))
        elif shape == "line":
            d = (pair + 1) * s
            out.append((0.0, -d if side == 0 else d))
        else:  # column
            out.append((-rank * s, 0.0))
    return out


def follower_sysids(n: int, leader_sysid: int = 1) -> list[int]:
    """``n`` sysids for the followers: 1..250 in order, skipping the leader's."""
    free = [s for s in range(1, MAX_VEHICLE_SYSID + 1) if s != leader_sysid]
    if n > len(free):
        raise ScenarioError(f"followers: at most {len(free)} besides the leader, got {n}")
    return free[:n]


def assign_leaders(
    offsets: Sequence[tuple[float, float]],
    sysids: Sequence[int],
    leader_sysid: int,
    fan_out: int,
) -> list[PlacedFollower]:
    """Each follower's leader and slot: the leader (``fan_out`` 0) or a tree of sub-leaders.

    With fan-out B > 0 followers are taken nearest the leader first; each
    picks, among the vehicles already placed that lead fewer than B, the
    nearest one not behind it, so every slot points forward or sideways along
    the tree and no chain forms a cycle.
    """
    if fan_out < 0:
        raise ScenarioError(f"fan_out: must be >= 0, got {fan_out}")
    order = sorted(range(len(offsets)), key=lambda i: (math.hypot(*offsets[i]), i))
    placed: list[tuple[int, float, float]] = [(leader_sysid, 0.0, 0.0)]
    children: dict[int, int] = {leader_sysid: 0}
    lead_of: dict[int, int] = {}
    for i in order:
        fwd, lat = offsets[i]
        sid = sysids[i]
        if fan_out == 0:
            lead_of[sid] = leader_sysid
        else:
            candidates = [
                (math.hypot(fwd - pf, lat - pl), psid)
                for psid, pf, pl in placed
                if children[psid] < fan_out and pf >= fwd - 1e-9
            ]
            if not candidates:  # everyone ahead is full: the nearest with room at all
                candidates = [
                    (math.hypot(fwd - pf, lat - pl), psid)
                    for psid, pf, pl in placed
                    if children[psid] < fan_out
                ]
            lead_of[sid] = min(candidates)[1]
        children[lead_of[sid]] += 1
        children[sid] = 0
        placed.append((sid, fwd, lat))
    where = {psid: (pf, pl) for psid, pf, pl in placed}
    out = []
    for i, sid in enumerate(sysids):
        fwd, lat = offsets[i]
        lf, ll = where[lead_of[sid]]
        out.append(PlacedFollower(sid, lead_of[sid], fwd - lf, lat - ll, fwd, lat))
    return out


def _num(value: float) -> str:
    text = f"{value:.3f}".rstrip("0")
    return text + "0" if text.endswith(".") else text


@dataclass(frozen=True)
class FormationSpec:
    """What ``mavform scenario new`` is asked for."""

    shape: str
    followers: int
    spacing_m: float = 120.0
    name: str = ""
    """Scenario name (empty: ``<shape>-<N>``)."""
    duration_s: float = 60.0
    speed_mps: float = 10.0
    """The leader's speed (the vehicles' trim speed)."""
    turn_rate_dps: float = 0.0
    """The leader's steady turn (0: straight)."""
    fan_out: int = 0
    """Vehicles each vehicle leads (0: all follow the leader; B > 0: a tree)."""
    leader_sysid: int = 1
    speed_max_ratio: float | None = None
    """``[outer_loop] speed_max_ratio`` (None: the default band)."""
    slot_check: str = "refuse"

    @property
    def scenario_name(self) -> str:
        """The name written into ``[scenario]``."""
        tree = f"-tree{self.fan_out}" if self.fan_out else ""
        return self.name or f"{self.shape}{tree}-{self.followers}"


def placed_followers(spec: FormationSpec) -> list[PlacedFollower]:
    """The followers of ``spec``: sysids, leaders, slots and starts."""
    offsets = shape_offsets(spec.shape, spec.followers, spec.spacing_m)
    sysids = follower_sysids(spec.followers, spec.leader_sysid)
    return assign_leaders(offsets, sysids, spec.leader_sysid, spec.fan_out)


def scenario_toml(spec: FormationSpec) -> str:
    """The scenario file of ``spec`` (followers start on their slots, heading north)."""
    followers = placed_followers(spec)
    path = "straight" if spec.turn_rate_dps == 0.0 else f"turning {spec.turn_rate_dps} deg/s"
    tree = f", a tree of fan-out {spec.fan_out}" if spec.fan_out else ""
    lines = [
        f"# Generated by `mavform scenario new {spec.shape}`: {spec.followers} followers, "
        f"{_num(spec.spacing_m)} m apart{tree};",
        f"# the leader flies {_num(spec.speed_mps)} m/s, {path}.",
        "",
        "[scenario]",
        f'name = "{spec.scenario_name}"',
        f"duration_s = {_num(spec.duration_s)}",
        "seed = 0",
        f'description = "{spec.shape} of {spec.followers} followers, {_num(spec.spacing_m)} m"',
    ]
    if spec.slot_check != "refuse":
        lines.append(f'slot_check = "{spec.slot_check}"')
    lines += [
        "",
        "[leader]",
        f"sysid = {spec.leader_sysid}",
        "start = { north_m = 0.0, east_m = 0.0, heading_deg = 0.0 }",
        f"speed_mps = {_num(spec.speed_mps)}",
        f"turn_rate_dps = {_num(spec.turn_rate_dps)}",
    ]
    if spec.speed_max_ratio is not None:
        lines += ["", "[outer_loop]", f"speed_max_ratio = {_num(spec.speed_max_ratio)}"]
    for f in followers:
        lines += [
            "",
            "[[follower]]",
            f"sysid = {f.sysid}",
            f"leader = {f.leader}",
            f"start = {{ north_m = {_num(f.north_m)}, east_m = {_num(f.east_m)}, "
            "heading_deg = 0.0 }",
            f"slot = {{ forward_m = {_num(f.forward_m)}, lateral_m = {_num(f.lateral_m)} }}",
        ]
    return "\n".join(lines) + "\n"
