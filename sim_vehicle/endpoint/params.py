"""The simulated vehicle's MAVLink parameter table: names, defaults, ranges.

Names follow PX4 where PX4 has the same setting (``FW_R_LIM``,
``COM_OF_LOSS_T``, ``NAV_LOITER_RAD``, ...), so that a GCS user recognises
them; the project's own settings use ``FTC_*`` (the MRAC of eq 14-18 and the
eq 5 stuck value) and ``SR_*`` (stream rates). Every value is a float (sent
as ``MAV_PARAM_TYPE_REAL32``); a set is checked against the range, and a NaN
is accepted only where NaN means something (the stuck value: "the surface's
position at injection"). Pure: no sockets, no clock.

In the ArduPlane dialect (``sim-vehicle --autopilot ardupilot``) the table is
:data:`ARDUPILOT_SPECS`: the same settings under ArduPlane's names
(``ROLL_LIMIT_DEG``, ``AIRSPEED_CRUISE``, ``AIRSPEED_MIN``/``MAX``,
``WP_LOITER_RAD``) and its GCS-failsafe parameters (``FS_GCS_ENABL``,
``FS_SHORT_TIMEOUT``, ``FS_LONG_TIMEOUT``, ``FS_SHORT_ACTN``,
``FS_LONG_ACTN``); ArduPlane has no offboard timeout parameter (its forced
attitude lasts a fixed 3 s), so ``COM_OF_LOSS_T`` is not in it. The code
keeps reading the PX4 names: :data:`ARDUPILOT_ALIASES` maps them.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass

from mavlayer.errors import MavformError

MAX_PARAM_NAME_LEN = 16
"""MAVLink ``param_id`` is a 16-byte field."""


class ParamError(MavformError, ValueError):
    """Unknown parameter name or a rejected value; the message says why."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: its name, default, allowed range and meaning."""

    name: str
    """MAVLink ``param_id``, at most 16 characters."""
    default: float
    """Value at start."""
    min_value: float
    """Smallest accepted value (inclusive)."""
    max_value: float
    """Largest accepted value (inclusive)."""
    description: str
    """What it does, with its unit."""
    allow_nan: bool = False
    """Whether NaN is a meaningful value (else rejected)."""
    integer: bool = False
    """Whether only whole numbers are accepted (flags, counts)."""

    def check(self, value: float) -> str | None:
        """The reason ``value`` is refused, or None when it is acceptable."""
        if math.isnan(value):
            return None if self.allow_nan else f"{self.name}: NaN not allowed"
        if math.isinf(value):
            return f"{self.name}: infinite value"
        if not self.min_value <= value <= self.max_value:
            return f"{self.name}: {value:g} outside [{self.min_value:g}, {self.max_value:g}]"
        if self.integer and value != round(value):
            return f"{self.name}: must be a whole number"
        return None


STREAM_PARAMS: dict[str, str] = {
    "SR_ATT_HZ": "ATTITUDE",
    "SR_GPOS_HZ": "GLOBAL_POSITION_INT",
    "SR_LPOS_HZ": "LOCAL_POSITION_NED",
    "SR_HUD_HZ": "VFR_HUD",
    "SR_SYS_HZ": "SYS_STATUS",
    "SR_SERVO_HZ": "SERVO_OUTPUT_RAW",
    "SR_HOME_HZ": "HOME_POSITION",
    "SR_MRAC_HZ": "NAMED_VALUE_FLOAT",
}
"""Stream-rate parameter -> the telemetry message whose default rate it sets."""

