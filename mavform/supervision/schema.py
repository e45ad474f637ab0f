"""Payload schemas of the zenoh bus and their JSON encoding (pure).

Every payload is one JSON object with a ``schema`` field naming its kind and
version (``mavform.state/1``, ``mavform.formation/1``, ``mavform.event/1``) and
the simulation time ``t_s`` it describes. Field names carry SI units (the
paper's symbols where it has them: e_f, e_l of eq 2, v* and omega* of eq 8,
the avoidance increments v_v and omega_v of eq 13). Non-finite floats are not
valid JSON; they are sent as ``null`` so that a NaN from a broken sensor never breaks a subscriber.

The dataclasses below are the payloads' one definition: the manager's
supervisor builds every payload from them (``to_dict`` gives the documented
JSON object, keys in a fixed order), and the bus encodes each message once.
docs/supervision.md.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any

import orjson

from mavlayer.errors import MavformError
from mavlayer.records import fast_init

SCHEMA_STATE = "mavform.state/1"
"""Schema name of ``mavform/<fleet>/vehicle/<sysid>/state``."""
SCHEMA_FORMATION = "mavform.formation/1"
"""Schema name of ``mavform/<fleet>/formation``."""
SCHEMA_EVENT = "mavform.event/1"
"""Schema name of ``mavform/<fleet>/events``."""
SCHEMA_CONFIG = "mavform.config/1"
"""Schema name of the ``mavform/<fleet>/config`` queryable's answer."""
SCHEMA_METRICS = "mavform.metrics/1"
"""Schema name of the ``mavform/<fleet>/metrics`` queryable's answer."""

KNOWN_SCHEMAS = frozenset(
    {SCHEMA_STATE, SCHEMA_FORMATION, SCHEMA_EVENT, SCHEMA_CONFIG, SCHEMA_METRICS}
)

EVENT_KINDS = frozenset(
    {
        "fault_injected",
        "fault_cleared",
        "failsafe",
        "link_lost",
        "link_regained",
        "avoidance_start",
        "avoidance_end",
        "mode_changed",
        "command_accepted",
        "command_refused",
        "hold",
        "resume",
        "slot_changed",
        "info",
    }
)
"""Event kinds the project emits; others matching ``[a-z][a-z0-9_]*`` are allowed."""

_ORJSON_OPTIONS = orjson.OPT_NON_STR_KEYS | orjson.OPT_SERIALIZE_NUMPY

_EVENT_KIND_RE = re.compile(r"^[a-z][a-z0-9_]{0,63}$")
_FLEET_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


class BusSchemaError(MavformError, ValueError):
    """A payload that is not valid JSON or does not follow its schema."""


def check_fleet_name(fleet: str) -> str:
    """Return ``fleet`` if it is usable as one zenoh key chunk, else raise.

    Letters, digits, ``_ . -``; no ``/``, ``*``, ``$`` or ``?`` that would
    change the meaning of a key expression.
    """
    if not isinstance(fleet, str) or not _FLEET_RE.match(fleet):
        raise BusSchemaError(
            f"fleet name {fleet!r} must be 1-64 characters of letters, digits, '_', '.', '-'"
        )
    return fleet


def fleet_from_scenario_name(name: str) -> str:
    """Default fleet name for a scenario: its name with other characters made ``_``."""
    cleaned = re.sub(r"[^A-Za-z0-9_.-]", "_", name).strip("._-") or "fleet"
    return check_fleet_name(cleaned[:64])


def encode_payload(payload: dict[str, Any]) -> bytes:
    """Compact UTF-8 JSON of ``payload``; NaN and infinities become null.

    Encoded by orjson (about 0.6 us for a vehicle's state, against 12 us for
    ``json.dumps``; docs/scale-history.md), which writes non-finite floats as null
    itself; keys keep their order, non-string keys become strings and numpy
    scalars and arrays are written as numbers and lists.
    """
    try:
        return orjson.dumps(payload, option=_ORJSON_OPTIONS)
    except TypeError as exc:  # orjson.JSONEncodeError is a TypeError
        raise BusSchemaError(f"payload is not JSON-serialisable: {exc}") from exc


