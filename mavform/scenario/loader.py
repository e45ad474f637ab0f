"""Scenario files: the TOML format of docs/scenarios.md, loaded strictly into frozen dataclasses.

Sections: ``[scenario]``, ``[leader]`` and ``[[follower]]`` are required;
``[outer_loop]``, ``[avoidance]`` (with ``[avoidance.impedance]``),
``[inner_loop]``, ``[home]``, ``[[obstacle]]``, ``[[fault]]``, ``[jsbsim]``,
``[weather]`` and ``[law]`` (the outer-loop law: the paper's, or a user's class
named ``module:Class``, docs/testing-plugin.md) have defaults. The airframe the
vehicles fly is ``scenario.airframe`` (``"linear"``, the paper's model, by
default, or ``"jsbsim:MODEL"``), for one vehicle its ``airframe`` key; only the
name's form is checked here (the runner looks the model up).
Unknown keys, wrong types and impossible values raise :class:`ScenarioError`
whose message starts with the offending key, e.g.
``avoidance.d_min_m: must be less than avoidance.d_max_m (100.0)``.

Bundled scenarios live in ``mavform/scenario/bundled/*.toml`` and are found by name
(``load_scenario("paper-s1")``).
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from mavform.laws.avoidance import AVOIDANCE_LAWS, AvoidanceConfig, ImpedanceConfig
from mavform.laws.formation import OuterLoopConfig
from mavform.scenario import feasibility
from mavlayer.errors import MavformError
from mavlayer.profile import ACTUATOR_NAMES, AUTOPILOT_DIALECTS, MAX_VEHICLE_SYSID

LINEAR_AIRFRAME = "linear"
"""The paper's linear airframe (the default)."""
AIRFRAME_NAME = re.compile(r"linear|jsbsim:[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
"""What an airframe name may look like: ``linear`` or ``jsbsim:MODEL``."""
TURBULENCE_MODELS: tuple[str, ...] = ("none", "milspec", "tustin")
"""``weather.turbulence`` values (JSBSim's turbulence models)."""

RESERVED_SYSIDS: tuple[int, ...] = (254, 255)
"""System ids taken by the traffic source (254) and the manager (255)."""
AUTOPILOTS: tuple[str, ...] = AUTOPILOT_DIALECTS
"""Autopilot dialects a vehicle may name (``autopilot = ...``; docs/mavlink-profile.md)."""
CONNECTION_SCHEMES: tuple[str, ...] = ("udpin", "udpout", "tcpin", "tcpout", "serial")
"""Schemes of a vehicle's ``connect`` string (checked fully by mavform.link.endpoints)."""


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
    airframe: str = LINEAR_AIRFRAME
    """Airframe of every vehicle without its own: ``linear`` or ``jsbsim:MODEL``."""
    slot_check: str = "refuse"
    """Slots that cannot be held in the leader's steady turn: ``refuse`` (a
    ScenarioError naming the slot), ``warn`` (:attr:`Scenario.warnings`) or ``off``
    (mavform.scenario.feasibility)."""


SLOT_CHECKS: tuple[str, ...] = ("refuse", "warn", "off")
"""Values of ``scenario.slot_check``."""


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
    airframe: str | None = None
    """Its own airframe (None: ``scenario.airframe``)."""
    autopilot: str | None = None
    """Its autopilot dialect (``px4``, ``ardupilot``); None: the run's default (px4), or what
    its HEARTBEAT says when it is reached through ``connect``."""
    connect: str | None = None
    """Where an already running vehicle is reached (``tcpout://127.0.0.1:5760``, ...);
    None: the run starts a simulated vehicle for it."""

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
    airframe: str | None = None
    """Its own airframe (None: ``scenario.airframe``)."""
    autopilot: str | None = None
    """Its autopilot dialect (see :attr:`LeaderConfig.autopilot`)."""
    connect: str | None = None
    """Where an already running vehicle is reached (see :attr:`LeaderConfig.connect`)."""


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


PAPER_LAW = "paper"
"""``[law] class`` of the paper's formation law with avoidance (eq 2-13), the default."""

_LAW_CLASS = re.compile(
    r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*:[A-Za-z_][A-Za-z0-9_]*$"
)


@dataclass(frozen=True)
class LawConfig:
    """The ``[law]`` section: which outer-loop law flies the formation.

    The class is only named here; :func:`mavform.laws.interface.make_controller`
    imports and builds it when a run starts.
    """

    class_path: str = PAPER_LAW
    """``"paper"`` (the paper's law) or ``"module:Class"`` (a user's law, ``[law] class``)."""
    params: tuple[tuple[str, Any], ...] = ()
    """``[law.params]``, in file order: handed to the user's class as a dict."""

    @property
    def is_paper(self) -> bool:
        """Whether this is the paper's law."""
        return self.class_path == PAPER_LAW


@dataclass(frozen=True)
class JsbsimSettings:
    """The ``[jsbsim]`` section: settings of JSBSim airframes (None: the airframe's default).

    The names are those of ``sim_vehicle.dynamics.jsbsim_fleet.JsbsimOptions``
    (docs/inner-loop.md); the linear airframe ignores them.
    """

    home_height_m: float | None = None
    """Height of home above the terrain, m (``down_m = 0`` flies this high; default 100)."""
    substeps: int | None = None
    """JSBSim integration steps per inner step (default 1)."""
    altitude_p_rad_per_m: float | None = None
    """Altitude hold: pitch reference per metre of altitude error."""
    altitude_d_rad_per_mps: float | None = None
    """Altitude hold: pitch reference per m/s of climb."""
    altitude_i_rad_per_m_s: float | None = None
    """Altitude hold: integral gain."""
    max_pitch_ref_rad: float | None = None
    """Altitude hold: limit of the pitch reference, rad."""
    mrac_gamma: float | None = None
    """MRAC adaptation gain on this airframe (default 5; ``inner_loop.adaptation_gain`` is
    the linear airframe's)."""
    mrac_dead_zone: float | None = None
    """MRAC dead zone on |e| on this airframe (default 0.01)."""
    speed_range_mps: tuple[float, float] | None = None
    """Speed commands' range [low, high], m/s (default: the range the model trims in)."""

    def items(self) -> list[tuple[str, object]]:
        """The keys that are set, in field order."""
        return [
            (f.name, getattr(self, f.name))
            for f in dataclasses.fields(self)
            if getattr(self, f.name) is not None
        ]


@dataclass(frozen=True)
class WeatherConfig:
    """The ``[weather]`` section: steady wind and turbulence (JSBSim airframes only).

    Turbulence is seeded from ``scenario.seed`` (each vehicle from its own
    stream), so lockstep reruns are byte-identical. No wind by default.
    """

    wind_north_mps: float = 0.0
    """Steady wind toward north (the air moves north), m/s."""
    wind_east_mps: float = 0.0
    """Steady wind toward east, m/s."""
    wind_down_mps: float = 0.0
    """Steady wind downward, m/s."""
    turbulence: str = "none"
    """``none``, ``milspec`` (Dryden form) or ``tustin``."""
    turbulence_wind_20ft_mps: float = 0.0
    """Wind speed at 20 ft that scales the turbulence, m/s."""
    turbulence_severity: int = 3
    """Probability-of-exceedance index of the MIL spectra, 1 (light) .. 7 (extreme)."""

    @property
    def calm(self) -> bool:
        """Neither wind nor turbulence."""
        return (
            self.wind_north_mps == 0.0
            and self.wind_east_mps == 0.0
            and self.wind_down_mps == 0.0
            and (self.turbulence == "none" or self.turbulence_wind_20ft_mps == 0.0)
        )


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
    jsbsim: JsbsimSettings = field(default_factory=JsbsimSettings)
    """``[jsbsim]``."""
    weather: WeatherConfig = field(default_factory=WeatherConfig)
    """``[weather]``."""
    law: LawConfig = field(default_factory=LawConfig)
    """``[law]``."""
    warnings: tuple[str, ...] = ()
    """What the loader found doubtful but accepted (marginal slots), one line each."""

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

    def airframe_of(self, sysid: int) -> str:
        """The airframe vehicle ``sysid`` flies (its own, else ``scenario.airframe``)."""
        if sysid == self.leader.sysid:
            own = self.leader.airframe
        else:
            own = next((f.airframe for f in self.followers if f.sysid == sysid), None)
            if own is None and all(f.sysid != sysid for f in self.followers):
                raise KeyError(sysid)
        return self.info.airframe if own is None else own

    @property
    def airframes(self) -> tuple[str, ...]:
        """The airframe of every vehicle, in :attr:`sysids` order."""
        return tuple(self.airframe_of(s) for s in self.sysids)

    def with_airframe(self, airframe: str) -> Scenario:
        """A copy where every vehicle flies ``airframe`` (``mavform run --airframe``)."""
        if not AIRFRAME_NAME.fullmatch(airframe):
            raise ScenarioError(f"airframe: expected 'linear' or 'jsbsim:MODEL', got {airframe!r}")
        return dataclasses.replace(
            self,
            info=dataclasses.replace(self.info, airframe=airframe),
            leader=dataclasses.replace(self.leader, airframe=None),
            followers=tuple(dataclasses.replace(f, airframe=None) for f in self.followers),
        )

    def vehicle(self, sysid: int) -> LeaderConfig | FollowerConfig:
        """The leader or follower ``sysid``."""
        if sysid == self.leader.sysid:
            return self.leader
        for f in self.followers:
            if f.sysid == sysid:
                return f
        raise KeyError(sysid)

    def autopilot_of(self, sysid: int) -> str | None:
        """The dialect the scenario names for vehicle ``sysid`` (None: not named)."""
        return self.vehicle(sysid).autopilot

    def connect_of(self, sysid: int) -> str | None:
        """The connection string of vehicle ``sysid`` (None: the run starts it)."""
        return self.vehicle(sysid).connect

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


TomlTable = _Table
"""The strict TOML table reader (typed getters, key paths in errors, no leftovers), for
other strict loaders of the package (the campaign file's)."""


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


def _airframe(t: _Table, default: str | None) -> str | None:
    value = t.string("airframe", default)
    if value is not None and not AIRFRAME_NAME.fullmatch(value):
        raise t.fail("airframe", f"expected 'linear' or 'jsbsim:MODEL', got {value!r}")
    return value  # type: ignore[no-any-return]


def _jsbsim(t: _Table | None) -> JsbsimSettings:
    if t is None:
        return JsbsimSettings()
    speed_range = t._raw("speed_range_mps", None)
    if speed_range is not None:
        ok = (
            isinstance(speed_range, list)
            and len(speed_range) == 2
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in speed_range)
            and all(math.isfinite(v) for v in speed_range)
            and 0.0 < speed_range[0] <= speed_range[1]
        )
        if not ok:
            raise t.fail("speed_range_mps", "expected [low, high] m/s with 0 < low <= high")
        speed_range = (float(speed_range[0]), float(speed_range[1]))
    gain = {"minimum": 0.0}
    cfg = JsbsimSettings(
        home_height_m=t.number("home_height_m", None, exclusive_minimum=0.0),
        substeps=t.integer("substeps", None, minimum=1, maximum=100),
        altitude_p_rad_per_m=t.number("altitude_p_rad_per_m", None, **gain),
        altitude_d_rad_per_mps=t.number("altitude_d_rad_per_mps", None, **gain),
        altitude_i_rad_per_m_s=t.number("altitude_i_rad_per_m_s", None, **gain),
        max_pitch_ref_rad=t.number(
            "max_pitch_ref_rad", None, exclusive_minimum=0.0, maximum=math.pi / 2 - 1e-9
        ),
        mrac_gamma=t.number("mrac_gamma", None, **gain),
        mrac_dead_zone=t.number("mrac_dead_zone", None, **gain),
        speed_range_mps=speed_range,
    )
    t.finish()
    return cfg


