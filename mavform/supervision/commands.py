"""Operator commands and their per-command authentication (pure).

A command travels as one JSON object (schema ``mavform.command/1``)::

    {"schema": "mavform.command/1",
     "command": {"kind": "set_slot", "fleet": "paper-s1", "command_id": "<32 hex>",
                 "issued_unix_s": 1718000000.25, "sysid": 3,
                 "forward_m": -60.0, "lateral_m": 80.0, ...},
     "auth": {"alg": "HMAC-SHA256", "mac": "<64 hex>"}}

The MAC is HMAC-SHA256 with the manager's 32-byte key over the *canonical*
JSON of ``command`` (sorted keys, no spaces, UTF-8), so it survives any
number of zenoh routers and bridges untouched. ``fleet`` inside the signed
body stops a command for one fleet from being replayed on another;
``issued_unix_s`` (within ``max_age_s`` of the receiver's clock) and the
random ``command_id`` (remembered for that window) stop replays.

Zenoh's own user/password authentication authenticates *sessions* hop by
hop: behind a router every command would look like the router's. A MAC per
command names the key holder end to end, costs ~5 us, and needs no TLS
setup; zenoh's TLS/usrpwd can still be layered on through ``--zenoh-config``.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import json
import math
import os
import secrets
import stat
from collections import OrderedDict
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from mavlayer.errors import MavformError
from mavlayer.profile import ACTUATOR_NAMES

SCHEMA_COMMAND = "mavform.command/1"
"""Schema name of a command on ``mavform/<fleet>/command``."""
SCHEMA_COMMAND_RESULT = "mavform.command_result/1"
"""Schema name of the answer to a command."""
MAC_ALG = "HMAC-SHA256"
"""The only MAC algorithm accepted."""


class CommandError(MavformError, ValueError):
    """A command that is malformed (bad JSON, missing or wrong-typed field)."""


class CommandRefused(MavformError):  # noqa: N818 - a refusal is an outcome, not a bug
    """A well-formed command refused by authentication or replay protection."""

    def __init__(self, reason: str, command_id: str | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        """Why it was refused (one line)."""
        self.command_id = command_id
        """The command's id when it could be read, else None."""


class CommandKind(enum.StrEnum):
    """What an operator can ask of the formation."""

    SET_SLOT = "set_slot"
    """Move a follower to a new slot (d_f, d_l of eq 2) in flight."""
    INJECT_FAULT = "inject_fault"
    """Stick one actuator of a vehicle (eq 5)."""
    CLEAR_FAULT = "clear_fault"
    """Release a stuck actuator."""
    HOLD = "hold"
    """Every vehicle loiters where it is."""
    RESUME = "resume"
    """Back to formation flight after a hold."""


@dataclass(frozen=True)
class OperatorCommand:
    """One operator command, validated (fields unused by its kind are None)."""

    kind: CommandKind
    """What to do."""
    fleet: str
    """Fleet the command is for."""
    command_id: str
    """Random 128-bit nonce, 32 hex characters; identifies the answer."""
    issued_unix_s: float
    """When the operator issued it, Unix seconds (replay window)."""
    sysid: int | None = None
    """Target vehicle (set_slot, inject_fault, clear_fault)."""
    forward_m: float | None = None
    """New along-track slot offset d_f, metres (set_slot)."""
    lateral_m: float | None = None
    """New cross-track slot offset d_l, metres (set_slot)."""
    actuator: str | None = None
    """Actuator name from :data:`ACTUATOR_NAMES` (inject_fault, clear_fault)."""
    stuck_deg: float | None = None
    """Stuck deflection, degrees; None = where the surface is (inject_fault)."""
    operator: str = ""
    """Free-text name of who sent it (logged, not trusted)."""
    authenticated: bool = False
    """True when a valid MAC was checked against the configured key."""

    def body(self) -> dict[str, Any]:
        """The signed part: every field except ``authenticated``."""
        d = asdict(self)
        d.pop("authenticated")
        d["kind"] = self.kind.value
        return d


@dataclass(frozen=True)
class CommandResult:
    """The answer to one command."""

    command_id: str
    """Id of the command answered."""
    status: str
    """``done`` (carried out), ``refused`` (auth/replay/invalid) or ``failed``."""
    detail: str = ""
    """One-line explanation."""

    @property
    def ok(self) -> bool:
        """True when the command was carried out."""
        return self.status == "done"

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of the reply."""
        return {"schema": SCHEMA_COMMAND_RESULT, **asdict(self)}

    @classmethod
    def from_dict(cls, obj: Any) -> CommandResult:
        """Parse a reply object; raise :class:`CommandError` when malformed."""
        if not isinstance(obj, dict) or obj.get("schema") != SCHEMA_COMMAND_RESULT:
            raise CommandError("not a command result")
        cid, status, detail = obj.get("command_id"), obj.get("status"), obj.get("detail", "")
        if not isinstance(cid, str) or status not in ("done", "refused", "failed"):
            raise CommandError("command result has a bad command_id or status")
        return cls(cid, status, str(detail))


def canonical_json(obj: dict[str, Any]) -> bytes:
    """The byte string a MAC is computed over: sorted keys, no whitespace."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def compute_mac(key: bytes, body: dict[str, Any]) -> str:
    """Hex HMAC-SHA256 of ``body``'s canonical JSON."""
    return hmac.new(key, canonical_json(body), hashlib.sha256).hexdigest()