def decode_payload(data: bytes, expect_schema: str | None = None) -> dict[str, Any]:
    """Parse one bus payload; raise :class:`BusSchemaError` on anything malformed.

    Checks that it is a JSON object with a known ``schema`` (or exactly
    ``expect_schema``) and, for published payloads, a finite ``t_s``.
    """
    try:
        obj = orjson.loads(bytes(data))
    except orjson.JSONDecodeError as exc:  # also invalid UTF-8
        raise BusSchemaError(f"payload is not UTF-8 JSON: {exc}") from exc
    if not isinstance(obj, dict):
        raise BusSchemaError("payload is not a JSON object")
    schema = obj.get("schema")
    if expect_schema is not None and schema != expect_schema:
        raise BusSchemaError(f"expected schema {expect_schema!r}, got {schema!r}")
    if schema not in KNOWN_SCHEMAS:
        raise BusSchemaError(f"unknown schema {schema!r}")
    if schema in (SCHEMA_STATE, SCHEMA_FORMATION, SCHEMA_EVENT):
        t_s = obj.get("t_s")
        if isinstance(t_s, bool) or not isinstance(t_s, int | float) or not math.isfinite(t_s):
            raise BusSchemaError(f"{schema}: t_s must be a finite number, got {t_s!r}")
    if schema == SCHEMA_STATE and not _is_int(obj.get("sysid")):
        raise BusSchemaError(f"{schema}: sysid must be an integer")
    if schema == SCHEMA_FORMATION and not isinstance(obj.get("followers"), list):
        raise BusSchemaError(f"{schema}: followers must be a list")
    if schema == SCHEMA_EVENT:
        kind = obj.get("kind")
        if not isinstance(kind, str) or not _EVENT_KIND_RE.match(kind):
            raise BusSchemaError(f"{schema}: bad event kind {kind!r}")
    return obj


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


@fast_init
@dataclass(frozen=True)
class LinkHealth:
    """Health of the manager's MAVLink link to one vehicle."""

    ok: bool
    """True while telemetry arrives within the link-loss timeout."""
    last_rx_age_s: float | None = None
    """Time since the last message from the vehicle, seconds (None: never heard)."""
    rx_messages: int = 0
    """Messages received from the vehicle so far."""
    rejected: int = 0
    """Malformed or wrongly signed messages counted and dropped."""
    losses: int = 0
    """How many times the link was declared lost."""

    def to_dict(self) -> dict[str, Any]:
        """The JSON object (``link`` of a state payload)."""
        return {
            "ok": self.ok,
            "last_rx_age_s": self.last_rx_age_s,
            "rx_messages": self.rx_messages,
            "rejected": self.rejected,
            "losses": self.losses,
        }


@fast_init
@dataclass(frozen=True)
class MracStatus:
    """Status of the vehicle's onboard adaptive inner loop (eq 14-18)."""

    enabled: bool
    """True when the MRAC is on, False for the fixed-gain baseline."""
    gain_norm: float | None = None
    """Distance of the adaptive gains from nominal (NAMED_VALUE_FLOAT MRAC_DEV), when
    the vehicle reports it."""

    def to_dict(self) -> dict[str, Any]:
        """The JSON object (``mrac`` of a state payload)."""
        return {"enabled": self.enabled, "gain_norm": self.gain_norm}


@fast_init
@dataclass(frozen=True)
class VehicleStateMsg:
    """Decoded telemetry of one vehicle (key ``vehicle/<sysid>/state``).

    The kinematic fields are None (JSON null) until the manager has the
    vehicle's position and attitude.
    """

    sysid: int
    """MAVLink system id."""
    t_s: float
    """Simulation time of the sample, seconds."""
    north_m: float | None
    """Position north of home, metres."""
    east_m: float | None
    """Position east of home, metres."""
    down_m: float | None
    """Position below home, metres."""
    lat_deg: float | None
    """WGS-84 latitude, degrees."""
    lon_deg: float | None
    """WGS-84 longitude, degrees."""
    alt_m: float | None
    """Altitude above mean sea level, metres."""
    speed_mps: float | None
    """Forward speed v, m/s (eq 1)."""
    heading_rad: float | None
    """Heading psi, radians from north toward east (eq 1)."""
    bank_rad: float | None
    """Bank angle phi, radians, positive right wing down."""
    mode: str
    """Flight mode name (MANUAL, OFFBOARD, LOITER) or ``unknown``."""
    armed: bool
    """Whether the vehicle reports itself armed."""
    link: LinkHealth
    """The manager's link to the vehicle."""
    mrac: MracStatus
    """The inner loop's adaptive status."""
    role: str = "follower"
    """``leader`` or ``follower``."""
    faults: tuple[str, ...] = ()
    """Actuators reported stuck (``aileron``, ...); empty when healthy."""
    turn_rate_rps: float | None = None
    """Turn rate omega, rad/s, when known."""

    def to_dict(self) -> dict[str, Any]:
        """The JSON object sent on the bus."""
        return {
            "schema": SCHEMA_STATE,
            "sysid": self.sysid,
            "t_s": self.t_s,
            "north_m": self.north_m,
            "east_m": self.east_m,
            "down_m": self.down_m,
            "lat_deg": self.lat_deg,
            "lon_deg": self.lon_deg,
            "alt_m": self.alt_m,
            "speed_mps": self.speed_mps,
            "heading_rad": self.heading_rad,
            "bank_rad": self.bank_rad,
            "turn_rate_rps": self.turn_rate_rps,
            "mode": self.mode,
            "armed": self.armed,
            "link": self.link.to_dict(),
            "mrac": self.mrac.to_dict(),
            "role": self.role,
            "faults": list(self.faults),
        }


