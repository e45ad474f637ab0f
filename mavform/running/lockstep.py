"""The lockstep barrier: wait until every stepped participant said "done at T".

The manager is the clock master (docs/lockstep.md): after sending
SYSTEM_TIME(T) it waits, sleeping in the kernel (one ``select`` over every
participant still pending, one ``recv`` per readable socket, no polling),
until each one's "done at T" arrived. The wait is bounded in wall time: a
participant that misses a step is reported once and from then on waited
for only ``lagging_timeout_s``; a participant whose link is declared lost
is not waited for at all until it is back. The wall clock is the one passed
in; nothing here changes what a lockstep run logs unless a participant is
late.
"""

from __future__ import annotations

import select
from collections.abc import Callable, Sequence

from mavform.link.connection import VehicleConnection
from mavlayer.clock import MonotonicClock

MissedStep = Callable[[int, int], None]
"""Told (sysid, t_ms) the first time a participant misses a step in a row."""


class StepBarrier:
    """Waits (bounded, wall time) for the participants' "done at T"."""

    def __init__(
        self,
        step_timeout_s: float,
        lagging_timeout_s: float,
        clock: MonotonicClock,
        on_missed: MissedStep,
    ) -> None:
        self.step_timeout_s = step_timeout_s
        self.lagging_timeout_s = lagging_timeout_s
        self._clock = clock
        self._on_missed = on_missed
        self._lagging: set[int] = set()
        self.missed_steps: dict[int, int] = {}
        """Steps each participant missed so far, by sysid."""

    def wait(
        self, t_ms: int, stepped: Sequence[tuple[int, VehicleConnection]], now_s: float
    ) -> None:
        """Read until every participant of ``stepped`` said "done at ``t_ms``" (bounded)."""
        pending = [conn for _sid, conn in stepped if (conn.session.done_ms or -1) < t_ms]
        for sid, conn in stepped:
            if conn not in pending:
                self._lagging.discard(sid)
        clock = self._clock
        start = clock.monotonic_s()
        limit = self.step_timeout_s
        while pending:
            if all(conn.session.sysid in self._lagging for conn in pending):
                limit = self.lagging_timeout_s
                if all(c.session.ever_connected and not c.session.link_ok for c in pending):
                    limit = 0.0  # declared lost: never waited for again until it is back
            remaining = limit - (clock.monotonic_s() - start)
            if remaining <= 0.0:
                self._give_up(t_ms, pending, now_s)
                return
            try:
                readable, _, _ = select.select(pending, [], [], remaining)
            except InterruptedError:
                continue
            for conn in readable:
                conn.receive(now_s, max_datagrams=1)
                done_ms = conn.session.done_ms
                if done_ms is not None and done_ms >= t_ms:
                    pending.remove(conn)
                    self._lagging.discard(conn.session.sysid)

    def _give_up(self, t_ms: int, pending: list[VehicleConnection], now_s: float) -> None:
        # One last look without waiting: a lost or restarted participant is read
        # (and can come back) without being waited for.
        try:
            readable, _, _ = select.select(pending, [], [], 0.0)
        except InterruptedError:
            readable = []
        for conn in readable:
            conn.receive(now_s)
        for conn in [c for c in pending if (c.session.done_ms or -1) < t_ms]:
            sid = conn.session.sysid
            self.missed_steps[sid] = self.missed_steps.get(sid, 0) + 1
            if sid not in self._lagging:
                self._lagging.add(sid)
                self._on_missed(sid, t_ms)
