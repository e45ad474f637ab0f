"""The thin transport: run a :class:`~sim_vehicle.endpoint.host.VehicleHost` over UDP.

One :class:`~mavlayer.udp.UdpEndpoint` per hosted vehicle. The loops only
move bytes and decide when to step: :func:`run_realtime` steps on a wall
clock at the fleet's inner rate, :func:`run_lockstep` only on SYSTEM_TIME
step requests (docs/lockstep.md). Waiting happens only inside ``poll``.
The clocks are passed in (:mod:`mavlayer.clock` is the only module that
reads the wall clock), so the host itself never sees wall time.
"""

from __future__ import annotations

import math
import select
from collections.abc import Callable, Sequence

from mavlayer.clock import Clock, MonotonicClock
from mavlayer.host_step import HOST_SYSID
from mavlayer.profile import LOCKSTEP_WAIT_S
from mavlayer.spin import SpinWait
from mavlayer.udp import UdpEndpoint
from sim_vehicle.endpoint.channel import HOST_BLOCK, ChannelEndpoint
from sim_vehicle.endpoint.host import VehicleHost
from sim_vehicle.endpoint.hosted_traffic import HostedTraffic


def flush(
    host: VehicleHost,
    sockets: Sequence[UdpEndpoint],
    channel: ChannelEndpoint | None = None,
    traffic: HostedTraffic | None = None,
) -> int:
    """Send every endpoint's queued frames, each peer's batched into datagrams; returns datagrams.

    A step's telemetry (and in lockstep its "done at T", queued last) goes
    to a peer as one datagram of concatenated MAVLink 2 frames, in queue
    order (:meth:`~sim_vehicle.endpoint.vehicle_endpoint.VehicleEndpoint.take_datagrams`).
    The datagrams for the host channel's peer (``channel``) go instead as
    blocks of one channel datagram (or as few as fit) after every vehicle's,
    and the hosted traffic's (``traffic``) after those, then the host's own
    "done at T" block if a request came in one (:mod:`mavlayer.host_step`).
    """
    sent = 0
    peer = channel.peer if channel is not None else None
    blocks: list[tuple[int, bytes]] = []
    for ep, sock in zip(host.endpoints, sockets, strict=True):
        if ep.outbox:
            for datagram, addr in ep.take_datagrams():
                if addr == peer:
                    blocks.append((ep.sysid, datagram))
                else:
                    sent += int(sock.send_to(datagram, addr))
    if traffic is not None:
        blocks += traffic.take_blocks()
    done = host.take_host_done()
    if done is not None:  # after every vehicle's telemetry of the step
        blocks.append((HOST_SYSID, done))
    if blocks:
        assert channel is not None
        sent += channel.send_blocks(blocks)
    return sent


