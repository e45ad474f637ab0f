"""Unsolicited status reports: a vehicle's departure or crash and the frames signing refused.

A vehicle the fleet latches as departed (outside its linear model's
envelope) says so once: STATUSTEXT CRITICAL :data:`mavlayer.profile.DEPARTED_TEXT`,
then a SYS_STATUS with the unhealthy bits. A nonlinear airframe that reaches
the ground (latched crashed, and departed with it) says
:data:`mavlayer.profile.CRASHED_TEXT` once, EMERGENCY, after that. Frames refused by MAVLink 2
signing are summed up in a rate-limited STATUSTEXT
(:data:`mavlayer.profile.SIGNING_TEXT_PREFIX`, counts by kind), at most one
per :data:`SIGNING_TEXT_INTERVAL_MS` of simulation time
(docs/mavlink-profile.md). Pure: simulation time only.
"""

from __future__ import annotations

from collections.abc import Sequence

from pymavlink.dialects.v20 import common as mavlink2

from mavlayer.profile import CRASHED_TEXT, DEPARTED_TEXT, SIGNING_TEXT_PREFIX
from sim_vehicle.endpoint.ports import HostView
from sim_vehicle.endpoint.streams import Streams
from sim_vehicle.endpoint.vehicle_endpoint import VehicleEndpoint

SIGNING_TEXT_INTERVAL_MS = 5000
"""At most one STATUSTEXT about refused signatures per this much simulation time."""


class StatusReports:
    """Announces departures and signing refusals for every hosted vehicle."""

    def __init__(
        self, host: HostView, endpoints: Sequence[VehicleEndpoint], streams: Streams
    ) -> None:
        self._host = host
        self._endpoints = endpoints
        self._streams = streams

    def check_departures(self) -> None:
        """Announce a newly latched departure: STATUSTEXT CRITICAL, then SYS_STATUS.

        Checked once per :meth:`~sim_vehicle.endpoint.host.VehicleHost.step_to_ms`
        (one lockstep tick, one real-time loop), not per inner step: the
        latch keeps it, so nothing is missed.
        """
        departed = self._host.fleet.departed
        if not departed.any():
            return
        crashed = self._host.fleet.crashed
        for ep in self._endpoints:
            if departed[ep.index] and not ep.counters.departures:
                ep.counters.departures = 1
                ep.send_text(mavlink2.MAV_SEVERITY_CRITICAL, DEPARTED_TEXT)
                fields = self._streams.build_fields(ep, mavlink2.MAVLINK_MSG_ID_SYS_STATUS)
                if fields is not None:
                    ep.send_fields(fields)
            if crashed[ep.index] and not ep.counters.crashes:
                ep.counters.crashes = 1
                ep.send_text(mavlink2.MAV_SEVERITY_EMERGENCY, CRASHED_TEXT)

    def report_signing_due(self) -> None:
        """Send the signing report of every vehicle that has one due (rate permitting)."""
        for ep in self._endpoints:
            if ep.signing_report_due:
                self.report_signing(ep)

    def report_signing(self, ep: VehicleEndpoint) -> None:
        """A rate-limited STATUSTEXT with the signing refusals so far, by kind."""
        now_ms = self._host.time_ms
        if now_ms - ep.last_signing_text_ms < SIGNING_TEXT_INTERVAL_MS:
            return  # stays due; sent once the interval has passed
        ep.last_signing_text_ms = now_ms
        ep.signing_report_due = False
        s = ep.codec.stats
        counts = f"unsigned {s.unsigned_rejected} bad {s.bad_signature} replay {s.replayed}"
        text = f"{SIGNING_TEXT_PREFIX}: {counts}"
        ep.send_text(mavlink2.MAV_SEVERITY_WARNING, text)