def _weather(t: _Table | None) -> WeatherConfig:
    d = WeatherConfig()
    if t is None:
        return d
    turbulence = t.string("turbulence", d.turbulence)
    if turbulence not in TURBULENCE_MODELS:
        raise t.fail("turbulence", f"expected one of {list(TURBULENCE_MODELS)}, got {turbulence!r}")
    cfg = WeatherConfig(
        wind_north_mps=t.number("wind_north_mps", d.wind_north_mps),
        wind_east_mps=t.number("wind_east_mps", d.wind_east_mps),
        wind_down_mps=t.number("wind_down_mps", d.wind_down_mps),
        turbulence=turbulence,
        turbulence_wind_20ft_mps=t.number(
            "turbulence_wind_20ft_mps", d.turbulence_wind_20ft_mps, minimum=0.0
        ),
        turbulence_severity=int(
            t.integer("turbulence_severity", d.turbulence_severity, minimum=1, maximum=7)
        ),
    )
    t.finish()
    return cfg


def _sysid(t: _Table, key: str = "sysid") -> int:
    """A vehicle's MAVLink system id: 1..MAX_VEHICLE_SYSID, as sim-vehicle accepts; the ids
    above are the traffic source's and the ground station's (:data:`RESERVED_SYSIDS`)."""
    value = t.integer(key, minimum=1, maximum=MAX_VEHICLE_SYSID)
    return int(value)


