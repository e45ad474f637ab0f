"""The traffic source inside a vehicle host, stepped over the host channel (lockstep).

``sim-vehicle --lockstep --channel --traffic TRACK ...`` flies the scenario's
obstacles in the host process instead of a traffic-source process of their
own. It is the same :class:`sim_vehicle.traffic.TrafficSource` (sysid 254,
its HEARTBEAT, ADSB_VEHICLE reports and "done at T", signed as the host's
vehicles are), with two ways out:

- its own UDP socket (``traffic listening on HOST:PORT``, after the
  vehicles' lines), for any client, as the separate source's;
- the host channel, for the run's manager: a block for sysid 254 in the
  tick's channel datagram each way (:mod:`mavlayer.channel`), after the
  vehicles' blocks. Each block is what the separate source would have sent
  the manager in that step, its frames in order, concatenated as a
  vehicle's datagrams are (at most :data:`DATAGRAM_BYTES` a block).

A step of the traffic then costs no process switch and no datagram of its
own each way: it rides the vehicles' (docs/lockstep.md, "The host channel").
"""

from __future__ import annotations

from mavlayer.profile import TRAFFIC_SYSID
from mavlayer.udp import UdpEndpoint
from sim_vehicle.endpoint.vehicle_endpoint import join_frames
from sim_vehicle.traffic import TrafficSource

DATAGRAM_BYTES = 1400
"""A channel block of the traffic is closed before it would exceed this (as a vehicle's)."""


class ChannelTee:
    """Where the hosted source's frames go: its socket's peers, and queued for the channel."""

    def __init__(self, sock: UdpEndpoint) -> None:
        self.sock = sock
        self.channel_peer = False
        """The channel's peer spoke to the traffic (its frames are queued for it from then)."""
        self.frames: list[bytes] = []

    def send_all(self, data: bytes) -> int:
        """Send ``data`` to every peer of the socket, and queue it for the channel's peer."""
        sent = self.sock.send_all(data)
        if self.channel_peer:
            self.frames.append(data)
            sent += 1
        return sent


class HostedTraffic:
    """A :class:`TrafficSource` served by the host's lockstep loop (module docstring)."""

    def __init__(self, source: TrafficSource, tee: ChannelTee) -> None:
        self.source = source
        self._tee = tee

    @property
    def sock(self) -> UdpEndpoint:
        """The traffic's own socket."""
        return self._tee.sock

    def handle_channel(self, data: bytes) -> None:
        """A block for sysid 254 from the channel's peer (a step request, a HEARTBEAT)."""
        self._tee.channel_peer = True
        self._serve(data)

    def handle_socket(self) -> int:
        """Serve every datagram waiting on the traffic's own socket; returns how many."""
        got = self._tee.sock.receive_ready()
        for data, _addr in got:
            self._serve(data)
        return len(got)

    def _serve(self, data: bytes) -> None:
        t_ms = self.source.handle(data)
        if t_ms is not None:
            self.source.serve_step(t_ms)

    def take_blocks(self) -> list[tuple[int, bytes]]:
        """The queued frames for the channel as (254, datagram) blocks, in order; drained."""
        frames = self._tee.frames
        blocks = [(TRAFFIC_SYSID, datagram) for datagram in join_frames(frames, DATAGRAM_BYTES)]
        frames.clear()
        return blocks