@fast_init
@dataclass(frozen=True)
class FollowerFormation:
    """One follower's formation-keeping state (eq 2, 8, 9-13)."""

    sysid: int
    """Follower's system id."""
    leader: int
    """System id of the vehicle it follows."""
    slot_forward_m: float
    """Desired along-track offset d_f, metres."""
    slot_lateral_m: float
    """Desired cross-track offset d_l, metres."""
    e_f_m: float
    """Along-track error e_f (eq 2), metres."""
    e_l_m: float
    """Cross-track error e_l (eq 2), metres."""
    v_star_mps: float
    """Formation-keeping speed command v* (eq 8), m/s."""
    omega_star_rps: float
    """Formation-keeping turn-rate command omega* (eq 8), rad/s."""
    v_v_mps: float
    """Avoidance speed increment v_v (eq 13; commanded v_i = v* + v_v, eq 9), m/s."""
    omega_v_rps: float
    """Avoidance turn-rate increment omega_v (eq 13; omega_i = omega* + omega_v), rad/s."""
    avoidance_active: bool = False
    """True while the avoidance term is non-zero."""
    avoidance_against: tuple[str, ...] = ()
    """Idents (``uav-<sysid>``, ``traffic-<icao>``) the vehicle is avoiding."""
    status: str = "ok"
    """``ok``; ``no_state`` (its own state missing); ``no_leader`` (its leader's missing)."""
    closest_m: float | None = None
    """Distance to the closest obstacle, metres (None: none in range)."""

    def to_dict(self) -> dict[str, Any]:
        """The JSON object (one entry of a formation payload's ``followers``)."""
        return {
            "sysid": self.sysid,
            "leader": self.leader,
            "status": self.status,
            "slot_forward_m": self.slot_forward_m,
            "slot_lateral_m": self.slot_lateral_m,
            "e_f_m": self.e_f_m,
            "e_l_m": self.e_l_m,
            "v_star_mps": self.v_star_mps,
            "omega_star_rps": self.omega_star_rps,
            "v_v_mps": self.v_v_mps,
            "omega_v_rps": self.omega_v_rps,
            "avoidance_active": self.avoidance_active,
            "avoidance_against": list(self.avoidance_against),
            "closest_m": self.closest_m,
        }


@fast_init
@dataclass(frozen=True)
class VehicleLookahead:
    """What the protected law's look-ahead decides for one UAV (leader included)."""

    sysid: int
    """The UAV's system id."""
    avoiding: bool
    """True while it avoids (the core's force, a held encounter or the filter acts)."""
    against: str | None
    """Ident of the obstacle avoided (``uav-<sysid>``, ``traffic-<icao>``), or None."""
    cpa_m: float | None
    """Predicted closest approach within the horizon at its current velocity, metres
    (None: nothing within the horizon)."""
    t_cpa_s: float | None
    """Time to that closest approach, seconds."""
    filter_active: bool
    """True while the look-ahead filter changes the command."""

    def to_dict(self) -> dict[str, Any]:
        """The JSON object (one entry of a formation payload's ``lookahead``)."""
        return {
            "sysid": self.sysid,
            "avoiding": self.avoiding,
            "against": self.against,
            "cpa_m": self.cpa_m,
            "t_cpa_s": self.t_cpa_s,
            "filter_active": self.filter_active,
        }