class _Readiness:
    """Which hosted vehicles' sockets have data: one ``poll`` set, registered once.

    A wake-up costs the sockets that are ready, not every socket (with a
    hundred vehicles per host most wake-ups find one or two): no descriptor
    list is rebuilt per wait and no empty socket is read. ``poll`` has no
    descriptor limit (``select``'s is 1024). Its timeout is whole
    milliseconds, rounded up, so a wait ends at most 1 ms after it asked. With
    ``spin`` (lockstep only) each wait first spins for a bounded while when the
    machine has a core free (:mod:`mavlayer.spin`).
    """

    def __init__(
        self,
        sockets: Sequence[UdpEndpoint],
        channel: ChannelEndpoint | None = None,
        traffic: HostedTraffic | None = None,
        spin: SpinWait | None = None,
    ) -> None:
        self._sockets = sockets
        self._spin = spin
        self._channel = channel
        self._traffic = traffic
        self._poll = select.poll()
        self._index: dict[int, int] = {}
        for i, sock in enumerate(sockets):
            fd = sock.fileno()
            self._poll.register(fd, select.POLLIN)
            self._index[fd] = i
        if channel is not None:
            # After every vehicle socket: the channel is read last of a wake-up's.
            self._poll.register(channel.fileno(), select.POLLIN)
            self._index[channel.fileno()] = len(sockets)
        if traffic is not None:
            self._poll.register(traffic.sock.fileno(), select.POLLIN)
            self._index[traffic.sock.fileno()] = len(sockets) + 1

    def wait(self, timeout_s: float) -> list[int]:
        """Indices of the sockets with data (ascending), after up to ``timeout_s`` of waiting."""
        timeout_ms = max(0.0, timeout_s) * 1000.0
        try:
            spin = self._spin
            events = (
                self._poll.poll(timeout_ms) if spin is None else spin.poll(self._poll, timeout_ms)
            )
        except InterruptedError:
            return []
        index = self._index
        return sorted(index[fd] for fd, _ in events)

    def receive(self, host: VehicleHost, timeout_s: float) -> int:
        """Wait up to ``timeout_s``, then handle every datagram queued on the ready sockets.

        Datagrams are handled socket by socket in vehicle order, each socket's
        in arrival order (as before: the host's state does not depend on the
        order across vehicles, whose endpoints are apart). A channel block for
        the hosted traffic (its index is the vehicles' count) goes to it, as
        does what came on the traffic's own socket.
        """
        handled = 0
        sockets = self._sockets
        n = len(sockets)
        handle = host.handle_datagram
        traffic = self._traffic
        for i in self.wait(timeout_s):
            if i == n + 1:
                assert traffic is not None
                handled += traffic.handle_socket()
                continue
            if i == n:
                channel = self._channel
                assert channel is not None
                blocks = channel.receive_ready()  # one datagram, one tick: never two merged
                peer = channel.peer
                if peer is None:
                    continue
                for vehicle, data in blocks:
                    if vehicle == n:
                        assert traffic is not None
                        traffic.handle_channel(data)
                    elif vehicle == HOST_BLOCK:
                        host.handle_host_step(data, peer)
                    else:
                        handle(data, peer, vehicle=vehicle)
                handled += len(blocks) or 1  # a malformed datagram still counts as traffic
                continue
            for data, addr in sockets[i].receive_ready():
                handle(data, addr, vehicle=i)
                handled += 1
        return handled


def run_realtime(
    host: VehicleHost,
    sockets: Sequence[UdpEndpoint],
    *,
    should_stop: Callable[[], bool],
    clock: Clock,
    duration_s: float | None = None,
    max_catch_up_steps: int = 200,
    idle_timeout_s: float | None = None,
    channel: ChannelEndpoint | None = None,
) -> None:
    """Step ``host`` on ``clock`` (a :class:`~mavlayer.clock.WallClock`) at its inner rate.

    Datagrams are answered between steps; waiting happens only inside
    ``poll`` (bounded by the next step time), so a datagram is handled
    within one inner step of its arrival. ``idle_timeout_s`` ends the loop
    after that long (on ``clock``) without any datagram received, None =
    never (``sim-vehicle --orphan-timeout``). ``channel``: the host channel
    (:mod:`sim_vehicle.endpoint.channel`): what the run's manager sends comes
    as its blocks, and what every vehicle owes the manager after a step leaves
    as one channel datagram instead of a datagram per vehicle.
    """
    ready = _Readiness(sockets, channel)
    host.emit_initial()
    flush(host, sockets, channel)
    end_ms = None if duration_s is None else round(duration_s * 1000.0)
    last_rx_s = clock.now_s()
    while not should_stop():
        if idle_timeout_s is not None and clock.now_s() - last_rx_s > idle_timeout_s:
            break
        now_ms = math.floor(clock.now_s() * 1000.0)
        target_ms = now_ms if end_ms is None else min(now_ms, end_ms)
        # Bounded catch-up: after a stall we skip ahead rather than spin forever.
        if target_ms - host.time_ms > max_catch_up_steps * host.dt_ms:
            host.step_to_ms(host.time_ms + max_catch_up_steps * host.dt_ms)
        else:
            host.step_to_ms(target_ms)
        host.discard_lockstep()
        flush(host, sockets, channel)
        if end_ms is not None and host.time_ms + host.dt_ms > end_ms:
            break
        wait_s = (host.time_ms + host.dt_ms) / 1000.0 - clock.now_s()
        if ready.receive(host, min(max(wait_s, 0.0), 0.1)):
            last_rx_s = clock.now_s()
        flush(host, sockets, channel)


