"""Unit tests of operator commands: validation, HMAC authentication, replay protection."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from mavform.supervision.commands import (
    CommandAuthenticator,
    CommandError,
    CommandKind,
    CommandRefused,
    CommandResult,
    compute_mac,
    encode_command,
    make_command,
    peek_command_id,
    read_key_file,
)

KEY = bytes(range(32))
NOW = 1_700_000_000.0


def _slot(**over: object):
    fields = dict(sysid=3, forward_m=-60.0, lateral_m=80.0)
    fields.update(over)
    return make_command("set_slot", "fleet-a", NOW, **fields)


def test_authenticated_command_is_accepted_with_its_fields() -> None:
    auth = CommandAuthenticator("fleet-a", KEY)
    cmd = auth.check(encode_command(_slot(), KEY), NOW + 1.0)
    assert cmd.kind is CommandKind.SET_SLOT and cmd.authenticated
    assert (cmd.sysid, cmd.forward_m, cmd.lateral_m) == (3, -60.0, 80.0)


def test_unauthenticated_command_refused_when_key_configured() -> None:
    auth = CommandAuthenticator("fleet-a", KEY)
    with pytest.raises(CommandRefused, match="unauthenticated"):
        auth.check(encode_command(_slot(), None), NOW)


def test_wrong_key_refused() -> None:
    auth = CommandAuthenticator("fleet-a", KEY)
    with pytest.raises(CommandRefused, match="wrong MAC"):
        auth.check(encode_command(_slot(), bytes(32)), NOW)


def test_tampered_body_refused() -> None:
    auth = CommandAuthenticator("fleet-a", KEY)
    wire = json.loads(encode_command(_slot(), KEY))
    wire["command"]["lateral_m"] = 5.0
    with pytest.raises(CommandRefused, match="wrong MAC"):
        auth.check(json.dumps(wire).encode(), NOW)


def test_mac_independent_of_key_order_and_spacing() -> None:
    wire = json.loads(encode_command(_slot(), KEY))
    reordered = {"auth": wire["auth"], "command": dict(reversed(list(wire["command"].items())))}
    reordered["schema"] = wire["schema"]
    cmd = CommandAuthenticator("fleet-a", KEY).check(json.dumps(reordered, indent=2).encode(), NOW)
    assert cmd.authenticated


def test_replay_refused_and_stale_or_future_refused() -> None:
    auth = CommandAuthenticator("fleet-a", KEY, max_age_s=30.0)
    data = encode_command(_slot(), KEY)
    auth.check(data, NOW)
    with pytest.raises(CommandRefused, match="replayed"):
        auth.check(data, NOW + 1.0)
    with pytest.raises(CommandRefused, match="outside"):
        auth.check(encode_command(_slot(), KEY), NOW + 31.0)
    with pytest.raises(CommandRefused, match="outside"):
        auth.check(encode_command(_slot(), KEY), NOW - 31.0)


def test_replay_memory_is_bounded_by_window() -> None:
    auth = CommandAuthenticator("fleet-a", None, max_age_s=10.0)
    for i in range(50):
        auth.check(encode_command(make_command("hold", "fleet-a", NOW + i), None), NOW + i)
    assert len(auth._seen) <= 11


def test_other_fleet_refused() -> None:
    auth = CommandAuthenticator("fleet-b", KEY)
    with pytest.raises(CommandRefused, match="fleet"):
        auth.check(encode_command(_slot(), KEY), NOW)


def test_without_key_unsigned_accepted_but_not_marked_authenticated() -> None:
    cmd = CommandAuthenticator("fleet-a", None).check(encode_command(_slot(), None), NOW)
    assert not cmd.authenticated


@pytest.mark.parametrize(
    "kind, fields",
    [
        ("set_slot", {"sysid": 3, "forward_m": 1.0}),
        ("set_slot", {"sysid": 0, "forward_m": 1.0, "lateral_m": 2.0}),
        ("set_slot", {"sysid": 3, "forward_m": float("nan"), "lateral_m": 2.0}),
        ("set_slot", {"sysid": True, "forward_m": 1.0, "lateral_m": 2.0}),
        ("inject_fault", {"sysid": 3, "actuator": "flaps"}),
        ("inject_fault", {"sysid": 3, "actuator": "aileron", "stuck_deg": 400.0}),
        ("hold", {"actuator": "aileron"}),
        ("hold", {"bogus": 1}),
        ("launch_missiles", {}),
    ],
)
def test_invalid_commands_raise_command_error(kind: str, fields: dict) -> None:
    with pytest.raises(CommandError):
        make_command(kind, "fleet-a", NOW, **fields)


@pytest.mark.parametrize(
    "data",
    [b"", b"\xff", b"[]", b'{"schema":"x"}', b'{"schema":"mavform.command/1","command":3}'],
)
def test_malformed_wire_raises_command_error(data: bytes) -> None:
    with pytest.raises(CommandError):
        CommandAuthenticator("fleet-a", KEY).check(data, NOW)


def test_fault_commands_validate() -> None:
    cmd = make_command("inject_fault", "f", NOW, sysid=2, actuator="aileron", stuck_deg=20.0)
    assert cmd.actuator == "aileron" and cmd.stuck_deg == 20.0
    assert make_command("clear_fault", "f", NOW, sysid=2, actuator="rudder").stuck_deg is None


def test_peek_and_result_round_trip() -> None:
    cmd = _slot()
    assert peek_command_id(encode_command(cmd, None)) == cmd.command_id
    assert peek_command_id(b"garbage") is None
    r = CommandResult(cmd.command_id, "done", "moved")
    assert CommandResult.from_dict(r.to_dict()) == r and r.ok
    with pytest.raises(CommandError):
        CommandResult.from_dict({"schema": "mavform.command_result/1", "status": "maybe"})


def test_mac_changes_with_key() -> None:
    body = _slot().body()
    assert compute_mac(KEY, body) != compute_mac(bytes(32), body)


def test_short_key_rejected() -> None:
    with pytest.raises(ValueError):
        CommandAuthenticator("f", b"short")


def test_read_key_file(tmp_path: Path) -> None:
    p = tmp_path / "key"
    p.write_text(KEY.hex() + "\n")
    os.chmod(p, 0o600)
    assert read_key_file(p) == KEY
    os.chmod(p, 0o644)
    with pytest.raises(CommandError, match="owner only"):
        read_key_file(p)
    os.chmod(p, 0o600)
    p.write_text("zz" * 32)
    with pytest.raises(CommandError):
        read_key_file(p)
    with pytest.raises(CommandError):
        read_key_file(tmp_path / "missing")