DEFAULT_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec(
        "FTC_MRAC_EN", 1.0, 0.0, 1.0, "1 = adaptive MRAC (eq 14-18), 0 = fixed gains", integer=True
    ),
    ParamSpec("FTC_ADAPT_GAIN", 20.0, 0.0, 1000.0, "MRAC adaptation gain Gamma (eq 16-18)"),
    ParamSpec(
        "FTC_STUCK_DEG",
        math.nan,
        -45.0,
        45.0,
        "stuck value of an injected fault, deg (eq 5); NaN = position at injection",
        allow_nan=True,
    ),
    ParamSpec("FW_R_LIM", 60.0, 5.0, 80.0, "bank command limit, deg"),
    ParamSpec("FW_AIRSPD_TRIM", 10.0, 3.0, 60.0, "trim airspeed V_trim, m/s"),
    ParamSpec("FW_AIRSPD_MIN", 5.0, 1.0, 60.0, "lowest commanded airspeed, m/s"),
    ParamSpec("FW_AIRSPD_MAX", 20.0, 2.0, 120.0, "highest commanded airspeed, m/s"),
    ParamSpec("FW_SURF_LIM", 25.0, 5.0, 45.0, "control surface deflection limit, deg"),
    ParamSpec("COM_OF_LOSS_T", 1.0, 0.1, 60.0, "offboard setpoint timeout before LOITER, s"),
    ParamSpec("NAV_LOITER_RAD", 100.0, 10.0, 5000.0, "loiter circle radius, m"),
    ParamSpec("SR_ATT_HZ", 10.0, 0.0, 100.0, "ATTITUDE rate, Hz (0 = off)"),
    ParamSpec("SR_GPOS_HZ", 10.0, 0.0, 100.0, "GLOBAL_POSITION_INT rate, Hz"),
    ParamSpec("SR_LPOS_HZ", 10.0, 0.0, 100.0, "LOCAL_POSITION_NED rate, Hz"),
    ParamSpec("SR_HUD_HZ", 4.0, 0.0, 100.0, "VFR_HUD rate, Hz"),
    ParamSpec("SR_SYS_HZ", 1.0, 0.0, 100.0, "SYS_STATUS rate, Hz"),
    ParamSpec("SR_SERVO_HZ", 4.0, 0.0, 100.0, "SERVO_OUTPUT_RAW rate, Hz"),
    ParamSpec("SR_HOME_HZ", 0.2, 0.0, 100.0, "HOME_POSITION rate, Hz"),
    ParamSpec(
        "SR_MRAC_HZ", 2.0, 0.0, 100.0, "MRAC status rate (NAMED_VALUE_FLOAT MRAC_DEV/ERR), Hz"
    ),
)
"""The vehicle's parameters, in PARAM_VALUE index order."""

ARDUPILOT_ALIASES: dict[str, str] = {
    "FW_R_LIM": "ROLL_LIMIT_DEG",
    "FW_AIRSPD_TRIM": "AIRSPEED_CRUISE",
    "FW_AIRSPD_MIN": "AIRSPEED_MIN",
    "FW_AIRSPD_MAX": "AIRSPEED_MAX",
    "NAV_LOITER_RAD": "WP_LOITER_RAD",
}
"""The code's (PX4) name -> ArduPlane's name of the same setting."""

_FAILSAFE_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("FS_GCS_ENABL", 0.0, 0.0, 2.0, "GCS heartbeat failsafe: 0 off, 1 on", integer=True),
    ParamSpec("FS_SHORT_TIMEOUT", 1.5, 1.0, 100.0, "short failsafe after this long, s"),
    ParamSpec("FS_LONG_TIMEOUT", 5.0, 1.0, 300.0, "long failsafe after this long, s"),
    ParamSpec(
        "FS_SHORT_ACTN",
        0.0,
        0.0,
        4.0,
        "short action: 0 no change in GUIDED (CIRCLE otherwise), 1 CIRCLE, 2 FBWA",
        integer=True,
    ),
    ParamSpec(
        "FS_LONG_ACTN",
        0.0,
        0.0,
        5.0,
        "long action: 0 continue (GUIDED stays), 1 RTL, 2 FBWA glide",
        integer=True,
    ),
)

ARDUPILOT_SPECS: tuple[ParamSpec, ...] = (
    tuple(
        ParamSpec(
            ARDUPILOT_ALIASES.get(spec.name, spec.name),
            spec.default,
            spec.min_value,
            spec.max_value,
            spec.description,
            spec.allow_nan,
            spec.integer,
        )
        for spec in DEFAULT_SPECS
        if spec.name != "COM_OF_LOSS_T"
    )
    + _FAILSAFE_SPECS
)
"""The ArduPlane dialect's parameters: ArduPlane's names, its failsafe settings."""