def run_lockstep(
    host: VehicleHost,
    sockets: Sequence[UdpEndpoint],
    *,
    should_stop: Callable[[], bool],
    wall: MonotonicClock,
    idle_timeout_s: float | None = None,
    poll_s: float = 0.1,
    wait_s: float = LOCKSTEP_WAIT_S,
    channel: ChannelEndpoint | None = None,
    traffic: HostedTraffic | None = None,
    spin: SpinWait | None = None,
) -> None:
    """Advance only on SYSTEM_TIME(time_unix_usec = 0) requests (docs/lockstep.md).

    Everything that arrived before the request is applied first (every
    socket is drained until empty). The host steps to T once every hosted
    vehicle asked for T (:meth:`VehicleHost.lockstep_ready`), so each
    vehicle's setpoints for the tick are in, or once ``wait_s`` of wall
    time (on ``wall``) passed since a request first needed a step (a
    vehicle whose GCS fell silent is then stepped without and not waited for
    again until it asks). It queues the telemetry of each inner step and
    each vehicle's "done at T", and sends them to each peer, per vehicle
    socket, as one datagram. While a request waits for the other hosted
    vehicles' requests nothing is sent: the replies to what came before it
    leave with the step's telemetry, so what a step sends, and how it is
    cut into datagrams (which an impaired link judges one by one), does not
    depend on the order in which the vehicles' sockets became readable.
    ``idle_timeout_s`` ends the loop after that long without any datagram
    (wall time), None = never. ``channel``: the host channel
    (:mod:`sim_vehicle.endpoint.channel`), whose blocks are handled as each
    vehicle's datagrams from the channel's peer and to which what a vehicle
    owes that peer goes as blocks; the vehicle sockets serve everyone else.
    ``traffic``: the obstacles flown in this host
    (:mod:`sim_vehicle.endpoint.hosted_traffic`), stepped by their channel
    blocks or on their own socket, answered as each request comes. ``spin``:
    spin before blocking in each wait (:mod:`mavlayer.spin`), or None: block.

    Each wake-up asks :meth:`VehicleHost.lockstep_ready` (and maybe
    ``pending_lockstep_ms``), each a pass over every hosted vehicle: over
    per-vehicle sockets that is O(vehicles) a wake-up and up to one wake-up
    per vehicle a tick; over the channel one wake-up a tick.
    """
    ready = _Readiness(sockets, channel, traffic, spin)
    host.emit_initial()
    flush(host, sockets, channel, traffic)
    last_rx_s = wall.monotonic_s()
    waiting_since: float | None = None
    while not should_stop():
        timeout = poll_s
        if waiting_since is not None:
            timeout = min(poll_s, max(0.0, waiting_since + wait_s - wall.monotonic_s()))
        got = ready.receive(host, timeout)
        if got:
            last_rx_s = wall.monotonic_s()
        if host.lockstep_ready():
            host.finish_lockstep(force=False)
            waiting_since = None
        elif host.pending_lockstep_ms() is not None:
            now = wall.monotonic_s()
            if waiting_since is None:
                waiting_since = now
            elif now - waiting_since >= wait_s:
                host.finish_lockstep(force=True)
                waiting_since = None
        if waiting_since is None:
            flush(host, sockets, channel, traffic)
        if idle_timeout_s is not None and wall.monotonic_s() - last_rx_s > idle_timeout_s:
            break
