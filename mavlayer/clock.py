"""The one clock of the project: real time and lockstep behind one interface.

Nothing else in the code base reads the wall clock. Simulation time (the
vehicles' ``time_boot_ms``, the manager's tick times, every timestamp that
lands in a log) comes from a :class:`Clock`; wall time is read only here, for
timeouts on sockets and for measuring how fast a run went, and reaches the
rest of the code as a :class:`HostClock` passed in (:data:`SYSTEM_CLOCK` by
default).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol


def wall_s() -> float:
    """Monotonic wall time in seconds, for timeouts and speed measurement only."""
    return time.monotonic()


def wall_sleep_s(duration_s: float) -> None:
    """Sleep on the wall clock (real-time pacing and bounded retry loops only)."""
    if duration_s > 0.0:
        time.sleep(duration_s)


def unix_time_s() -> float:
    """Seconds since the Unix epoch (tlog timestamps, SYSTEM_TIME, run names)."""
    return time.time()


class Clock(Protocol):
    """Simulation time in seconds since the participant started."""

    def now_s(self) -> float:
        """Current simulation time in seconds."""
        ...


class MonotonicClock(Protocol):
    """Wall time for timeouts and rate limits only: seconds from an arbitrary origin.

    Passed in to whatever waits on the wall clock (run loops, idle timeouts,
    log rate limits), so that only this module reads it and tests can drive
    time by hand.
    """

    def monotonic_s(self) -> float:
        """Seconds from an arbitrary origin, never decreasing."""
        ...


class HostClock(MonotonicClock, Protocol):
    """The host's real clocks: monotonic wall time, Unix time and sleeping.

    Handed to whatever waits on, measures or stamps real time (deadlines,
    speed figures, run names, command and signing timestamps) so that only
    this module reads the wall clock and a test can pass a fake that never
    sleeps.
    """

    def unix_s(self) -> float:
        """Seconds since the Unix epoch (tlog stamps, command timestamps, signing)."""
        ...

    def sleep_s(self, duration_s: float) -> None:
        """Block for ``duration_s`` of wall time (no-op when not positive)."""
        ...


class SystemClock:
    """The process's clocks as a :class:`HostClock` (and so a :class:`MonotonicClock`)."""

    def monotonic_s(self) -> float:
        """:func:`wall_s`."""
        return wall_s()

    def unix_s(self) -> float:
        """:func:`unix_time_s`."""
        return unix_time_s()

    def sleep_s(self, duration_s: float) -> None:
        """:func:`wall_sleep_s`."""
        wall_sleep_s(duration_s)


SYSTEM_CLOCK: HostClock = SystemClock()
"""The host's clocks; the default of every constructor that takes a clock."""


class WallClock:
    """Simulation time that follows the wall clock (``--realtime``); also a MonotonicClock."""

    def __init__(self, monotonic: Callable[[], float] = wall_s) -> None:
        self._monotonic = monotonic
        self._start_s = monotonic()

    def now_s(self) -> float:
        """Seconds since this clock was created."""
        return self._monotonic() - self._start_s

    def monotonic_s(self) -> float:
        """The underlying monotonic time, seconds (for timeouts beside the pacing)."""
        return self._monotonic()

    def sleep_until(self, t_s: float) -> None:
        """Block until simulation time ``t_s`` (no-op if already past)."""
        wall_sleep_s(t_s - self.now_s())


class LockstepClock:
    """Simulation time that moves only when told to (``--lockstep``).

    The clock master advances it after every participant has finished its
    step; it never moves on its own, so a rerun sees the same times exactly.
    Times are kept as integer milliseconds to make them exact and portable
    over MAVLink's ``time_boot_ms``.
    """

    def __init__(self, start_ms: int = 0) -> None:
        self._now_ms = int(start_ms)

    @property
    def now_ms(self) -> int:
        """Current simulation time in whole milliseconds."""
        return self._now_ms

    def now_s(self) -> float:
        """Current simulation time in seconds."""
        return self._now_ms / 1000.0

    def advance_to_ms(self, t_ms: int) -> None:
        """Move to ``t_ms``; time never goes backwards."""
        if t_ms > self._now_ms:
            self._now_ms = int(t_ms)


LOCKSTEP_MAX_JUMP_MS = 10_000
"""The furthest a lockstep step request may move a participant's clock at once.

A manager never asks for more than one tick (tens of milliseconds); a request
further ahead is a forged or corrupted SYSTEM_TIME and would make the
participant compute hours of physics for one datagram.
"""


def lockstep_target_ok(now_ms: int, target_ms: int) -> bool:
    """Whether a lockstep step request from ``now_ms`` to ``target_ms`` is acceptable."""
    return target_ms - now_ms <= LOCKSTEP_MAX_JUMP_MS
