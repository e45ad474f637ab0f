"""Spin, then block: how a lockstep participant waits for its peer's next datagram.

In the exact lockstep loop the manager and a vehicle host take turns: each
waits in ``poll`` while the other works, and each turn costs a wake-up. On
this project's 2-core machine a wake-up from a blocking ``poll`` is tens of
microseconds, and a core left idle for it is slower to pick the work back up;
on paper-s1 (0.97 ms a tick) that was about a tenth of the tick
(docs/lockstep.md, "Waiting: spin, then block"). Polling with a zero timeout
for a short while before blocking (spinning) catches the datagram within a
few microseconds of its arrival, at the price of the core it spins on.

That price is only worth paying on a core nobody else wants: a spinner
holds the core its peer or another program needs, and with one busy program
beside it paper-s1 took twice as long (4.6 -> 9.4-9.9 s). So spinning is
guarded twice:

- statically, by whoever starts the run: only when the run's own busy
  processes fit the cores (``mavform run --lockstep-spin auto``; a host
  never spins unless told, ``sim-vehicle --spin-us``);
- dynamically, here (:class:`SpinGuard`): every :data:`LOOK_EVERY` waits,
  :data:`LOOK_AFTER_S` into the wait, it reads how many tasks the machine
  has runnable right then (Linux ``/proc/loadavg``: the waiter and its
  working peer among them); more than the cores, and it blocks from then
  on, until :data:`FREE_LOOKS` looks in a row find a free core again.

Nothing here changes what is read or in which order, only when: a lockstep
run logs the same bytes spinning or not. Every spin is bounded by its
budget, then the wait blocks as before. Wall time comes from the clock
passed in.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

SPIN_BUDGET_S = 0.002
"""How long a wait spins before it blocks, s: above the peer's turn in a small fleet
(paper-s1: 0.3-0.4 ms each way), so the spin usually catches it."""
LOOK_EVERY = 16
"""Waits between two looks at the machine's runnable tasks."""
FREE_LOOKS = 2
"""Looks in a row with a free core before spinning again after a busy one."""
LOOK_AFTER_S = 50e-6
"""A look is taken this far into a wait, s: the peer is working by then (paper-s1's turns
are 0.3-0.4 ms), so it is counted among the runnable tasks."""
LOADAVG = Path("/proc/loadavg")
"""Linux: its fourth field is ``runnable/total`` kernel scheduling entities now."""

Events = list[tuple[int, int]]


class Poller(Protocol):
    """What :class:`SpinWait` waits on (``select.poll()``)."""

    def poll(self, timeout: float | None = ..., /) -> Events:
        """Ready (descriptor, event mask) pairs, after up to ``timeout`` ms."""
        ...


