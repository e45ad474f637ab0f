"""The lockstep barrier: wait until every stepped participant said "done at T".

The manager is the clock master (docs/lockstep.md): after sending
SYSTEM_TIME(T) it waits, sleeping in the kernel, until each one's "done at
T" arrived. The wait is one ``poll`` over the distinct descriptors still
pending (a vehicle's own socket, or its host's channel shared by every
vehicle of that host, :mod:`mavform.link.host_channel`), registered once
per tick, not rebuilt per wake-up: a ready socket is read once, a ready
channel once, its blocks handed to the vehicles they are for; blocks already
read for a vehicle (by an earlier read of its channel) are taken first,
without waiting. A channel that steps its host by its own block
(:attr:`HostChannel.host_step`) answers for every vehicle at once with one
"done at T" block after their telemetry. No sleeps; with a :class:`~mavlayer.spin.SpinWait`
each ``poll`` first spins for a bounded while (zero timeouts) when the machine has
a core free, then blocks as without it. The wait is bounded in wall
time: a participant that misses a step is reported once and from then on
waited for only ``lagging_timeout_s``; a participant whose link is declared
lost is not waited for at all until it is back. The wall clock is the one
passed in; nothing here changes what a lockstep run logs unless a
participant is late.
"""

from __future__ import annotations

import math
import select
from collections.abc import Callable, Sequence

from mavform.link.connection import VehicleConnection
from mavform.link.host_channel import ChannelTransport, HostChannel, channel_of
from mavform.link.transport import UdpTransport
from mavlayer.clock import MonotonicClock
from mavlayer.spin import SpinWait

MissedStep = Callable[[int, int], None]
"""Told (sysid, t_ms) the first time a participant misses a step in a row."""


def _done_ms(conn: VehicleConnection, channel: HostChannel | None, now_s: float) -> int:
    """The latest "done at T" of ``conn`` (-1: none yet), its host's block's applied first.

    With :attr:`HostChannel.host_step` the host answers for all its vehicles
    in one block; a vehicle whose blocks of the step are all read takes it as
    its own (:meth:`~mavform.link.session.VehicleSession.on_host_done`).
    """
    session = conn.session
    if channel is not None and channel.host_step:
        host_done = channel.done_ms
        if (
            host_done is not None
            and (session.done_ms is None or host_done > session.done_ms)
            and not channel.queued(session.sysid)
        ):
            session.on_host_done(host_done, now_s)
    done = session.done_ms
    return -1 if done is None else done