class ParamTable:
    """Current parameter values, checked on every set.

    ``overrides`` (e.g. from ``--config`` or ``--no-ftc``) are checked like a
    PARAM_SET; cross-parameter rules (``FW_AIRSPD_MIN <= TRIM <= MAX``) are
    checked on every change. ``aliases`` maps the names the code uses to the
    names in ``specs`` (the ArduPlane table, :data:`ARDUPILOT_ALIASES`); every
    method takes either.
    """

    def __init__(
        self,
        specs: tuple[ParamSpec, ...] = DEFAULT_SPECS,
        overrides: Mapping[str, float] | None = None,
        aliases: Mapping[str, str] | None = None,
    ) -> None:
        self._aliases = dict(aliases or {})
        self._code_names = {v: k for k, v in self._aliases.items()}
        names = [spec.name for spec in specs]
        if len(set(names)) != len(names):
            raise ParamError("duplicate parameter names")
        for spec in specs:
            if len(spec.name) > MAX_PARAM_NAME_LEN:
                raise ParamError(f"parameter name longer than 16 characters: {spec.name}")
            reason = spec.check(spec.default)
            if reason is not None:
                raise ParamError(f"bad default: {reason}")
        self._specs = {spec.name: spec for spec in specs}
        self._order = names
        self._values = {spec.name: float(spec.default) for spec in specs}
        # Check each override alone, then the cross-parameter rules on the result,
        # so that the order of overrides does not matter.
        for name, value in (overrides or {}).items():
            reason = self.spec(name).check(_as_float(name, value))
            if reason is not None:
                raise ParamError(reason)
            self._values[self._key(name)] = float(value)
        reason = self._cross_check(self._values, "overrides")
        if reason is not None:
            raise ParamError(reason)

    def __len__(self) -> int:
        return len(self._order)

    def __iter__(self) -> Iterator[str]:
        return iter(self._order)

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and self._key(name) in self._specs

    def _key(self, name: str) -> str:
        return self._aliases.get(name, name)

    def code_name(self, name: str) -> str:
        """The name the code uses for ``name`` (the PX4 name of an ArduPlane alias)."""
        key = self._key(name)
        return self._code_names.get(key, key)

    @property
    def names(self) -> list[str]:
        """Parameter names in index order."""
        return list(self._order)

    def spec(self, name: str) -> ParamSpec:
        """The spec of ``name`` (ParamError if unknown)."""
        try:
            return self._specs[self._key(name)]
        except KeyError:
            raise ParamError(f"unknown parameter {name!r}") from None

    def index(self, name: str) -> int:
        """The PARAM_VALUE ``param_index`` of ``name``."""
        return self._order.index(self.spec(name).name)

    def name_at(self, index: int) -> str:
        """The name at ``param_index`` (ParamError if out of range)."""
        if not 0 <= index < len(self._order):
            raise ParamError(f"parameter index {index} out of range")
        return self._order[index]

    def get(self, name: str) -> float:
        """Current value of ``name`` (read several times per vehicle and step: one lookup)."""
        if name not in self._aliases:
            value = self._values.get(name)
            if value is not None:
                return value
        return self._values[self.spec(name).name]

    def as_dict(self) -> dict[str, float]:
        """A copy of every value, by name."""
        return dict(self._values)

    def check(self, name: str, value: float) -> str | None:
        """The reason setting ``name`` to ``value`` would be refused, else None."""
        if name not in self:
            return f"unknown parameter {name!r}"
        name = self._key(name)
        try:
            value = float(value)
        except (TypeError, ValueError):
            return f"{name}: not a number"
        reason = self._specs[name].check(value)
        if reason is not None:
            return reason
        trial = dict(self._values)
        trial[name] = value
        return self._cross_check(trial, name)

    def _cross_check(self, values: Mapping[str, float], what: str) -> str | None:
        names = [self._key(k) for k in ("FW_AIRSPD_MIN", "FW_AIRSPD_TRIM", "FW_AIRSPD_MAX")]
        lo, trim, hi = (values.get(k) for k in names)
        if lo is not None and trim is not None and hi is not None and not lo <= trim <= hi:
            return f"{what}: need {names[0]} <= {names[1]} <= {names[2]}"
        return None

    def set(self, name: str, value: float) -> float:
        """Set ``name`` to ``value`` and return it; ParamError (table unchanged) if refused."""
        reason = self.check(name, value)
        if reason is not None:
            raise ParamError(reason)
        key = self._key(name)
        self._values[key] = float(value)
        return self._values[key]


def _as_float(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ParamError(f"{name}: not a number: {value!r}")
    return float(value)


def decode_param_id(raw: str | bytes) -> str:
    """A PARAM_* ``param_id`` field as text (NUL padding and bad bytes removed)."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0][:MAX_PARAM_NAME_LEN]
