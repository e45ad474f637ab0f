"""Scenario files: the TOML format of DESIGN.md, loaded strictly into frozen dataclasses.

Sections: ``[scenario]``, ``[leader]`` and ``[[follower]]`` are required;
``[outer_loop]``, ``[avoidance]`` (with ``[avoidance.impedance]``),
``[inner_loop]``, ``[home]``, ``[[obstacle]]`` and ``[[fault]]`` have defaults.
Unknown keys, wrong types and impossible values raise :class:`ScenarioError`
whose message starts with the offending key, e.g.
``avoidance.d_min_m: must be less than avoidance.d_max_m (100.0)``.

Bundled scenarios live in ``mavform/scenario/bundled/*.toml`` and are found by name
(``load_scenario("paper-s1")``).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from mavform.laws.avoidance import AVOIDANCE_LAWS, AvoidanceConfig, ImpedanceConfig
from mavform.laws.formation import OuterLoopConfig
from mavlayer.errors import MavformError
from mavlayer.profile import ACTUATOR_NAMES

RESERVED_SYSIDS: tuple[int, ...] = (254, 255)
"""System ids taken by the traffic source (254) and the manager (255)."""


class ScenarioError(MavformError, ValueError):
    """A scenario file or name that cannot be used; the message names the key."""


@dataclass(frozen=True)
class ScenarioInfo:
    """The ``[scenario]`` section."""

    name: str
    """Scenario name (used for run directories and reports)."""
    duration_s: float
    """Simulated flight time, s."""
    seed: int = 0
    """Seed of every random generator of the run."""
    description: str = ""
    """Free text."""


@dataclass(frozen=True)
class Start:
    """Initial pose of a vehicle in the local NED frame around home."""

    north_m: float
    """Start position north of home, m."""
    east_m: float
    """Start position east of home, m."""
    heading_deg: float = 0.0
    """Start heading, deg from north toward east."""
    down_m: float = 0.0
    """Start position below home, m."""
    speed_mps: float | None = None
    """Start speed, m/s (None: the leader's speed_mps)."""


@dataclass(frozen=True)
class Slot:
    """Desired formation distances ``(d_f^d, d_l^d)`` to the follower's leader (eq 2)."""

    forward_m: float
    """Desired forward distance d_f^d, m (negative behind the leader)."""
    lateral_m: float
    """Desired lateral distance d_l^d, m (positive to the leader's right)."""


@dataclass(frozen=True)
class LeaderConfig:
    """The ``[leader]`` section: the formation's leader flies a fixed arc."""

    sysid: int
    """MAVLink system id."""
    start: Start
    """Initial pose."""
    speed_mps: float
    """Commanded speed v_L, m/s."""
    turn_rate_dps: float
    """Commanded turn rate omega_L, deg/s (positive to the right)."""

    @property
    def turn_rate_rps(self) -> float:
        """omega_L in rad/s."""
        return math.radians(self.turn_rate_dps)


@dataclass(frozen=True)
class FollowerConfig:
    """One ``[[follower]]``: keeps ``slot`` relative to ``leader``."""

    sysid: int
    """MAVLink system id."""
    leader: int
    """System id of the vehicle it follows (the leader or another follower)."""
    start: Start
    """Initial pose."""
    slot: Slot
    """Desired forward and lateral distances."""


@dataclass(frozen=True)
class InnerLoopConfig:
    """The ``[inner_loop]`` section: what the vehicles run onboard (eq 14-18)."""

    mrac: bool = True
    """Direct adaptive MRAC on (False: the fixed-gain LQR baseline, ``--no-ftc``)."""
    adaptation_gain: float = 20.0
    """Gain of the normalised gradient adaptation."""
    actuator_limit_deg: float = 25.0
    """Surface deflection limit, deg."""
    dt_s: float = 0.01
    """Inner-loop (physics and MRAC) step, s (at most 0.01: the vehicle runs >= 100 Hz)."""


@dataclass(frozen=True)
class HomeConfig:
    """The ``[home]`` section: the geodetic origin of the local frame."""

    lat_deg: float = 47.397742
    """Home latitude, deg (PX4 SITL's default)."""
    lon_deg: float = 8.545594
    """Home longitude, deg."""
    alt_m: float = 488.0
    """Home altitude above mean sea level, m."""


@dataclass(frozen=True)
class ObstacleConfig:
    """One ``[[obstacle]]``: traffic on a straight line at constant velocity."""

    north_m: float
    """Position north of home at t = 0, m."""
    east_m: float
    """Position east of home at t = 0, m."""
    north_mps: float = 0.0
    """Velocity north, m/s."""
    east_mps: float = 0.0
    """Velocity east, m/s."""
    icao_address: int = 0
    """ICAO address for ADSB_VEHICLE (24 bit)."""
    reported_from_s: float = 0.0
    """First time the traffic source reports it, s (it flies its line from t = 0 regardless)."""

    @property
    def ident(self) -> str:
        """Obstacle name as :class:`mavform.laws.signals.Obstacle` uses it."""
        return f"traffic-{self.icao_address:06x}"

    def position_m(self, t_s: float) -> tuple[float, float]:
        """``(north_m, east_m)`` at time ``t_s``."""
        return self.north_m + self.north_mps * t_s, self.east_m + self.east_mps * t_s


@dataclass(frozen=True)
class FaultConfig:
    """One ``[[fault]]``: an actuator stuck from ``at_s`` (eq 5-6)."""

    sysid: int
    """Vehicle that fails."""
    at_s: float
    """Time of the failure, s."""
    actuator: str
    """``elevator``, ``throttle``, ``aileron`` or ``rudder``."""
    stuck_deg: float | None = None
    """Stuck position, deg, within +/-45 (None: where the surface is at injection).

    For the throttle the value is taken in the model's units times 180/pi.
    """
    clear_s: float | None = None
    """Time the fault clears, s (None: never)."""

    @property
    def actuator_index(self) -> int:
        """Index 0..3 in the input vector (MAVLink instance is this + 1)."""
        return ACTUATOR_NAMES.index(self.actuator)


@dataclass(frozen=True)
class Scenario:
    """A whole scenario file."""

    info: ScenarioInfo
    """``[scenario]``."""
    leader: LeaderConfig
    """``[leader]``."""
    followers: tuple[FollowerConfig, ...]
    """``[[follower]]`` in file order."""
    outer_loop: OuterLoopConfig = field(default_factory=OuterLoopConfig)
    """``[outer_loop]``."""
    avoidance: AvoidanceConfig = field(default_factory=AvoidanceConfig)
    """``[avoidance]``."""
    inner_loop: InnerLoopConfig = field(default_factory=InnerLoopConfig)
    """``[inner_loop]``."""
    home: HomeConfig = field(default_factory=HomeConfig)
    """``[home]``."""
    obstacles: tuple[ObstacleConfig, ...] = ()
    """``[[obstacle]]``."""
    faults: tuple[FaultConfig, ...] = ()
    """``[[fault]]``."""

    @property
    def name(self) -> str:
        """The scenario's name."""
        return self.info.name

    @property
    def sysids(self) -> tuple[int, ...]:
        """Leader first, then followers in file order."""
        return (self.leader.sysid, *(f.sysid for f in self.followers))

    def start_of(self, sysid: int) -> Start:
        """Initial pose of vehicle ``sysid``."""
        if sysid == self.leader.sysid:
            return self.leader.start
        for f in self.followers:
            if f.sysid == sysid:
                return f.start
        raise KeyError(sysid)

    def with_avoidance(self, enabled: bool) -> Scenario:
        """A copy with avoidance switched on or off (``--no-avoidance``)."""
        return dataclasses.replace(
            self, avoidance=dataclasses.replace(self.avoidance, enabled=enabled)
        )

    def with_law(self, law: str) -> Scenario:
        """A copy flying avoidance law ``law`` (``paper`` | ``protected``)."""
        if law not in AVOIDANCE_LAWS:
            raise ScenarioError(
                f"avoidance.law: unknown law {law!r} (expected one of {', '.join(AVOIDANCE_LAWS)})"
            )
        return dataclasses.replace(
            self,
            avoidance=dataclasses.replace(self.avoidance, law=law),  # type: ignore[arg-type]
        )

    def with_mrac(self, enabled: bool) -> Scenario:
        """A copy with the MRAC switched on or off (``--no-ftc``)."""
        return dataclasses.replace(
            self, inner_loop=dataclasses.replace(self.inner_loop, mrac=enabled)
        )


_REQUIRED: Any = object()


def _type_name(value: object) -> str:
    return {
        bool: "boolean",
        int: "integer",
        float: "number",
        str: "string",
        dict: "table",
        list: "array",
    }.get(type(value), type(value).__name__)


class _Table:
    """A TOML table being read: typed getters, key paths in errors, no leftovers."""

    def __init__(self, data: object, path: str) -> None:
        if not isinstance(data, dict):
            raise ScenarioError(f"{path}: expected a table, got {_type_name(data)}")
        self.data: dict[str, Any] = data
        self.path = path
        self.used: set[str] = set()

    def key(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def fail(self, key: str, message: str) -> ScenarioError:
        return ScenarioError(f"{self.key(key)}: {message}")

    def _raw(self, key: str, default: Any) -> Any:
        self.used.add(key)
        if key not in self.data:
            if default is _REQUIRED:
                raise self.fail(key, "missing (required)")
            return default
        return self.data[key]

    def number(
        self,
        key: str,
        default: Any = _REQUIRED,
        *,
        minimum: float | None = None,
        exclusive_minimum: float | None = None,
        maximum: float | None = None,
    ) -> Any:
        value = self._raw(key, default)
        if key not in self.data:
            return value
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(key, f"expected a number, got {_type_name(value)}")
        value = float(value)
        if not math.isfinite(value):
            raise self.fail(key, f"must be finite, got {value}")
        if minimum is not None and value < minimum:
            raise self.fail(key, f"must be at least {minimum}, got {value}")
        if exclusive_minimum is not None and value <= exclusive_minimum:
            raise self.fail(key, f"must be greater than {exclusive_minimum}, got {value}")
        if maximum is not None and value > maximum:
            raise self.fail(key, f"must be at most {maximum}, got {value}")
        return value

    def integer(
        self,
        key: str,
        default: Any = _REQUIRED,
        *,
        minimum: int | None = None,
        maximum: int | None = None,
    ) -> Any:
        value = self._raw(key, default)
        if key not in self.data:
            return value
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"expected an integer, got {_type_name(value)}")
        if minimum is not None and value < minimum:
            raise self.fail(key, f"must be at least {minimum}, got {value}")
        if maximum is not None and value > maximum:
            raise self.fail(key, f"must be at most {maximum}, got {value}")
        return value

    def boolean(self, key: str, default: Any = _REQUIRED) -> Any:
        value = self._raw(key, default)
        if key in self.data and not isinstance(value, bool):
            raise self.fail(key, f"expected true or false, got {_type_name(value)}")
        return value

    def string(self, key: str, default: Any = _REQUIRED) -> Any:
        value = self._raw(key, default)
        if key in self.data and not isinstance(value, str):
            raise self.fail(key, f"expected a string, got {_type_name(value)}")
        return value

    def table(self, key: str, required: bool = False) -> _Table | None:
        value = self._raw(key, _REQUIRED if required else None)
        if value is None:
            return None
        return _Table(value, self.key(key))

    def tables(self, key: str, required: bool = False) -> list[_Table]:
        value = self._raw(key, _REQUIRED if required else [])
        if not isinstance(value, list):
            raise self.fail(
                key, f"expected an array of tables ([[{key}]]), got {_type_name(value)}"
            )
        if required and not value:
            raise self.fail(key, "at least one is required")
        return [_Table(item, f"{self.key(key)}[{i}]") for i, item in enumerate(value)]

    def finish(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            expected = ", ".join(sorted(self.used))
            raise self.fail(unknown[0], f"unknown key (expected one of: {expected})")


def _start(t: _Table) -> Start:
    start = Start(
        north_m=t.number("north_m"),
        east_m=t.number("east_m"),
        heading_deg=t.number("heading_deg", 0.0),
        down_m=t.number("down_m", 0.0),
        speed_mps=t.number("speed_mps", None, exclusive_minimum=0.0),
    )
    t.finish()
    return start


def _sysid(t: _Table, key: str = "sysid") -> int:
    value = t.integer(key, minimum=1, maximum=253)
    return int(value)


def _outer_loop(t: _Table | None) -> OuterLoopConfig:
    d = OuterLoopConfig()
    if t is None:
        return d
    cfg = OuterLoopConfig(
        k1p=t.number("k1p", d.k1p, minimum=0.0),
        k1i=t.number("k1i", d.k1i, minimum=0.0),
        k2p=t.number("k2p", d.k2p, minimum=0.0),
        k2i=t.number("k2i", d.k2i, minimum=0.0),
        control_point_m=t.number("control_point_m", d.control_point_m, exclusive_minimum=0.0),
        speed_min_ratio=t.number("speed_min_ratio", d.speed_min_ratio, exclusive_minimum=0.0),
        speed_max_ratio=t.number("speed_max_ratio", d.speed_max_ratio, exclusive_minimum=0.0),
        speed_min_mps=t.number("speed_min_mps", None, exclusive_minimum=0.0),
        speed_max_mps=t.number("speed_max_mps", None, exclusive_minimum=0.0),
        bank_limit_deg=t.number(
            "bank_limit_deg", d.bank_limit_deg, exclusive_minimum=0.0, maximum=85.0
        ),
        rate_hz=t.number("rate_hz", d.rate_hz, exclusive_minimum=0.0, maximum=1000.0),
        anti_windup=t.boolean("anti_windup", d.anti_windup),
    )
    t.finish()
    if cfg.speed_max_ratio <= cfg.speed_min_ratio:
        raise t.fail(
            "speed_max_ratio",
            f"must be greater than {t.key('speed_min_ratio')} ({cfg.speed_min_ratio})",
        )
    if (
        cfg.speed_min_mps is not None
        and cfg.speed_max_mps is not None
        and cfg.speed_max_mps <= cfg.speed_min_mps
    ):
        raise t.fail(
            "speed_max_mps", f"must be greater than {t.key('speed_min_mps')} ({cfg.speed_min_mps})"
        )
    return cfg


def _avoidance(t: _Table | None) -> AvoidanceConfig:
    d = AvoidanceConfig()
    if t is None:
        return d
    imp_t = t.table("impedance")
    imp = d.impedance
    if imp_t is not None:
        imp = ImpedanceConfig(
            k_i=imp_t.number("k_i", imp.k_i, exclusive_minimum=0.0),
            k_d=imp_t.number("k_d", imp.k_d, minimum=0.0),
            k_e=imp_t.number("k_e", imp.k_e, exclusive_minimum=0.0),
        )
        imp_t.finish()
    law = t.string("law", d.law)
    if law not in AVOIDANCE_LAWS:
        raise t.fail("law", f"unknown law {law!r} (expected one of {', '.join(AVOIDANCE_LAWS)})")
    cfg = AvoidanceConfig(
        enabled=t.boolean("enabled", d.enabled),
        law=law,
        alpha=t.number("alpha", d.alpha, exclusive_minimum=0.0),
        d_max_m=t.number("d_max_m", d.d_max_m, exclusive_minimum=0.0),
        d_min_m=t.number("d_min_m", d.d_min_m, exclusive_minimum=0.0),
        f_max=t.number("f_max", d.f_max, exclusive_minimum=0.0),
        impedance=imp,
        output_scale=t.number("output_scale", d.output_scale, minimum=0.0),
        active_threshold=t.number("active_threshold", d.active_threshold, exclusive_minimum=0.0),
        speed_scale_mps=t.number("speed_scale_mps", d.speed_scale_mps, minimum=0.0),
        turn_scale_rps=t.number("turn_scale_rps", d.turn_scale_rps, minimum=0.0),
        damping_ratio=t.number("damping_ratio", d.damping_ratio, exclusive_minimum=0.0),
        core_members=t.boolean("core_members", d.core_members),
        side_hold_m=t.number("side_hold_m", d.side_hold_m, minimum=0.0),
        margin_m=t.number("margin_m", d.margin_m, minimum=0.0),
        horizon_s=t.number("horizon_s", d.horizon_s, exclusive_minimum=0.0, maximum=600.0),
        member_horizon_s=t.number(
            "member_horizon_s", d.member_horizon_s, exclusive_minimum=0.0, maximum=600.0
        ),
        bank_limit_deg=t.number(
            "bank_limit_deg", d.bank_limit_deg, exclusive_minimum=0.0, maximum=85.0
        ),
        rejoin_intercept_deg=t.number(
            "rejoin_intercept_deg", d.rejoin_intercept_deg, exclusive_minimum=0.0, maximum=90.0
        ),
        rejoin_turn_rate_dps=t.number(
            "rejoin_turn_rate_dps", d.rejoin_turn_rate_dps, exclusive_minimum=0.0, maximum=180.0
        ),
        slot_rate_ratio=t.number("slot_rate_ratio", d.slot_rate_ratio, minimum=0.0),
        preview_s=t.number("preview_s", d.preview_s, exclusive_minimum=0.0, maximum=10.0),
        reaction_s=t.number("reaction_s", d.reaction_s, minimum=0.0, maximum=10.0),
        leader_return_gain=t.number("leader_return_gain", d.leader_return_gain, minimum=0.0),
        traffic_max_speed_mps=t.number(
            "traffic_max_speed_mps", d.traffic_max_speed_mps, exclusive_minimum=0.0
        ),
        traffic_coast_s=t.number("traffic_coast_s", d.traffic_coast_s, minimum=0.0),
    )
    t.finish()
    if cfg.d_min_m >= cfg.d_max_m:
        raise t.fail("d_min_m", f"must be less than {t.key('d_max_m')} ({cfg.d_max_m})")
    return cfg


def _inner_loop(t: _Table | None) -> InnerLoopConfig:
    d = InnerLoopConfig()
    if t is None:
        return d
    cfg = InnerLoopConfig(
        mrac=t.boolean("mrac", d.mrac),
        adaptation_gain=t.number("adaptation_gain", d.adaptation_gain, minimum=0.0),
        actuator_limit_deg=t.number(
            "actuator_limit_deg", d.actuator_limit_deg, exclusive_minimum=0.0, maximum=45.0
        ),
        dt_s=t.number("dt_s", d.dt_s, exclusive_minimum=0.0, maximum=0.01),
    )
    t.finish()
    return cfg


def _home(t: _Table | None) -> HomeConfig:
    d = HomeConfig()
    if t is None:
        return d
    cfg = HomeConfig(
        lat_deg=t.number("lat_deg", d.lat_deg, minimum=-90.0, maximum=90.0),
        lon_deg=t.number("lon_deg", d.lon_deg, minimum=-180.0, maximum=180.0),
        alt_m=t.number("alt_m", d.alt_m, minimum=-500.0, maximum=20000.0),
    )
    t.finish()
    return cfg


def _obstacle(t: _Table, index: int) -> ObstacleConfig:
    start = t.table("start", required=True)
    assert start is not None
    north_m = start.number("north_m")
    east_m = start.number("east_m")
    start.finish()
    vel = t.table("velocity")
    north_mps = east_mps = 0.0
    if vel is not None:
        north_mps = vel.number("north_mps", 0.0)
        east_mps = vel.number("east_mps", 0.0)
        vel.finish()
    icao = t.integer("icao_address", 0xA00001 + index, minimum=0, maximum=0xFFFFFF)
    reported_from_s = t.number("reported_from_s", 0.0, minimum=0.0)
    t.finish()
    return ObstacleConfig(north_m, east_m, north_mps, east_mps, int(icao), reported_from_s)


def _fault(t: _Table, sysids: tuple[int, ...]) -> FaultConfig:
    sysid = _sysid(t)
    if sysid not in sysids:
        raise t.fail("sysid", f"no vehicle with sysid {sysid} (vehicles: {list(sysids)})")
    actuator = t.string("actuator")
    if actuator not in ACTUATOR_NAMES:
        raise t.fail(
            "actuator", f"unknown actuator {actuator!r} (expected one of {ACTUATOR_NAMES})"
        )
    cfg = FaultConfig(
        sysid=sysid,
        at_s=t.number("at_s", minimum=0.0),
        actuator=actuator,
        stuck_deg=t.number("stuck_deg", None, minimum=-45.0, maximum=45.0),
        clear_s=t.number("clear_s", None, minimum=0.0),
    )
    t.finish()
    if cfg.clear_s is not None and cfg.clear_s <= cfg.at_s:
        raise t.fail("clear_s", f"must be later than {t.key('at_s')} ({cfg.at_s})")
    return cfg


def scenario_from_dict(data: object) -> Scenario:
    """Build a :class:`Scenario` from parsed TOML, rejecting anything doubtful."""
    root = _Table(data, "")
    s = root.table("scenario", required=True)
    assert s is not None
    info = ScenarioInfo(
        name=s.string("name"),
        duration_s=s.number("duration_s", exclusive_minimum=0.0, maximum=1e6),
        seed=int(s.integer("seed", 0, minimum=0)),
        description=s.string("description", ""),
    )
    if not info.name.strip():
        raise s.fail("name", "must not be empty")
    s.finish()

    lt = root.table("leader", required=True)
    assert lt is not None
    st = lt.table("start", required=True)
    assert st is not None
    leader = LeaderConfig(
        sysid=_sysid(lt),
        start=_start(st),
        speed_mps=lt.number("speed_mps", exclusive_minimum=0.0, maximum=500.0),
        turn_rate_dps=lt.number("turn_rate_dps", 0.0, minimum=-90.0, maximum=90.0),
    )
    lt.finish()

    seen = {leader.sysid: "leader.sysid"}
    raw_followers: list[tuple[_Table, int, int | None, Start, Slot]] = []
    for ft in root.tables("follower", required=True):
        sysid = _sysid(ft)
        if sysid in seen:
            raise ft.fail("sysid", f"duplicate sysid {sysid} (also {seen[sysid]})")
        seen[sysid] = ft.key("sysid")
        lead = ft.integer("leader", None, minimum=1, maximum=253)
        st = ft.table("start", required=True)
        sl = ft.table("slot", required=True)
        assert st is not None and sl is not None
        start = _start(st)
        slot = Slot(forward_m=sl.number("forward_m"), lateral_m=sl.number("lateral_m"))
        sl.finish()
        ft.finish()
        raw_followers.append((ft, sysid, lead, start, slot))

    followers: list[FollowerConfig] = []
    for ft, sysid, lead, start, slot in raw_followers:
        leader_id = leader.sysid if lead is None else int(lead)
        if leader_id == sysid:
            raise ft.fail("leader", "a follower cannot follow itself")
        if leader_id not in seen:
            raise ft.fail("leader", f"no vehicle with sysid {leader_id}")
        followers.append(FollowerConfig(sysid, leader_id, start, slot))
    _check_chains(followers, leader.sysid, [ft for ft, *_ in raw_followers])

    sysids = tuple(seen)
    scenario = Scenario(
        info=info,
        leader=leader,
        followers=tuple(followers),
        outer_loop=_outer_loop(root.table("outer_loop")),
        avoidance=_avoidance(root.table("avoidance")),
        inner_loop=_inner_loop(root.table("inner_loop")),
        home=_home(root.table("home")),
        obstacles=tuple(_obstacle(t, i) for i, t in enumerate(root.tables("obstacle"))),
        faults=tuple(_fault(t, sysids) for t in root.tables("fault")),
    )
    root.finish()
    return scenario


def _check_chains(followers: list[FollowerConfig], leader_sysid: int, tables: list[_Table]) -> None:
    """Every follower must reach the leader through its chain of leaders (no cycles)."""
    lead_of = {f.sysid: f.leader for f in followers}
    for f, t in zip(followers, tables, strict=True):
        visited = {f.sysid}
        cur = f.leader
        while cur != leader_sysid:
            if cur in visited:
                raise t.fail("leader", f"leader chain from sysid {f.sysid} forms a cycle")
            visited.add(cur)
            cur = lead_of[cur]


def parse_scenario(text: str, source: str = "<string>") -> Scenario:
    """Parse scenario TOML text; ``source`` names it in errors of TOML syntax."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from exc
    return scenario_from_dict(data)


def list_bundled() -> list[str]:
    """Names of the scenarios shipped with the package, sorted."""
    folder = resources.files("mavform.scenario").joinpath("bundled")
    return sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a scenario file, or a bundled scenario by name (``"paper-s1"``)."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise ScenarioError(f"{path}: cannot read: {exc.strerror or exc}") from exc
        except UnicodeDecodeError as exc:
            raise ScenarioError(f"{path}: not UTF-8 text") from exc
        return parse_scenario(text, str(path))
    name = str(name_or_path)
    bundled = list_bundled()
    if name not in bundled:
        raise ScenarioError(
            f"{name}: no such scenario file or bundled scenario (bundled: {', '.join(bundled)})"
        )
    bundled_file = resources.files("mavform.scenario").joinpath("bundled", f"{name}.toml")
    text = bundled_file.read_text("utf-8")
    return parse_scenario(text, f"bundled:{name}")