@fast_init
@dataclass(frozen=True)
class FormationMsg:
    """All followers at one tick (key ``formation``)."""

    t_s: float
    """Simulation time of the tick, seconds."""
    leader: int
    """System id of the formation's leader."""
    followers: tuple[FollowerFormation, ...]
    """Every follower's state."""
    hold: bool = False
    """True while an operator hold has every vehicle loitering."""
    lookahead: tuple[VehicleLookahead, ...] = ()
    """Protected law: every UAV's look-ahead (key ``lookahead``; absent under the paper's
    law, whose payload is unchanged)."""

    def to_dict(self) -> dict[str, Any]:
        """The JSON object sent on the bus."""
        out: dict[str, Any] = {
            "schema": SCHEMA_FORMATION,
            "t_s": self.t_s,
            "leader": self.leader,
            "hold": self.hold,
            "followers": [f.to_dict() for f in self.followers],
        }
        if self.lookahead:
            out["lookahead"] = [v.to_dict() for v in self.lookahead]
        return out


@dataclass(frozen=True)
class EventMsg:
    """Something that happened (key ``events``)."""

    t_s: float
    """Simulation time when it happened, seconds."""
    kind: str
    """One of :data:`EVENT_KINDS` (or another lower-case word)."""
    sysid: int | None = None
    """Vehicle concerned, if any."""
    detail: str = ""
    """Human-readable one-liner."""
    data: dict[str, Any] = field(default_factory=dict)
    """Kind-specific fields (actuator, against, command_id, reason, ...)."""

    def __post_init__(self) -> None:
        if not _EVENT_KIND_RE.match(self.kind):
            raise BusSchemaError(f"bad event kind {self.kind!r}")

    def to_dict(self) -> dict[str, Any]:
        """The JSON object sent on the bus."""
        return {
            "schema": SCHEMA_EVENT,
            "t_s": self.t_s,
            "kind": self.kind,
            "sysid": self.sysid,
            "detail": self.detail,
            "data": dict(self.data),
        }


def with_schema(payload: dict[str, Any], schema: str) -> dict[str, Any]:
    """``payload`` with its ``schema`` field set (a new dict only if it was missing)."""
    if payload.get("schema") == schema:
        return payload
    return {"schema": schema, **payload}


def normalise(payload: dict[str, Any], schema: str) -> dict[str, Any]:
    """``payload`` in the documented shape of ``schema`` (a copy only if it changes).

    Accepts a compact spelling too (other publishers): ``time_s`` for ``t_s``;
    state ``fault`` (list), ``link_ok`` (bool), ``mrac`` (bool); formation
    ``followers`` keyed by sysid with ``against``; event ``event`` for ``kind``.
    """
    out = payload
    changed = False

    def edit() -> dict[str, Any]:
        nonlocal out, changed
        if not changed:
            out, changed = dict(payload), True
        return out

    if out.get("schema") != schema:
        edit()["schema"] = schema
    if "t_s" not in out and "time_s" in out:
        edit()["t_s"] = out["time_s"]
    if schema == SCHEMA_STATE:
        if "faults" not in out and "fault" in out:
            fault = out["fault"]
            edit()["faults"] = list(fault) if isinstance(fault, list | tuple) else []
        if "link" not in out and "link_ok" in out:
            edit()["link"] = {"ok": bool(out["link_ok"])}
        if isinstance(out.get("mrac"), bool):
            edit()["mrac"] = {"enabled": out["mrac"]}
    elif schema == SCHEMA_FORMATION and isinstance(out.get("followers"), dict):
        followers = []
        for key, f in out["followers"].items():
            f2 = dict(f) if isinstance(f, dict) else {}
            f2.setdefault("sysid", int(key) if str(key).isdigit() else key)
            if "avoidance_against" not in f2 and "against" in f2:
                against = f2["against"]
                f2["avoidance_against"] = (
                    list(against) if isinstance(against, list | tuple) else [against]
                )
            followers.append(f2)
        edit()["followers"] = followers
    elif schema == SCHEMA_EVENT:
        if "kind" not in out and isinstance(out.get("event"), str):
            edit()["kind"] = out["event"]
        if "detail" not in out:
            edit()["detail"] = str(out.get("message", ""))
    return out
