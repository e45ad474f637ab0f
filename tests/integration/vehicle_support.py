"""Helpers for integration tests that need a sim-vehicle: the process and a MAVLink client.

They live in the pytest plugin users get (:mod:`mavform.testing`):
:func:`start_sim_vehicle` starts ``python -m sim_vehicle.cli --listen 127.0.0.1:0 ...``
and reads the "listening on" line to learn the port; :class:`MavClient` is a
GCS-like MAVLink 2 endpoint (sysid 255, compid 190) on its own loopback UDP
port with bounded waits. The fixtures in ``conftest.py`` wrap both so that
every process and socket is cleaned up.
"""

from __future__ import annotations

from mavform.testing.client import MavClient, Message
from mavform.testing.vehicles import START_TIMEOUT_S, STOP_TIMEOUT_S, start_sim_vehicle
from mavform.testing.vehicles import SitlVehicle as VehicleProcess

__all__ = [
    "START_TIMEOUT_S",
    "STOP_TIMEOUT_S",
    "MavClient",
    "Message",
    "VehicleProcess",
    "start_sim_vehicle",
]