def new_command_id() -> str:
    """A fresh random 128-bit command id (hex)."""
    return secrets.token_hex(16)


def make_command(
    kind: CommandKind | str,
    fleet: str,
    issued_unix_s: float,
    *,
    command_id: str | None = None,
    **fields: Any,
) -> OperatorCommand:
    """Build and validate a command (raises :class:`CommandError`)."""
    body = {
        "kind": kind,
        "fleet": fleet,
        "command_id": command_id or new_command_id(),
        "issued_unix_s": issued_unix_s,
        **fields,
    }
    return _parse_body(body)


def encode_command(command: OperatorCommand, key: bytes | None) -> bytes:
    """Wire bytes of ``command``, with a MAC when ``key`` is given."""
    body = command.body()
    wire: dict[str, Any] = {"schema": SCHEMA_COMMAND, "command": body}
    if key is not None:
        wire["auth"] = {"alg": MAC_ALG, "mac": compute_mac(key, body)}
    return canonical_json(wire)


def _number(body: dict[str, Any], name: str, required: bool) -> float | None:
    value = body.get(name)
    if value is None:
        if required:
            raise CommandError(f"command field {name!r} is required")
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise CommandError(f"command field {name!r} must be a finite number")
    return float(value)


_FIELDS = frozenset(
    {
        "kind",
        "fleet",
        "command_id",
        "issued_unix_s",
        "sysid",
        "forward_m",
        "lateral_m",
        "actuator",
        "stuck_deg",
        "operator",
    }
)


def _parse_body(body: Any) -> OperatorCommand:
    """Validate a command body dict into an :class:`OperatorCommand`."""
    if not isinstance(body, dict):
        raise CommandError("command body must be a JSON object")
    unknown = set(body) - _FIELDS
    if unknown:
        raise CommandError(f"unknown command field(s): {', '.join(sorted(unknown))}")
    raw_kind = body.get("kind")
    try:
        if not isinstance(raw_kind, str):
            raise ValueError(raw_kind)
        kind = CommandKind(raw_kind)
    except ValueError as exc:
        raise CommandError(f"unknown command kind {raw_kind!r}") from exc
    fleet, cid = body.get("fleet"), body.get("command_id")
    if not isinstance(fleet, str) or not fleet:
        raise CommandError("command field 'fleet' must be a non-empty string")
    if not isinstance(cid, str) or len(cid) != 32 or any(c not in "0123456789abcdef" for c in cid):
        raise CommandError("command field 'command_id' must be 32 lower-case hex characters")
    issued = _number(body, "issued_unix_s", True)
    sysid = body.get("sysid")
    needs_sysid = kind in (CommandKind.SET_SLOT, CommandKind.INJECT_FAULT, CommandKind.CLEAR_FAULT)
    bad_sysid = isinstance(sysid, bool) or not isinstance(sysid, int) or not 1 <= sysid <= 255
    if (needs_sysid or sysid is not None) and bad_sysid:
        raise CommandError("command field 'sysid' must be an integer 1..255")
    operator = body.get("operator", "")
    if not isinstance(operator, str) or len(operator) > 64:
        raise CommandError("command field 'operator' must be a string of at most 64 characters")
    forward = _number(body, "forward_m", kind is CommandKind.SET_SLOT)
    lateral = _number(body, "lateral_m", kind is CommandKind.SET_SLOT)
    actuator = body.get("actuator")
    stuck = _number(body, "stuck_deg", False)
    if kind in (CommandKind.INJECT_FAULT, CommandKind.CLEAR_FAULT):
        if actuator not in ACTUATOR_NAMES:
            raise CommandError(
                f"command field 'actuator' must be one of {', '.join(ACTUATOR_NAMES)}"
            )
        if stuck is not None and abs(stuck) > 90.0:
            raise CommandError("command field 'stuck_deg' must be within +-90 degrees")
    elif actuator is not None:
        raise CommandError(f"command field 'actuator' is not used by {kind.value}")
    return OperatorCommand(
        kind=kind,
        fleet=fleet,
        command_id=cid,
        issued_unix_s=float(issued),  # type: ignore[arg-type]
        sysid=sysid,
        forward_m=forward,
        lateral_m=lateral,
        actuator=actuator,
        stuck_deg=stuck,
        operator=operator,
    )


