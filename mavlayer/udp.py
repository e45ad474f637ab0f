"""A small non-blocking UDP endpoint, loopback only unless asked otherwise.

Binds ``host:port`` (port 0 picks a free port), receives with a bounded
``select`` timeout, sends to any address and remembers the peers it heard
from. Timeouts are measured on the :class:`mavlayer.clock.MonotonicClock`
passed in (the host's by default); nothing here sleeps on its own.
"""

from __future__ import annotations

import errno
import ipaddress
import logging
import select
import socket
from collections.abc import Iterable

from mavlayer.clock import SYSTEM_CLOCK, MonotonicClock
from mavlayer.errors import MavformError

logger = logging.getLogger(__name__)

Address = tuple[str, int]
"""An IPv4 (host, port) pair."""

MAX_DATAGRAM_BYTES = 65_535
"""Largest UDP payload we read in one go."""


class UdpError(MavformError):
    """Binding failed, or a non-loopback address was used without permission."""


def parse_host_port(text: str) -> Address:
    """Parse ``HOST:PORT`` (IPv4 dotted or ``localhost``) into an address."""
    host, sep, port_text = text.rpartition(":")
    if not sep or not host:
        raise UdpError(f"expected HOST:PORT, got {text!r}")
    try:
        port = int(port_text)
    except ValueError:
        raise UdpError(f"bad port in {text!r}") from None
    if not 0 <= port <= 65_535:
        raise UdpError(f"port out of range in {text!r}")
    if host == "localhost":
        host = "127.0.0.1"
    try:
        ipaddress.IPv4Address(host)
    except ValueError:
        raise UdpError(f"bad IPv4 host in {text!r}") from None
    return host, port


def is_loopback(host: str) -> bool:
    """Whether ``host`` is an IPv4 loopback address."""
    try:
        return ipaddress.IPv4Address(host).is_loopback
    except ValueError:
        return False


class UdpEndpoint:
    """One bound UDP socket with bounded, select-based receive.

    With ``allow_remote=False`` (the default) both the bound address and every
    destination must be loopback: the project's traffic stays on 127.0.0.1.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        allow_remote: bool = False,
        max_peers: int = 64,
        clock: MonotonicClock = SYSTEM_CLOCK,
    ) -> None:
        if not allow_remote and not is_loopback(host):
            raise UdpError(f"refusing to bind non-loopback address {host}")
        self._allow_remote = allow_remote
        self._clock = clock
        self._max_peers = max_peers
        self._peers: list[Address] = []
        self._peer_set: set[Address] = set()
        self._allowed_hosts: dict[str, bool] = {}
        """Host -> may we talk to it; parsing an address costs more than a send."""
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setblocking(False)
            self._sock.bind((host, port))
        except OSError as exc:
            self._sock.close()
            raise UdpError(f"cannot bind {host}:{port}: {exc}") from exc
        self.send_errors = 0
        """Datagrams the OS refused to send (e.g. ICMP port unreachable)."""

    @property
    def address(self) -> Address:
        """The bound (host, port), with the real port when 0 was asked for."""
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    @property
    def peers(self) -> list[Address]:
        """Addresses we received from, oldest first (bounded)."""
        return list(self._peers)

    def fileno(self) -> int:
        """The socket's descriptor (for an outer ``select``)."""
        return self._sock.fileno()

    def _host_allowed(self, host: str) -> bool:
        allowed = self._allowed_hosts.get(host)
        if allowed is None:
            allowed = self._allow_remote or is_loopback(host)
            if len(self._allowed_hosts) < 1024:  # bounded memo
                self._allowed_hosts[host] = allowed
        return allowed

    def add_peer(self, addr: Address) -> None:
        """Remember ``addr`` as a peer (as if we had heard from it)."""
        if addr in self._peer_set:
            return
        if not self._host_allowed(addr[0]):
            raise UdpError(f"refusing non-loopback peer {addr[0]}")
        self._peers.append(addr)
        self._peer_set.add(addr)
        if len(self._peers) > self._max_peers:
            self._peer_set.discard(self._peers.pop(0))

    def send_to(self, data: bytes, addr: Address) -> bool:
        """Send one datagram; False (and counted) if the OS refused it."""
        if not self._host_allowed(addr[0]):
            raise UdpError(f"refusing to send to non-loopback {addr[0]}")
        try:
            self._sock.sendto(data, addr)
        except OSError as exc:
            self.send_errors += 1
            logger.debug("send to %s failed: %s", addr, exc)
            return False
        return True

    def send_all(self, data: bytes, addrs: Iterable[Address] | None = None) -> int:
        """Send to each address (default: every known peer); returns how many went."""
        targets = self._peers if addrs is None else list(addrs)
        return sum(1 for addr in targets if self.send_to(data, addr))

    def receive(
        self, timeout_s: float = 0.0, max_datagrams: int = 256
    ) -> list[tuple[bytes, Address]]:
        """Wait up to ``timeout_s`` for data, then drain what is queued.

        Returns at most ``max_datagrams`` (data, address) pairs; an empty list
        on timeout. Senders are remembered as peers.
        """
        out: list[tuple[bytes, Address]] = []
        deadline_s = self._clock.monotonic_s() + max(0.0, timeout_s)
        while True:
            remaining_s = max(0.0, deadline_s - self._clock.monotonic_s())
            try:
                readable, _, _ = select.select([self._sock], [], [], remaining_s)
            except InterruptedError:
                readable = []
            if readable or remaining_s <= 0.0:
                break
        if not readable:
            return out
        return self.receive_ready(max_datagrams)

    def receive_ready(self, max_datagrams: int = 256) -> list[tuple[bytes, Address]]:
        """Read what is already queued, without waiting (no ``select``).

        For callers that did their own ``select`` on :meth:`fileno`. Datagrams
        from hosts we may not talk to are dropped; senders become peers.
        """
        out: list[tuple[bytes, Address]] = []
        recvfrom = self._sock.recvfrom
        for _ in range(max_datagrams):
            try:
                data, addr = recvfrom(MAX_DATAGRAM_BYTES)
            except BlockingIOError:
                break
            except OSError as exc:
                # Linux reports an earlier ICMP "port unreachable" here; skip it.
                if exc.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                    continue
                raise UdpError(f"receive failed: {exc}") from exc
            peer = (str(addr[0]), int(addr[1]))
            if self._host_allowed(peer[0]):
                if peer not in self._peer_set:
                    self.add_peer(peer)
                out.append((data, peer))
        return out

    def close(self) -> None:
        """Close the socket (idempotent)."""
        self._sock.close()

    def __enter__(self) -> UdpEndpoint:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
