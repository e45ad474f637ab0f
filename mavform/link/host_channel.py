"""The manager's end of a host channel: one socket per vehicle host, a transport per vehicle.

In lockstep, for a vehicle host the run started itself, the manager and the
host exchange one datagram per direction and tick (docs/lockstep.md, "The
host channel") whose blocks are the datagrams each vehicle's own socket
would have carried (:mod:`mavlayer.channel`). :class:`HostChannel` owns one
connected, non-blocking UDP socket to the host's channel port;
:meth:`HostChannel.transport` gives each hosted vehicle a
:class:`ChannelTransport` (a :class:`mavform.link.transport.DatagramTransport`),
so sessions, signing, impairment filters and tlogs sit above it unchanged.

Sending: between :meth:`HostChannel.begin_batch` and :meth:`HostChannel.flush`
(the manager's send loop of a lockstep tick) the vehicles' datagrams are kept
and go as one channel datagram (or as few as fit under
:data:`mavlayer.channel.CHANNEL_DATAGRAM_BYTES`); outside that a send goes at
once as a one-block datagram. With :attr:`HostChannel.host_step` a lockstep
step is one block of the channel's own for the whole host, and so is the
host's "done at T" (:mod:`mavlayer.host_step`). Receiving:
:meth:`HostChannel.pump` reads one channel datagram and queues its blocks by
sysid; a vehicle's transport returns its queued blocks in order. A malformed
channel datagram, or a block for a vehicle the channel does not carry, is
counted and dropped.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from mavform.link.transport import TransportError, connected_udp_socket
from mavlayer.channel import MAX_BLOCK_BYTES, pack_blocks, unpack_blocks
from mavlayer.host_step import HOST_SYSID, HostStepCodec
from mavlayer.profile import GCS_COMPID, GCS_SYSID
from mavlayer.udp import MAX_DATAGRAM_BYTES

RCVBUF_BYTES = 1 << 22
"""Receive buffer asked for (capped by the OS): several 60 kB channel datagrams."""


@dataclass
class ChannelCounters:
    """What one host channel carried (metrics.json ``host_channel``)."""

    tx_datagrams: int = 0
    tx_blocks: int = 0
    tx_refused: int = 0
    """Channel datagrams the OS refused (nothing listening yet, a full buffer)."""
    rx_datagrams: int = 0
    rx_blocks: int = 0
    rx_malformed: int = 0
    """Channel datagrams dropped: empty, cut short, a zero-length block."""
    rx_unknown: int = 0
    """Blocks for a sysid this channel does not carry, dropped."""

    def as_dict(self) -> dict[str, int]:
        """The counters as a plain dict."""
        return dict(self.__dict__)


class HostChannel:
    """One vehicle host's channel: a UDP socket to its channel port, queues by sysid."""

    def __init__(self, host: str, port: int, sysids: tuple[int, ...]) -> None:
        self._sock = connected_udp_socket(
            host, port, rcvbuf_bytes=RCVBUF_BYTES, what="host channel"
        )
        self.address = (host, int(port))
        """The host's channel port."""
        self.sysids = sysids
        """The vehicles the channel carries, in the host's order."""
        self.counters = ChannelCounters()
        self._queues: dict[int, deque[bytes]] = {s: deque() for s in sysids}
        self._out: list[tuple[int, bytes]] = []
        self._batching = False
        self.host_step = False
        """Lockstep steps the host's vehicles by one block of the channel's own
        (:meth:`queue_step`, :mod:`mavlayer.host_step`), not a SYSTEM_TIME pair per
        vehicle; the manager sets it for links that are neither signed nor impaired."""
        self.done_ms: int | None = None
        """The latest host-wide "done at T" received (with :attr:`host_step`)."""
        self._host_step_codec = HostStepCodec(GCS_SYSID, GCS_COMPID)
        self._open = len(sysids)
        self._closed = False

    def transport(self, sysid: int) -> ChannelTransport:
        """The transport of hosted vehicle ``sysid``."""
        if sysid not in self._queues:
            raise TransportError(f"vehicle {sysid} is not on the host channel {self.address}")
        return ChannelTransport(self, sysid)

    def fileno(self) -> int:
        """The socket's descriptor (for poll)."""
        return self._sock.fileno()

    # --- sending -----------------------------------------------------------

    def begin_batch(self) -> None:
        """Keep the vehicles' datagrams until :meth:`flush` (the tick's send loop)."""
        self._batching = True

    def send_block(self, sysid: int, datagram: bytes) -> bool:
        """One vehicle's datagram: kept while batching, else sent at once as one block."""
        if not 0 < len(datagram) <= MAX_BLOCK_BYTES:
            return False
        self._out.append((sysid, datagram))
        if not self._batching:
            return self._send_out()
        return True

    def queue_step(self, t_ms: int) -> None:
        """The host's own block: "every vehicle you carry: step to ``t_ms``" (:attr:`host_step`).

        Queued after the vehicles' blocks of the batch; :meth:`flush` sends them.
        """
        self._out.append((HOST_SYSID, self._host_step_codec.encode(t_ms)))

    def flush(self) -> bool:
        """Send the kept datagrams (one channel datagram, or as few as fit); end the batch."""
        self._batching = False
        if not self._out:
            return True
        return self._send_out()

    def _send_out(self) -> bool:
        blocks, self._out = self._out, []
        ok = True
        counters = self.counters
        send = self._sock.send
        for datagram in pack_blocks(blocks):
            try:
                send(datagram)
            except OSError:
                counters.tx_refused += 1
                ok = False
                continue
            counters.tx_datagrams += 1
        counters.tx_blocks += len(blocks)
        return ok

    # --- receiving ---------------------------------------------------------

    def pump(self) -> list[int] | None:
        """Read one waiting channel datagram (no waiting); the sysids it queued blocks for.

        In block order, a sysid once per run of its blocks (a host sends each
        vehicle's blocks together); empty when what came was malformed
        (counted); None when nothing was waiting.
        """
        recv = self._sock.recv
        while True:
            try:
                data = recv(MAX_DATAGRAM_BYTES)
            except (BlockingIOError, InterruptedError):
                return None
            except OSError:
                continue  # ECONNREFUSED from an earlier send to a port nobody holds
            break
        counters = self.counters
        counters.rx_datagrams += 1
        blocks = unpack_blocks(data)
        if blocks is None:
            counters.rx_malformed += 1
            return []
        queues = self._queues
        got: list[int] = []
        for sysid, block in blocks:
            queue = queues.get(sysid)
            if queue is None:
                if sysid == HOST_SYSID and self.host_step:
                    self._on_host_done(block)
                    continue
                counters.rx_unknown += 1
                continue
            if not got or got[-1] != sysid:
                got.append(sysid)
            queue.append(block)
            counters.rx_blocks += 1
        return got

    def _on_host_done(self, block: bytes) -> None:
        done_ms = self._host_step_codec.decode(block)
        if done_ms is None:
            self.counters.rx_malformed += 1
        elif self.done_ms is None or done_ms > self.done_ms:
            self.done_ms = done_ms

    def queued(self, sysid: int) -> int:
        """Blocks read for ``sysid`` and not yet taken."""
        return len(self._queues[sysid])

    def take(self, sysid: int) -> bytes | None:
        """The next block for ``sysid``: from its queue, else after one :meth:`pump`."""
        queue = self._queues[sysid]
        if not queue:
            self.pump()
            if not queue:
                return None
        return queue.popleft()

    # --- closing -----------------------------------------------------------

    def release(self) -> None:
        """One vehicle's transport is closed; the socket closes with the last."""
        self._open -= 1
        if self._open <= 0:
            self.close()

    def close(self) -> None:
        """Close the socket (idempotent)."""
        if not self._closed:
            self._closed = True
            self._sock.close()


class ChannelTransport:
    """One hosted vehicle's datagrams over its host's channel (a DatagramTransport)."""

    def __init__(self, channel: HostChannel, sysid: int) -> None:
        self.channel = channel
        self.sysid = sysid
        self._closed = False

    def send(self, datagram: bytes) -> bool:
        """The vehicle's datagram as a block (kept while the channel batches)."""
        return self.channel.send_block(self.sysid, datagram)

    def receive(self) -> bytes | None:
        """The vehicle's next block already read, or one read now, or None."""
        return self.channel.take(self.sysid)

    def queued(self) -> int:
        """Blocks already read for this vehicle (taken without a system call)."""
        return self.channel.queued(self.sysid)

    def fileno(self) -> int:
        """The channel socket's descriptor (shared by the host's vehicles)."""
        return self.channel.fileno()

    def close(self) -> None:
        """Release this vehicle's use of the channel (idempotent)."""
        if not self._closed:
            self._closed = True
            self.channel.release()


def channel_of(transport: object) -> HostChannel | None:
    """The host channel a vehicle's transport is carried on; None for any other transport."""
    return transport.channel if isinstance(transport, ChannelTransport) else None