def peek_command_id(data: bytes) -> str | None:
    """Best-effort command id of wire bytes, for answering a refused command."""
    try:
        cid = json.loads(data)["command"]["command_id"]
    except (ValueError, KeyError, TypeError):
        return None
    return cid if isinstance(cid, str) and len(cid) <= 64 else None


class CommandAuthenticator:
    """Checks a command's MAC, fleet, age and nonce (replay protection).

    Holds only the key and the ids seen within the replay window; the
    receiver's time is passed in, so the class is pure and testable.
    """

    def __init__(
        self,
        fleet: str,
        key: bytes | None,
        max_age_s: float = 30.0,
        max_remembered: int = 100_000,
    ) -> None:
        if key is not None and len(key) < 16:
            raise ValueError("command key must be at least 16 bytes")
        if not (max_age_s > 0.0 and math.isfinite(max_age_s)):
            raise ValueError("max_age_s must be positive")
        self._fleet = fleet
        self._key = key
        self._max_age_s = max_age_s
        self._max_remembered = max_remembered
        self._seen: OrderedDict[str, float] = OrderedDict()

    @property
    def requires_auth(self) -> bool:
        """True when a key is configured and every command must carry a valid MAC."""
        return self._key is not None

    def check(self, data: bytes, now_unix_s: float) -> OperatorCommand:
        """Validate wire bytes into a command.

        Raises :class:`CommandError` for malformed input and
        :class:`CommandRefused` for a bad or missing MAC, another fleet, a
        stale or future timestamp, or a replayed id.
        """
        try:
            wire = json.loads(bytes(data).decode("utf-8"))
        except (UnicodeDecodeError, ValueError) as exc:
            raise CommandError(f"command is not UTF-8 JSON: {exc}") from exc
        if not isinstance(wire, dict) or wire.get("schema") != SCHEMA_COMMAND:
            raise CommandError(f"command schema must be {SCHEMA_COMMAND!r}")
        body = wire.get("command")
        command = _parse_body(body)  # a dict from here on
        assert isinstance(body, dict)
        cid = command.command_id
        authenticated = False
        if self._key is not None:
            auth = wire.get("auth")
            if not isinstance(auth, dict) or not isinstance(auth.get("mac"), str):
                raise CommandRefused("unauthenticated: no MAC and a key is configured", cid)
            if auth.get("alg") != MAC_ALG:
                raise CommandRefused(f"unsupported MAC algorithm {auth.get('alg')!r}", cid)
            expected = compute_mac(self._key, body)
            if not hmac.compare_digest(expected, auth["mac"]):
                raise CommandRefused("wrong MAC", cid)
            authenticated = True
        if command.fleet != self._fleet:
            raise CommandRefused(f"command is for fleet {command.fleet!r}", cid)
        age_s = now_unix_s - command.issued_unix_s
        if abs(age_s) > self._max_age_s:
            raise CommandRefused(f"timestamp {age_s:+.1f} s outside +-{self._max_age_s} s", cid)
        self._forget_older_than(now_unix_s - self._max_age_s)
        if cid in self._seen:
            raise CommandRefused("replayed command id", cid)
        self._seen[cid] = command.issued_unix_s
        while len(self._seen) > self._max_remembered:
            self._seen.popitem(last=False)
        return replace(command, authenticated=authenticated)

    def _forget_older_than(self, cutoff_unix_s: float) -> None:
        # Insertion order is arrival order; ids older than the window would be
        # refused on their timestamp anyway, so they need not be remembered.
        while self._seen:
            cid, issued = next(iter(self._seen.items()))
            if issued >= cutoff_unix_s:
                break
            del self._seen[cid]


def read_key_file(path: str | Path) -> bytes:
    """Read a 32-byte key stored as 64 hex characters on one line.

    The file must be readable by its owner only (as the MAVLink signing key,
    :func:`mavlayer.keyfile.load_key_file`); raises :class:`CommandError` otherwise.
    """
    p = Path(path)
    try:
        mode = p.stat().st_mode
        text = p.read_text(encoding="ascii").strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise CommandError(f"cannot read key file {p}: {exc}") from exc
    if os.name == "posix" and mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise CommandError(f"key file {p} must be readable by its owner only (chmod 600)")
    if len(text) != 64:
        raise CommandError(f"key file {p} must hold 64 hexadecimal characters")
    try:
        return bytes.fromhex(text)
    except ValueError as exc:
        raise CommandError(f"key file {p} must hold 64 hexadecimal characters") from exc