def usable_cores() -> int:
    """Cores this process may run on (its affinity; the machine's count where unknown)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def runnable_tasks(path: Path = LOADAVG) -> int | None:
    """Tasks runnable on the machine now (``/proc/loadavg``), or None where unknown."""
    try:
        fields = path.read_text(encoding="ascii").split()
        return int(fields[3].split("/", 1)[0])
    except (OSError, ValueError, IndexError, UnicodeDecodeError):
        return None


class SpinGuard:
    """Whether a wait may spin: the machine had a core free at the last looks.

    ``cores``: the cores the run may use. ``runnable``: the count of runnable
    tasks now, or None where it cannot be read (then only the static rule of
    whoever asked for spinning stands). A look is due every ``look_every``
    waits and is taken :data:`LOOK_AFTER_S` into the wait, when the peer
    is working (at the wait's very start it may not be runnable yet); a due
    look waits for a wait that lasts that long. A look that finds more
    runnable tasks than cores stops spinning at once; ``free_looks`` free
    looks in a row start it again. It starts free.
    """

    def __init__(
        self,
        cores: int,
        runnable: Callable[[], int | None] = runnable_tasks,
        look_every: int = LOOK_EVERY,
        free_looks: int = FREE_LOOKS,
    ) -> None:
        if cores < 1 or look_every < 1 or free_looks < 1:
            raise ValueError("cores, look_every and free_looks must be >= 1")
        self.cores = cores
        self._runnable = runnable
        self._look_every = look_every
        self._free_looks = free_looks
        self._waits = 0
        self._look_pending = False
        self._free_in_row = free_looks
        self.looks = 0
        """Looks at the machine so far."""
        self.busy_looks = 0
        """Looks that found every core taken (spinning stopped)."""

    @property
    def spinning(self) -> bool:
        """Whether waits spin now (the last looks found a core free)."""
        return self._free_in_row >= self._free_looks

    def start_wait(self) -> bool:
        """A wait begins; whether a look is due in it."""
        if self._waits % self._look_every == 0:
            self._look_pending = True
        self._waits += 1
        return self._look_pending

    def look(self) -> bool:
        """Look at the machine now; whether waits spin from now on."""
        self._look_pending = False
        self.looks += 1
        n = self._runnable()
        if n is not None and n > self.cores:
            self.busy_looks += 1
            self._free_in_row = 0
        else:
            self._free_in_row += 1
        return self.spinning


@dataclass
class SpinCounters:
    """What a :class:`SpinWait` did (metrics.json ``ticks.spin``, a host's log)."""

    waits: int = 0
    """Waits asked for."""
    spun: int = 0
    """Waits that spun (the guard allowed it)."""
    caught: int = 0
    """Spins that saw a datagram before their budget ran out (no blocking)."""

    def as_dict(self) -> dict[str, int]:
        """The counters as a plain dict."""
        return dict(self.__dict__)


class SpinWait:
    """``poll`` with a bounded spin first, when its guard allows (see the module)."""

    def __init__(self, budget_s: float, guard: SpinGuard, now_s: Callable[[], float]) -> None:
        if not budget_s > 0.0:
            raise ValueError(f"spin budget must be > 0 s, got {budget_s}")
        self.budget_s = budget_s
        self.guard = guard
        self._now_s = now_s
        self.counters = SpinCounters()

    def report(self) -> dict[str, int]:
        """The counters and the guard's looks (metrics.json ``ticks.spin``, a host's log)."""
        return {
            **self.counters.as_dict(),
            "looks": self.guard.looks,
            "busy_looks": self.guard.busy_looks,
        }

    def poll(self, poller: Poller, timeout_ms: float) -> Events:
        """Ready descriptors of ``poller`` after up to ``timeout_ms`` ms, as
        ``poller.poll(timeout_ms)``: spinning first for up to the budget while the
        guard allows, then blocking for the rest. A wait with a look due and no
        spin allowed polls for :data:`LOOK_AFTER_S` to take it."""
        counters = self.counters
        counters.waits += 1
        guard = self.guard
        look = guard.start_wait()
        spin = guard.spinning
        if timeout_ms <= 0 or not (spin or look):
            return poller.poll(timeout_ms)
        if spin:
            counters.spun += 1
        now = self._now_s
        start = now()
        look_at = start + LOOK_AFTER_S
        end = start + min(self.budget_s if spin else LOOK_AFTER_S, timeout_ms / 1000.0)
        while True:
            events = poller.poll(0)
            if events:
                if spin:
                    counters.caught += 1
                return events
            t = now()
            if look and t >= look_at:
                look = False
                if not guard.look() or not spin:
                    break  # busy now (or not spinning): block for the rest
            if t >= end:
                break
        return poller.poll(max(0.0, timeout_ms - (t - start) * 1000.0))


def spin_wait(budget_s: float, now_s: Callable[[], float]) -> SpinWait | None:
    """A lockstep side's wait: spinning up to ``budget_s`` on this process's cores, guarded
    by the machine's runnable count; None (block at once) for a budget of 0."""
    return SpinWait(budget_s, SpinGuard(usable_cores()), now_s) if budget_s > 0.0 else None
