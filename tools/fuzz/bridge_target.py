"""Fuzz target: the bridge's frame splitter and target reader (mavform/supervision/bridge.py)."""

from __future__ import annotations

from mavform.supervision.bridge import FrameSplitter, TargetReader, frame_source
from tools.fuzz.frames import GCS_COMPID, GCS_SYSID, VEHICLE_SYSID
from tools.fuzz.templates import MANAGER_TEMPLATES, VEHICLE_TEMPLATES, Profile


class BridgeTarget:
    """``FrameSplitter.split``, ``frame_source`` and ``TargetReader.target_system``."""

    def __init__(self) -> None:
        self.profile = Profile(
            VEHICLE_SYSID, GCS_SYSID, GCS_COMPID, VEHICLE_TEMPLATES + MANAGER_TEMPLATES
        )
        self.splitter = FrameSplitter()
        self.reader = TargetReader()
        self._bad = ""

    def feed(self, data: bytes) -> bool:
        """Split a datagram; every frame must be a byte-exact slice of it."""
        frames = self.splitter.split(data)
        pos = 0
        for frame in frames:
            found = data.find(frame, pos)
            if found < 0:
                self._bad = "a split frame is not a byte-exact slice of its datagram"
            pos = max(pos, found + len(frame))
            frame_source(frame)
            target = self.reader.target_system(frame)
            if target is not None and not 0 <= target <= 255:
                self._bad = f"target_system {target} out of range"
        return bool(frames)

    def check(self) -> str | None:
        """The first broken invariant, if any."""
        return self._bad or None

    def rejected(self) -> int:
        """Bytes skipped, frames truncated and targets unreadable."""
        return int(self.splitter.skipped_bytes + self.splitter.truncated + self.reader.rejected)

    def close(self) -> None:
        """Nothing to release."""
