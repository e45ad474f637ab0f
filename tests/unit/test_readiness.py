"""mavform.running.readiness: poll over the links' descriptors, kept in step with them."""

from __future__ import annotations

import socket
from collections.abc import Iterator

import pytest

from mavform.running.readiness import Readiness


class _Link:
    """A link whose socket can be swapped (a stream transport reconnecting)."""

    def __init__(self) -> None:
        self.sock = _bound()

    def fileno(self) -> int:
        return self.sock.fileno()

    def address(self) -> tuple[str, int]:
        addr = self.sock.getsockname()
        return addr[0], addr[1]

    def drain(self) -> None:
        self.sock.setblocking(False)
        while True:
            try:
                self.sock.recv(2048)
            except BlockingIOError:
                return


def _bound() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    return sock


@pytest.fixture
def links() -> Iterator[list[_Link]]:
    made = [_Link() for _ in range(3)]
    yield made
    for link in made:
        link.sock.close()


@pytest.fixture
def sender() -> Iterator[socket.socket]:
    sock = _bound()
    yield sock
    sock.close()


def _wait_for(ready: Readiness[_Link], want: _Link) -> list[_Link]:
    # Bounded: the datagram is on loopback already; at most 20 waits of 50 ms.
    for _ in range(20):
        got = ready.wait(0.05)
        if want in got:
            return got
    return []


def test_only_the_links_with_data_are_ready(links: list[_Link], sender: socket.socket) -> None:
    ready = Readiness(links)
    assert ready.wait(0.0) == []
    sender.sendto(b"x", links[1].address())
    assert _wait_for(ready, links[1]) == [links[1]]
    links[1].drain()
    assert ready.wait(0.0) == []


def test_a_changed_descriptor_is_followed_after_sync(
    links: list[_Link], sender: socket.socket
) -> None:
    ready = Readiness(links)
    old = links[0].sock
    links[0].sock = _bound()  # reconnected: a new descriptor
    old.close()
    ready.sync()
    sender.sendto(b"x", links[0].address())
    assert _wait_for(ready, links[0]) == [links[0]]


def test_a_descriptor_closed_under_it_is_dropped_not_spun_on(
    links: list[_Link], sender: socket.socket
) -> None:
    ready = Readiness(links)
    links[2].sock.close()
    assert ready.wait(0.0) == []  # POLLNVAL: unregistered, not reported as data
    assert ready.wait(0.0) == []
    sender.sendto(b"x", links[0].address())
    assert _wait_for(ready, links[0]) == [links[0]]


def test_objects_sharing_a_descriptor_are_all_ready(
    links: list[_Link], sender: socket.socket
) -> None:
    class Alias:
        def __init__(self, link: _Link) -> None:
            self.link = link

        def fileno(self) -> int:
            return self.link.fileno()

    alias = Alias(links[0])
    ready: Readiness[_Link | Alias] = Readiness([links[0], alias, links[1]])
    sender.sendto(b"x", links[0].address())
    for _ in range(20):
        got = ready.wait(0.05)
        if got:
            break
    assert got == [links[0], alias]
