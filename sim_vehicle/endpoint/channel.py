"""The vehicle host's end of the host channel: one loopback socket for the run's manager.

``sim-vehicle --lockstep --channel`` opens it beside the per-vehicle
sockets (bound at port 0 on 127.0.0.1, reported as ``sim-vehicle channel
listening on HOST:PORT`` after the vehicles' lines). The manager that
started the host then sends every hosted vehicle's datagram of a tick as a
block of one channel datagram (:mod:`mavlayer.channel`), and the host
answers in kind: each block is handed to
:meth:`~sim_vehicle.endpoint.host.VehicleHost.handle_datagram` as if it had
come on that vehicle's own socket from the channel's peer address, and what
a vehicle owes that peer leaves as blocks of one channel datagram
(:func:`sim_vehicle.endpoint.loops.flush`). The vehicles' own sockets stay
open for any other client (docs/lockstep.md, "The host channel").

A block for :data:`~mavlayer.host_step.HOST_SYSID` is the host's own (a
lockstep step for every vehicle it carries, :mod:`mavlayer.host_step`): it is
handed on as vehicle index :data:`HOST_BLOCK`.

The first sender becomes the channel's peer; datagrams from any other
address, malformed datagrams and blocks for a sysid the host does not carry
are counted and dropped.
"""

from __future__ import annotations

import errno
import logging
import socket
from collections.abc import Sequence
from dataclasses import dataclass

from mavlayer.channel import pack_blocks, unpack_blocks
from mavlayer.host_step import HOST_SYSID
from mavlayer.udp import MAX_DATAGRAM_BYTES, Address, UdpError

logger = logging.getLogger(__name__)

HOST_BLOCK = -1
"""The vehicle index :meth:`ChannelEndpoint.receive_ready` gives the host's own block."""

RCVBUF_BYTES = 1 << 20
"""Receive buffer asked for (capped by the OS)."""


@dataclass
class ChannelCounters:
    """What the host's channel carried."""

    rx_datagrams: int = 0
    rx_blocks: int = 0
    rx_malformed: int = 0
    """Channel datagrams dropped: empty, cut short, a zero-length block."""
    rx_unknown: int = 0
    """Blocks for a sysid this host does not carry, dropped."""
    rx_foreign: int = 0
    """Datagrams from an address other than the channel's peer, dropped."""
    tx_datagrams: int = 0
    tx_blocks: int = 0
    tx_refused: int = 0


class ChannelEndpoint:
    """The host channel's socket: blocks in by vehicle index, blocks out to the one peer."""

    def __init__(self, sysids: Sequence[int], host: str = "127.0.0.1", port: int = 0) -> None:
        if HOST_SYSID in sysids:
            raise UdpError(f"sysid {HOST_SYSID} is the host channel's own, not a vehicle's")
        self._index = {sysid: i for i, sysid in enumerate(sysids)}
        self._index[HOST_SYSID] = HOST_BLOCK
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
            self._sock.setblocking(False)
            self._sock.bind((host, port))
        except OSError as exc:
            self._sock.close()
            raise UdpError(f"cannot bind the host channel on {host}:{port}: {exc}") from exc
        self.peer: Address | None = None
        """The manager's address (the first sender), or None before it spoke."""
        self.counters = ChannelCounters()

    @property
    def address(self) -> Address:
        """The bound (host, port)."""
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def fileno(self) -> int:
        """The socket's descriptor (for poll)."""
        return self._sock.fileno()

    def receive_ready(self, max_datagrams: int = 1) -> list[tuple[int, bytes]]:
        """The blocks of up to ``max_datagrams`` waiting datagrams, as (vehicle index, datagram).

        In arrival order; the host's own block as index :data:`HOST_BLOCK`. One
        by default: a tick is one datagram, and after a ``poll`` said readable
        that costs one system call (a second datagram waiting makes the next
        ``poll`` return at once).
        """
        out: list[tuple[int, bytes]] = []
        recvfrom = self._sock.recvfrom
        counters = self.counters
        index = self._index
        for _ in range(max_datagrams):
            try:
                data, addr = recvfrom(MAX_DATAGRAM_BYTES)
            except BlockingIOError:
                return out
            except OSError as exc:
                if exc.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                    continue
                raise UdpError(f"host channel receive failed: {exc}") from exc
            peer = (str(addr[0]), int(addr[1]))
            if self.peer is None:
                self.peer = peer
            elif peer != self.peer:
                counters.rx_foreign += 1
                continue
            counters.rx_datagrams += 1
            blocks = unpack_blocks(data)
            if blocks is None:
                counters.rx_malformed += 1
                logger.debug("malformed host channel datagram (%d bytes) dropped", len(data))
                continue
            for sysid, block in blocks:
                i = index.get(sysid)
                if i is None:
                    counters.rx_unknown += 1
                    continue
                counters.rx_blocks += 1
                out.append((i, block))
        return out

    def send_blocks(self, blocks: Sequence[tuple[int, bytes]]) -> int:
        """Send (sysid, datagram) blocks to the peer in as few datagrams as fit; returns them."""
        peer = self.peer
        if peer is None or not blocks:
            return 0
        counters = self.counters
        counters.tx_blocks += len(blocks)
        sent = 0
        sendto = self._sock.sendto
        for datagram in pack_blocks(blocks):
            try:
                sendto(datagram, peer)
            except OSError as exc:
                counters.tx_refused += 1
                logger.debug("host channel send failed: %s", exc)
                continue
            sent += 1
        counters.tx_datagrams += sent
        return sent

    def close(self) -> None:
        """Close the socket (idempotent)."""
        self._sock.close()
