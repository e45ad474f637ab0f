"""What a fuzz target is, and the registry of every target by name.

A target wraps one parser that faces the network: ``feed`` one datagram,
``check`` its invariants, report its own count of refused input, ``close``.
The registry names the module and class of each target and imports it only
when the target is built, so that a target whose code is gone (a module
renamed, a class removed) is reported by name as *missing*, and the run
fails, instead of the whole tool failing to start or the target being
skipped in silence.

Adding a target: a module with a class that has ``profile``, ``feed``,
``check``, ``rejected`` and ``close``, and one line in :data:`TARGET_FACTORIES`.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable
from typing import Protocol, cast

from tools.fuzz.templates import Profile


class FuzzTarget(Protocol):
    """One parser under fuzz."""

    profile: Profile

    def feed(self, data: bytes) -> bool:
        """Process one datagram; True if any message was used. Exceptions are crashes."""
        ...

    def check(self) -> str | None:
        """An invariant violation, described, or None."""
        ...

    def rejected(self) -> int:
        """The target's own count of refused input so far."""
        ...

    def close(self) -> None:
        """Release sockets and processes."""
        ...


class TargetUnavailableError(Exception):
    """The code of a registered target cannot be imported (a failed run, not a skip)."""


class LazyTarget:
    """A target factory that imports ``module`` only when called."""

    def __init__(self, module: str, cls: str) -> None:
        self.module = module
        self.cls = cls

    def __call__(self) -> FuzzTarget:
        try:
            factory = getattr(importlib.import_module(self.module), self.cls)
        except (ImportError, AttributeError) as exc:
            raise TargetUnavailableError(f"{self.module}.{self.cls}: {exc}") from exc
        return cast(FuzzTarget, factory())


TARGET_FACTORIES: dict[str, Callable[[], FuzzTarget]] = {
    "codec": LazyTarget("tools.fuzz.codec_target", "CodecTarget"),
    "vehicle": LazyTarget("tools.fuzz.vehicle_target", "VehicleTarget"),
    "link": LazyTarget("tools.fuzz.link_target", "LinkTarget"),
    "traffic": LazyTarget("tools.fuzz.traffic_target", "TrafficTarget"),
    "bridge": LazyTarget("tools.fuzz.bridge_target", "BridgeTarget"),
}
"""Every target by name (``--target NAME``; ``all`` runs them in this order)."""


def finite(*values: float) -> bool:
    """True if every value is a finite number."""
    return all(math.isfinite(float(x)) for x in values)
