"""MAVLink 2 signing key files: load, generate, and keep the secret out of logs.

docs/mavlink-profile.md (signing): a key file holds the 32-byte signing secret as
64 hexadecimal characters on one line and must be readable by its owner
only, as ssh insists for private keys. :func:`load_key_file` enforces both
and raises :class:`KeyFileError` naming the file; :class:`SecretKey` carries
the bytes with a redacted ``repr``/``str`` so that logging a config object,
an exception or a traceback's locals never shows the key.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import re
import secrets
import stat
from pathlib import Path
from typing import NoReturn

from mavlayer.errors import MavformError

KEY_LEN_BYTES = 32
KEY_LEN_HEX = 2 * KEY_LEN_BYTES
_HEX_DIGITS = frozenset("0123456789abcdefABCDEF")
_MAX_FILE_BYTES = 4096
REDACTED = "<redacted>"


class KeyFileError(MavformError, ValueError):
    """A key file is missing, unreadable, too open, or does not hold a 32-byte hex key."""


class SecretKey:
    """A 32-byte MAVLink signing secret whose text forms never reveal it.

    ``reveal()`` gives the bytes to the codec (``MAVLink.signing.secret_key``);
    ``fingerprint`` is a short non-secret digest to say in logs *which* key is in use.
    """

    __slots__ = ("_key",)

    def __init__(self, key: bytes) -> None:
        if not isinstance(key, bytes | bytearray) or len(key) != KEY_LEN_BYTES:
            raise KeyFileError(f"a signing key must be {KEY_LEN_BYTES} bytes")
        self._key = bytes(key)

    def reveal(self) -> bytes:
        """The secret bytes, for the signing codec only."""
        return self._key

    @property
    def fingerprint(self) -> str:
        """First 8 hex digits of SHA-256("mavform-key" + key): safe to log."""
        return hashlib.sha256(b"mavform-key" + self._key).hexdigest()[:8]

    def __repr__(self) -> str:
        return f"SecretKey({REDACTED}, fingerprint={self.fingerprint})"

    __str__ = __repr__

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SecretKey):
            return NotImplemented
        return hmac.compare_digest(self._key, other._key)

    def __hash__(self) -> int:
        return hash(self.fingerprint)

    def __reduce__(self) -> NoReturn:
        # Never pickle the secret (multiprocessing, caches): pass the file path instead.
        raise TypeError("SecretKey is not picklable; pass the key file path instead")

    def redact(self, text: str) -> str:
        """``text`` with any hex spelling of this key replaced by ``<redacted>``."""
        return re.sub(self._key.hex(), REDACTED, text, flags=re.IGNORECASE)


def parse_key_text(text: str, source: str = "key") -> SecretKey:
    """Parse one line of 64 hexadecimal characters (surrounding whitespace allowed)."""
    stripped = text.strip()
    if "\n" in stripped or "\r" in stripped:
        raise KeyFileError(f"{source}: must hold exactly one line")
    if len(stripped) != KEY_LEN_HEX:
        raise KeyFileError(
            f"{source}: must hold {KEY_LEN_HEX} hexadecimal characters "
            f"({KEY_LEN_BYTES} bytes), found {len(stripped)} characters"
        )
    if not set(stripped) <= _HEX_DIGITS:
        raise KeyFileError(f"{source}: must hold only hexadecimal characters 0-9 a-f")
    return SecretKey(bytes.fromhex(stripped))


def check_permissions(path: Path) -> None:
    """Raise :class:`KeyFileError` if ``path`` is not a regular file readable by its owner only."""
    try:
        st = path.stat()
    except FileNotFoundError:
        raise KeyFileError(f"{path}: signing key file not found") from None
    except OSError as exc:
        raise KeyFileError(f"{path}: cannot stat signing key file: {exc.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise KeyFileError(f"{path}: signing key file is not a regular file")
    if os.name == "posix" and st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        mode = stat.S_IMODE(st.st_mode)
        raise KeyFileError(
            f"{path}: signing key file permissions {mode:04o} are too open "
            f"(group/other may access it); run: chmod 600 {path}"
        )


def load_key_file(path: str | os.PathLike[str]) -> SecretKey:
    """Load a signing key file after checking its permissions and format."""
    p = Path(path)
    check_permissions(p)
    try:
        with p.open("rb") as fh:
            raw = fh.read(_MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise KeyFileError(f"{p}: cannot read signing key file: {exc.strerror}") from None
    if len(raw) > _MAX_FILE_BYTES:
        raise KeyFileError(f"{p}: too large for a signing key file")
    try:
        text = raw.decode("ascii")
    except UnicodeDecodeError:
        raise KeyFileError(f"{p}: must hold only hexadecimal characters 0-9 a-f") from None
    return parse_key_text(text, source=str(p))


def generate_key_file(path: str | os.PathLike[str], *, overwrite: bool = False) -> SecretKey:
    """Write a fresh random key to ``path`` with mode 0600 and return it.

    Refuses to replace an existing file unless ``overwrite``; the file is
    created with 0600 from the start (no window where it is world-readable).
    """
    p = Path(path)
    key = SecretKey(secrets.token_bytes(KEY_LEN_BYTES))
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
    try:
        fd = os.open(p, flags, 0o600)
    except FileExistsError:
        raise KeyFileError(f"{p}: exists already; refusing to overwrite a key file") from None
    except OSError as exc:
        raise KeyFileError(f"{p}: cannot create signing key file: {exc.strerror}") from None
    try:
        os.fchmod(fd, 0o600)  # umask or an existing file's mode must not widen it
        os.write(fd, (key.reveal().hex() + "\n").encode("ascii"))
    finally:
        os.close(fd)
    return key
