"""Fuzz target: ``MavlinkCodec.decode`` (mavlayer/codec.py), with and without signing."""

from __future__ import annotations

from mavlayer.codec import MavlinkCodec
from tools.fuzz.frames import FUZZ_KEY, GCS_COMPID, GCS_SYSID, VEHICLE_SYSID
from tools.fuzz.templates import MANAGER_TEMPLATES, VEHICLE_TEMPLATES, Profile


class CodecTarget:
    """``MavlinkCodec.decode`` with signing on (accept only FUZZ_KEY) and off, alternately."""

    def __init__(self) -> None:
        self.profile = Profile(
            VEHICLE_SYSID, GCS_SYSID, GCS_COMPID, VEHICLE_TEMPLATES + MANAGER_TEMPLATES
        )
        self.plain = MavlinkCodec(VEHICLE_SYSID, 1)
        self.signed = MavlinkCodec(VEHICLE_SYSID, 1, timestamp_fn=lambda: 0)
        self.signed.setup_signing(FUZZ_KEY, allow_unsigned_callback=lambda msgid: msgid == 0)
        self._n = 0
        self._bad = ""

    def feed(self, data: bytes) -> bool:
        """Decode with one codec or the other; every datagram must be counted."""
        self._n += 1
        codec = self.signed if self._n % 2 else self.plain
        before = codec.stats.datagrams
        msgs = codec.decode(data)
        if codec.stats.datagrams != before + 1:
            self._bad = "datagram not counted"
        for msg in msgs:
            if msg.get_type().startswith(("BAD_DATA", "UNKNOWN_")):
                self._bad = f"decode returned {msg.get_type()}"
            if codec is self.signed and msg.get_msgId() != 0 and not msg.get_signed():
                self._bad = f"unsigned {msg.get_type()} passed a signing codec"
        return bool(msgs)

    def check(self) -> str | None:
        """The first broken invariant, if any."""
        return self._bad or None

    def rejected(self) -> int:
        """Datagrams or frames both codecs refused."""
        return int(self.plain.stats.rejected + self.signed.stats.rejected)

    def close(self) -> None:
        """Nothing to release."""