def _autopilot(t: _Table) -> str | None:
    value = t.string("autopilot", None)
    if value is not None and value not in AUTOPILOTS:
        raise t.fail("autopilot", f"unknown autopilot {value!r} (expected one of {AUTOPILOTS})")
    return value  # type: ignore[no-any-return]


def _connect(t: _Table) -> str | None:
    value = t.string("connect", None)
    if value is not None and value.partition("://")[0] not in CONNECTION_SCHEMES:
        raise t.fail(
            "connect", f"{value!r}: expected SCHEME://... with a scheme of {CONNECTION_SCHEMES}"
        )
    return value  # type: ignore[no-any-return]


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
        fault_trim_hold_s=t.number(
            "fault_trim_hold_s", d.fault_trim_hold_s, minimum=0.0, maximum=3600.0
        ),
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


def _law(t: _Table | None) -> LawConfig:
    if t is None:
        return LawConfig()
    class_path = t.string("class", PAPER_LAW)
    if class_path != PAPER_LAW and not _LAW_CLASS.match(class_path):
        raise t.fail(
            "class",
            f'expected "paper" or "module:Class" (a dotted module name), got {class_path!r}',
        )
    params = t.table("params")
    items: tuple[tuple[str, Any], ...] = ()
    if params is not None:
        # The user's class checks its own parameters; here they only have to be a table.
        items = tuple(params.data.items())
        params.used.update(params.data)
        if class_path == PAPER_LAW and items:
            raise t.fail(
                "params", "the paper's law takes its gains from [outer_loop], not [law.params]"
            )
    t.finish()
    return LawConfig(class_path, items)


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
        airframe=str(_airframe(s, LINEAR_AIRFRAME)),
        slot_check=s.string("slot_check", "refuse"),
    )
    if not info.name.strip():
        raise s.fail("name", "must not be empty")
    if info.slot_check not in SLOT_CHECKS:
        raise s.fail(
            "slot_check", f"expected one of {', '.join(SLOT_CHECKS)}, got {info.slot_check!r}"
        )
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
        airframe=_airframe(lt, None),
        autopilot=_autopilot(lt),
        connect=_connect(lt),
    )
    lt.finish()

    seen = {leader.sysid: "leader.sysid"}
    raw_followers: list[
        tuple[_Table, int, int | None, Start, Slot, str | None, str | None, str | None]
    ] = []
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
        airframe = _airframe(ft, None)
        autopilot, connect = _autopilot(ft), _connect(ft)
        ft.finish()
        raw_followers.append((ft, sysid, lead, start, slot, airframe, autopilot, connect))

    followers: list[FollowerConfig] = []
    for ft, sysid, lead, start, slot, airframe, autopilot, connect in raw_followers:
        leader_id = leader.sysid if lead is None else int(lead)
        if leader_id == sysid:
            raise ft.fail("leader", "a follower cannot follow itself")
        if leader_id not in seen:
            raise ft.fail("leader", f"no vehicle with sysid {leader_id}")
        followers.append(
            FollowerConfig(sysid, leader_id, start, slot, airframe, autopilot, connect)
        )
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
        jsbsim=_jsbsim(root.table("jsbsim")),
        weather=_weather(root.table("weather")),
        law=_law(root.table("law")),
    )
    root.finish()
    keys = {f.sysid: t.key("slot") for f, (t, *_r) in zip(followers, raw_followers, strict=True)}
    return _check_slots(scenario, keys)


