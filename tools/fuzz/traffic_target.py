"""Fuzz target: the traffic source's receive path (sim_vehicle/traffic.py) and ADS-B decode.

Inputs alternate between the traffic source (``TrafficSource.handle`` then,
for a lockstep step request, ``serve_step``) and a manager link fed
ADS-B-heavy input. A step request far ahead must be refused: the source's
clock may move at most ``LOCKSTEP_MAX_JUMP_MS`` per input, so one forged
datagram cannot make it compute hours of reports (a hang, counted in
simulation time rather than guessed from the wall clock).
"""

from __future__ import annotations

from mavlayer.clock import LOCKSTEP_MAX_JUMP_MS, SystemClock
from mavlayer.geodesy import Home
from mavlayer.udp import UdpEndpoint
from sim_vehicle.traffic import TrafficSource, parse_track
from tools.fuzz.frames import GCS_COMPID, GCS_SYSID, TRAFFIC_SYSID
from tools.fuzz.link_target import LinkTarget
from tools.fuzz.templates import Profile

HOME = Home(47.397742, 8.545594, 488.0)
"""The vehicles' default home (PX4 SITL's)."""


class TrafficTarget:
    """``TrafficSource.handle`` -> ``serve_step``, and a link's ADS-B decode, alternately."""

    def __init__(self) -> None:
        self.profile = Profile(
            TRAFFIC_SYSID, GCS_SYSID, GCS_COMPID, ("adsb", "adsb", "adsb", "system_time")
        )
        self._endpoint = UdpEndpoint("127.0.0.1", 0)
        self.source = TrafficSource(
            [parse_track("2070,368,-20,-5")], HOME, self._endpoint, wall=SystemClock()
        )
        self.link = LinkTarget(templates=("adsb",))
        self._n = 0
        self._bad = ""

    def feed(self, data: bytes) -> bool:
        """Odd inputs to the link, even ones to the traffic source."""
        self._n += 1
        if self._n % 2:
            return self.link.feed(data)
        before_ms = self.source.time_ms
        t_ms = self.source.handle(data)
        served = t_ms is not None and self.source.serve_step(t_ms)
        if self.source.time_ms - before_ms > LOCKSTEP_MAX_JUMP_MS:
            self._bad = f"one datagram moved the clock {before_ms} -> {self.source.time_ms} ms"
        return served

    def check(self) -> str | None:
        """The clock budget held, and the link's state stays finite."""
        return self._bad or self.link.check()

    def rejected(self) -> int:
        """Refused by the link, by the source's codec, or far-ahead step requests."""
        return int(self.link.rejected() + self.source.codec.stats.rejected + self.source.rejected)

    def close(self) -> None:
        """Close the link and the source's socket."""
        self.link.close()
        self._endpoint.close()