class StepBarrier:
    """Waits (bounded, wall time) for the participants' "done at T"."""

    def __init__(
        self,
        step_timeout_s: float,
        lagging_timeout_s: float,
        clock: MonotonicClock,
        on_missed: MissedStep,
        spin: SpinWait | None = None,
    ) -> None:
        self.step_timeout_s = step_timeout_s
        self.lagging_timeout_s = lagging_timeout_s
        self._clock = clock
        self._on_missed = on_missed
        self._lagging: set[int] = set()
        self.missed_steps: dict[int, int] = {}
        """Steps each participant missed so far, by sysid."""
        self._poll = select.poll()
        self._registered: set[int] = set()
        self._where: dict[int, tuple[VehicleConnection, int, HostChannel | None]] = {}
        """Per sysid: its connection, the descriptor it waits on, its host channel if any."""
        self.wakeups = 0
        """Wake-ups of the wait so far (one per ``poll`` that returned)."""
        self.blocked_s = 0.0
        """Wall time spent waiting in ``poll`` so far, spinning included (the rest of a wait
        is reading)."""
        self.spin = spin
        """Spin before blocking (:mod:`mavlayer.spin`), or None: block at once."""

    def wait(
        self, t_ms: int, stepped: Sequence[tuple[int, VehicleConnection]], now_s: float
    ) -> None:
        """Read until every participant of ``stepped`` said "done at ``t_ms``" (bounded)."""
        lagging = self._lagging
        pending: dict[int, VehicleConnection] = {}
        waiting: dict[int, int] = {}  # descriptor -> participants pending on it
        sources: dict[int, HostChannel | VehicleConnection] = {}
        queued: list[tuple[int, VehicleConnection]] = []
        fds: dict[int, int] = {}  # sysid -> descriptor
        channels: dict[int, HostChannel] = {}  # sysid -> its host channel, if on one
        where = self._where
        n_lagging = 0
        for sid, conn in stepped:
            known = where.get(sid)
            if known is None or known[0] is not conn:
                known = (conn, conn.fileno(), channel_of(conn.transport))
                if isinstance(conn.transport, UdpTransport | ChannelTransport):
                    where[sid] = known  # a socket of its own for life (a stream may redial)
            _conn, fd, channel = known
            if _done_ms(conn, channel, now_s) >= t_ms:
                lagging.discard(sid)
                continue
            pending[sid] = conn
            if sid in lagging:
                n_lagging += 1
            fds[sid] = fd
            waiting[fd] = waiting.get(fd, 0) + 1
            if channel is None:
                sources[fd] = conn
            else:
                sources[fd] = channel
                channels[sid] = channel
                if channel.queued(sid):
                    queued.append((sid, conn))
        if not pending:
            return
        poll = self._poll
        registered = self._registered
        for fd in [fd for fd in registered if fd not in waiting]:
            poll.unregister(fd)
            registered.discard(fd)
        for fd in waiting:
            if fd not in registered:
                poll.register(fd, select.POLLIN)
                registered.add(fd)

        def read(sid: int, conn: VehicleConnection, count: int) -> None:
            nonlocal n_lagging
            conn.receive(now_s, max_datagrams=count)
            if _done_ms(conn, channels.get(sid), now_s) < t_ms:
                return
            del pending[sid]
            if sid in lagging:
                lagging.discard(sid)
                n_lagging -= 1
            fd = fds[sid]
            left = waiting[fd] - 1
            waiting[fd] = left
            if left == 0:
                poll.unregister(fd)
                registered.discard(fd)

        for sid, conn in queued:
            read(sid, conn, conn.transport.queued())  # type: ignore[attr-defined]
        clock = self._clock
        start = clock.monotonic_s()
        limit = self.step_timeout_s
        while pending:
            if n_lagging == len(pending):
                limit = self.lagging_timeout_s
                sessions = [c.session for c in pending.values()]
                if all(s.ever_connected and not s.link_ok for s in sessions):
                    limit = 0.0  # declared lost: never waited for again until it is back
            remaining = limit - (clock.monotonic_s() - start)
            if remaining <= 0.0:
                self._give_up(t_ms, pending, sources, now_s)
                return
            blocked_from = clock.monotonic_s()
            try:
                timeout_ms = math.ceil(remaining * 1000.0)
                spin = self.spin
                events = poll.poll(timeout_ms) if spin is None else spin.poll(poll, timeout_ms)
            except InterruptedError:
                continue
            finally:
                self.blocked_s += clock.monotonic_s() - blocked_from
            self.wakeups += 1
            for fd, _mask in events:
                source = sources[fd]
                if isinstance(source, HostChannel):
                    for sid in source.pump() or ():
                        waiter = pending.get(sid)
                        if waiter is not None:
                            read(sid, waiter, source.queued(sid))
                    done_ms = source.done_ms
                    if source.host_step and done_ms is not None and done_ms >= t_ms:
                        # The host's one "done at T", after every vehicle's blocks of the step.
                        for sid in [s for s in pending if fds[s] == fd]:
                            read(sid, pending[sid], source.queued(sid))
                else:
                    sid = source.session.sysid
                    if sid in pending:
                        read(sid, source, 1)

    def _give_up(
        self,
        t_ms: int,
        pending: dict[int, VehicleConnection],
        sources: dict[int, HostChannel | VehicleConnection],
        now_s: float,
    ) -> None:
        # One last look without waiting: a lost or restarted participant is read
        # (and can come back) without being waited for.
        try:
            ready = {fd for fd, _mask in self._poll.poll(0)}
        except InterruptedError:
            ready = set()
        for fd in ready:
            source = sources.get(fd)
            if isinstance(source, HostChannel):
                while source.pump() is not None:
                    pass
        for conn in pending.values():
            fd = conn.fileno()
            if isinstance(sources.get(fd), HostChannel) or fd in ready:
                conn.receive(now_s)
        late = [c for c in pending.values() if _done_ms(c, channel_of(c.transport), now_s) < t_ms]
        for conn in late:
            sid = conn.session.sysid
            self.missed_steps[sid] = self.missed_steps.get(sid, 0) + 1
            if sid not in self._lagging:
                self._lagging.add(sid)
                self._on_missed(sid, t_ms)
