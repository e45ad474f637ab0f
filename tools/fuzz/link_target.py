"""Fuzz target: the manager link's receive path (mavform/link/connection.py), over loopback."""

from __future__ import annotations

import contextlib
import socket

from mavform.link.connection import VehicleConnection
from mavform.link.transport import UdpTransport
from mavform.link.session import SessionConfig, VehicleSession
from mavlayer.geodesy import Home
from tools.fuzz.frames import GCS_SYSID
from tools.fuzz.targets import finite
from tools.fuzz.templates import MANAGER_TEMPLATES, Profile

HOME = Home(47.397742, 8.545594, 488.0)
"""The vehicles' default home (PX4 SITL's)."""
LINK_SYSID = 2
"""The vehicle the fuzzed link talks to (the generator impersonates it)."""


class LinkTarget:
    """``VehicleConnection.receive``: datagrams sent to the manager's socket over loopback."""

    def __init__(self, templates: tuple[str, ...] = MANAGER_TEMPLATES) -> None:
        self.profile = Profile(GCS_SYSID, LINK_SYSID, 1, templates)
        self._peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._peer.bind(("127.0.0.1", 0))
        self._peer.setblocking(False)
        port = self._peer.getsockname()[1]
        cfg = SessionConfig(sysid=LINK_SYSID, home=HOME)
        transport = UdpTransport("127.0.0.1", port)
        self.connection = VehicleConnection(VehicleSession(cfg, transport.send), transport)
        self.link = self.connection.session
        self._addr = transport.local_address  # bound to port 0
        self._now_s = 0.0

    def feed(self, data: bytes) -> bool:
        """Send one datagram to the link, let it receive and update, drain its replies."""
        before = self.link.counters.rx_messages
        self._peer.sendto(data, self._addr)
        self.connection.receive(self._now_s)
        self._now_s += 0.01
        self.link.update(self._now_s)
        with contextlib.suppress(BlockingIOError):
            for _ in range(100):  # drain what the link sent back (heartbeats, setpoints)
                self._peer.recv(65535)
        if len(self.link.traffic) > 1000:
            self.link.traffic.clear()
        return bool(self.link.counters.rx_messages > before)

    def check(self) -> str | None:
        """The decoded state and every traffic report stay finite."""
        state = self.link.state
        if state is not None:
            values = (
                state.time_s,
                state.north_m,
                state.east_m,
                state.down_m,
                state.heading_rad,
                state.speed_mps,
                state.turn_rate_rps,
                state.bank_rad,
            )
            if not finite(*values):
                return f"non-finite state {state}"
        for report in self.link.traffic:
            obstacle = report.obstacle_at(self._now_s)
            if not finite(obstacle.north_m, obstacle.east_m, obstacle.north_mps, obstacle.east_mps):
                return f"non-finite obstacle {obstacle}"
        return None

    def rejected(self) -> int:
        """Datagrams the link found bad, refused or foreign."""
        c = self.link.counters
        return int(c.rx_bad + c.rx_rejected + c.rx_foreign)

    def close(self) -> None:
        """Close the link and the peer socket."""
        self.connection.close()
        self._peer.close()
