"""Unit tests of mavlayer.keyfile: signing key files and secret redaction."""

from __future__ import annotations

import logging
import os
import pickle
import stat
from pathlib import Path

import pytest

from mavlayer.keyfile import (
    KeyFileError,
    SecretKey,
    generate_key_file,
    load_key_file,
    parse_key_text,
)

HEX = "00112233445566778899aabbccddeeff" * 2


def _write(path: Path, text: str | bytes, mode: int = 0o600) -> Path:
    data = text.encode() if isinstance(text, str) else text
    path.write_bytes(data)
    path.chmod(mode)
    return path


def test_generate_then_load_roundtrip(tmp_path: Path) -> None:
    path = tmp_path / "key.hex"
    key = generate_key_file(path)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert load_key_file(path) == key
    assert len(key.reveal()) == 32
    text = path.read_text()
    assert text.endswith("\n") and len(text.strip()) == 64


def test_generate_refuses_to_overwrite(tmp_path: Path) -> None:
    path = tmp_path / "key.hex"
    first = generate_key_file(path)
    with pytest.raises(KeyFileError, match="exists"):
        generate_key_file(path)
    assert load_key_file(path) == first
    second = generate_key_file(path, overwrite=True)
    assert second != first
    assert load_key_file(path) == second


def test_generate_mode_ignores_umask(tmp_path: Path) -> None:
    old = os.umask(0)
    try:
        path = tmp_path / "k"
        generate_key_file(path)
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o660, 0o644, 0o666, 0o610])
def test_open_permissions_rejected_naming_file(tmp_path: Path, mode: int) -> None:
    path = _write(tmp_path / "open.key", HEX, mode)
    with pytest.raises(KeyFileError) as info:
        load_key_file(path)
    assert str(path) in str(info.value)
    assert "chmod 600" in str(info.value)
    assert HEX not in str(info.value)


@pytest.mark.parametrize("mode", [0o600, 0o400])
def test_owner_only_accepted(tmp_path: Path, mode: int) -> None:
    path = _write(tmp_path / "ok.key", HEX + "\n", mode)
    assert load_key_file(path).reveal() == bytes.fromhex(HEX)


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (HEX[:-2], "64 hexadecimal"),
        (HEX + "00", "64 hexadecimal"),
        ("", "64 hexadecimal"),
        (HEX[:-1] + "g", "hexadecimal"),
        (HEX[:32] + "\n" + HEX[32:], "one line"),
        ("0x" + HEX[2:], "hexadecimal"),
        (b"\xff" * 64, "hexadecimal"),
        ("a" * 10_000, "too large"),
    ],
)
def test_malformed_contents_rejected(tmp_path: Path, content: str | bytes, match: str) -> None:
    path = _write(tmp_path / "bad.key", content)
    with pytest.raises(KeyFileError, match=match) as info:
        load_key_file(path)
    assert str(path) in str(info.value)


def test_whitespace_and_uppercase_accepted() -> None:
    assert parse_key_text("  " + HEX.upper() + "\r\n").reveal() == bytes.fromhex(HEX)


def test_missing_and_directory(tmp_path: Path) -> None:
    with pytest.raises(KeyFileError, match="not found"):
        load_key_file(tmp_path / "nope")
    with pytest.raises(KeyFileError, match="not a regular file"):
        load_key_file(tmp_path)


def test_secret_never_in_text_forms(caplog: pytest.LogCaptureFixture) -> None:
    key = parse_key_text(HEX)
    for text in (repr(key), str(key), f"{key}", repr([key]), repr({"k": key})):
        assert HEX not in text.lower()
        assert "redacted" in text
    logging.getLogger("test").warning("using key %s / %r", key, key)
    assert HEX not in caplog.text.lower()
    with pytest.raises(TypeError):
        pickle.dumps(key)


def test_fingerprint_stable_and_distinct() -> None:
    a = parse_key_text(HEX)
    b = parse_key_text("f" * 64)
    assert a.fingerprint == parse_key_text(HEX).fingerprint
    assert a.fingerprint != b.fingerprint
    assert a.fingerprint not in HEX


def test_redact_any_case() -> None:
    key = parse_key_text(HEX)
    mixed = HEX[:10].upper() + HEX[10:]
    text = f"key={HEX} again={HEX.upper()} mixed={mixed}"
    red = key.redact(text)
    assert HEX not in red.lower()
    assert red.count("<redacted>") == 3


def test_secret_key_rejects_wrong_length() -> None:
    with pytest.raises(KeyFileError):
        SecretKey(b"short")
