"""A vehicle's UDP port served as TCP or as a serial port (a pseudo-terminal), with drops on demand.

What a telemetry radio or a TCP bridge (mavlink-router, ser2net) does between
a vehicle and a ground station, for any ``sim-vehicle``::

    python tools/link_bridge.py --udp 127.0.0.1:14550 --tcp 127.0.0.1:0
    python tools/link_bridge.py --udp 127.0.0.1:14550 --pty /tmp/ttyV0

The first line on stdout says where it serves: ``bridge tcp 127.0.0.1:PORT``
or ``bridge serial /tmp/ttyV0`` (a symlink to the pseudo-terminal's slave,
put in raw mode; open it with ``serial:///tmp/ttyV0:57600``). Bytes from the
TCP client or the terminal are cut into MAVLink frames
(:class:`mavform.link.transports.StreamFramer`) and sent to the vehicle as
datagrams; the vehicle's datagrams are written to the stream as they come.

SIGUSR1 drops the link: the TCP client is disconnected (the next one is
accepted), or the terminal is "unplugged" (closed and removed) and, after
``--replug-s`` seconds, a new one takes the same path. This is how the tests
check that the manager reconnects (tests/integration/test_links.py).
SIGINT/SIGTERM end it (exit 0). Loopback only.
"""

from __future__ import annotations

import argparse
import os
import select
import signal
import socket
import sys
import tty
from pathlib import Path
from types import FrameType

from mavform.link.endpoints import EndpointError, is_loopback_host, parse_endpoint
from mavform.link.transports import StreamFramer
from mavlayer.clock import SYSTEM_CLOCK

CHUNK = 4096


class _StopError(Exception):
    """SIGINT or SIGTERM: leave the loop."""


class Bridge:
    """One UDP vehicle on one stream (a TCP listener or a pseudo-terminal)."""

    def __init__(self, vehicle: tuple[str, int], tcp: tuple[str, int] | None, pty: Path | None):
        self.vehicle = vehicle
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.bind(("127.0.0.1", 0))
        self.framer = StreamFramer()
        self.drop_requested = False
        self.server: socket.socket | None = None
        self.client: socket.socket | None = None
        self.pty_path = pty
        self.master: int | None = None
        self.slave: int | None = None
        self.replug_at: float | None = None
        if tcp is not None:
            self.server = socket.create_server(tcp)
        else:
            self._plug()

    def where(self) -> str:
        if self.server is not None:
            host, port = self.server.getsockname()[:2]
            return f"bridge tcp {host}:{port}"
        return f"bridge serial {self.pty_path}"

    def _plug(self) -> None:
        assert self.pty_path is not None
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        link = self.pty_path
        if link.is_symlink() or link.exists():
            link.unlink()
        link.symlink_to(os.ttyname(self.slave))

    def _unplug(self, replug_s: float) -> None:
        for fd in (self.master, self.slave):
            if fd is not None:
                os.close(fd)
        self.master = self.slave = None
        self.framer.clear()
        if self.pty_path is not None and self.pty_path.is_symlink():
            self.pty_path.unlink()
        self.replug_at = SYSTEM_CLOCK.monotonic_s() + replug_s

    def drop(self, replug_s: float) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None
            self.framer.clear()
        elif self.master is not None:
            self._unplug(replug_s)

    def _to_vehicle(self, data: bytes) -> None:
        frames = self.framer.feed(data)
        if frames:
            self.udp.sendto(b"".join(frames), self.vehicle)

    def _to_stream(self, data: bytes) -> None:
        try:
            if self.client is not None:
                self.client.sendall(data)
            elif self.master is not None:
                os.write(self.master, data)
        except (BlockingIOError, OSError):
            pass  # nobody reads the stream yet: the radio drops it

    def run(self, replug_s: float) -> None:
        while True:
            if self.drop_requested:
                self.drop_requested = False
                self.drop(replug_s)
            if self.replug_at is not None and SYSTEM_CLOCK.monotonic_s() >= self.replug_at:
                self.replug_at = None
                self._plug()
            fds: list[int] = [self.udp.fileno()]
            if self.server is not None:
                fds.append(self.server.fileno())
            if self.client is not None:
                fds.append(self.client.fileno())
            if self.master is not None:
                fds.append(self.master)
            try:
                readable, _, _ = select.select(fds, [], [], 0.1)
            except InterruptedError:
                continue
            for fd in readable:
                if fd == self.udp.fileno():
                    data, _addr = self.udp.recvfrom(65536)
                    self._to_stream(data)
                elif self.server is not None and fd == self.server.fileno():
                    client, _peer = self.server.accept()
                    if self.client is not None:
                        self.client.close()
                    self.client = client
                    self.framer.clear()
                elif self.client is not None and fd == self.client.fileno():
                    data = self.client.recv(CHUNK)
                    if not data:
                        self.client.close()
                        self.client = None
                        self.framer.clear()
                    else:
                        self._to_vehicle(data)
                elif fd == self.master:
                    try:
                        data = os.read(self.master, CHUNK)
                    except (BlockingIOError, OSError):
                        continue
                    self._to_vehicle(data)


def main(argv: list[str] | None = None) -> int:
    """Entry point; exit 0 on SIGINT/SIGTERM, 2 on a bad argument."""
    p = argparse.ArgumentParser(prog="link_bridge", description=__doc__.splitlines()[0])
    p.add_argument("--udp", required=True, metavar="HOST:PORT", help="the vehicle's UDP port")
    way = p.add_mutually_exclusive_group(required=True)
    way.add_argument("--tcp", metavar="HOST:PORT", help="serve TCP here (port 0: a free one)")
    way.add_argument("--pty", type=Path, metavar="PATH", help="serve a pseudo-terminal at PATH")
    p.add_argument("--replug-s", type=float, default=1.0, help="unplugged terminal comes back")
    args = p.parse_args(argv)
    try:
        vehicle = parse_endpoint(args.udp)
        tcp = parse_endpoint(f"tcpin://{args.tcp}") if args.tcp else None
    except EndpointError as exc:
        sys.stderr.write(f"link_bridge: error: {exc}\n")
        return 2
    if tcp is not None and not is_loopback_host(tcp.host):
        sys.stderr.write("link_bridge: error: loopback only\n")
        return 2
    bridge = Bridge((vehicle.host, vehicle.port), (tcp.host, tcp.port) if tcp else None, args.pty)

    def on_drop(_signum: int, _frame: FrameType | None) -> None:
        bridge.drop_requested = True

    def on_stop(_signum: int, _frame: FrameType | None) -> None:
        raise _StopError

    signal.signal(signal.SIGUSR1, on_drop)
    signal.signal(signal.SIGTERM, on_stop)
    signal.signal(signal.SIGINT, on_stop)
    sys.stdout.write(bridge.where() + "\n")
    sys.stdout.flush()
    try:
        bridge.run(args.replug_s)
    except _StopError:
        pass
    finally:
        if args.pty is not None and args.pty.is_symlink():
            args.pty.unlink()
    return 0


if __name__ == "__main__":
    sys.exit(main())