def _check_slots(scenario: Scenario, keys: dict[int, str]) -> Scenario:
    """Refuse or warn about slots the leader's steady turn makes infeasible (feasibility)."""
    mode = scenario.info.slot_check
    if mode == "off" or not scenario.followers:
        return scenario
    leader = scenario.leader
    needs = feasibility.slot_needs(
        leader.sysid,
        leader.speed_mps,
        leader.turn_rate_rps,
        [(f.sysid, f.leader, f.slot.forward_m, f.slot.lateral_m) for f in scenario.followers],
    )
    band = scenario.outer_loop.speed_limits_mps(leader.speed_mps)
    verdicts = feasibility.judge(needs, band, scenario.outer_loop.bank_limit_deg)
    bad = [v for v in verdicts if not v.feasible]
    if bad and mode == "refuse":
        first = bad[0]
        more = f" (and {len(bad) - 1} more slot(s))" if len(bad) > 1 else ""
        fastest = feasibility.fastest_feasible_turn_dps(
            leader.sysid,
            leader.speed_mps,
            [(f.sysid, f.leader, f.slot.forward_m, f.slot.lateral_m) for f in scenario.followers],
            band,
            scenario.outer_loop.bank_limit_deg,
            sign=1.0 if leader.turn_rate_dps >= 0.0 else -1.0,
        )
        raise ScenarioError(
            f"{keys[first.need.sysid]}: {first.problem}{more}; every slot holds up to a "
            f"{fastest:.3f} deg/s leader turn (leader.turn_rate_dps), or set "
            f'scenario.slot_check = "warn"'
        )
    lines = feasibility.describe([v for v in verdicts if v.problem], keys)
    if not lines:
        return scenario
    return dataclasses.replace(scenario, warnings=tuple(lines))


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


def read_scenario_text(name_or_path: str | Path) -> tuple[str, str]:
    """The TOML text of a scenario file or bundled scenario, and its source for errors.

    The source is the path, or ``bundled:<name>``.
    """
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        try:
            return path.read_text(encoding="utf-8"), str(path)
        except OSError as exc:
            raise ScenarioError(f"{path}: cannot read: {exc.strerror or exc}") from exc
        except UnicodeDecodeError as exc:
            raise ScenarioError(f"{path}: not UTF-8 text") from exc
    name = str(name_or_path)
    bundled = list_bundled()
    if name not in bundled:
        raise ScenarioError(
            f"{name}: no such scenario file or bundled scenario (bundled: {', '.join(bundled)})"
        )
    bundled_file = resources.files("mavform.scenario").joinpath("bundled", f"{name}.toml")
    return bundled_file.read_text("utf-8"), f"bundled:{name}"


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a scenario file, or a bundled scenario by name (``"paper-s1"``)."""
    text, source = read_scenario_text(name_or_path)
    return parse_scenario(text, source)
