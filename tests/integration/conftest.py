"""Shared integration fixtures: a real ``sim-vehicle`` process and a pymavlink-codec client.

``sim_vehicle`` is a factory fixture: ``proc = sim_vehicle("--sysid", "1")``
starts a vehicle on a free loopback port (see ``vehicle_support.py``) and
stops every process it started at teardown (SIGTERM, then SIGKILL).
``mav_client`` is a factory of :class:`vehicle_support.MavClient`; every
client socket is closed at teardown. Import the helpers themselves with
``from vehicle_support import MavClient, start_sim_vehicle``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest
from vehicle_support import START_TIMEOUT_S, MavClient, VehicleProcess, start_sim_vehicle

from mavlayer.udp import Address


@pytest.fixture
def sim_vehicle() -> Iterator[Callable[..., VehicleProcess]]:
    """Factory: start sim-vehicle processes; all are stopped at teardown."""
    started: list[VehicleProcess] = []

    def start(*args: str, timeout_s: float = START_TIMEOUT_S) -> VehicleProcess:
        vp = start_sim_vehicle(*args, timeout_s=timeout_s)
        started.append(vp)
        return vp

    try:
        yield start
    finally:
        for vp in started:
            vp.stop()
            for pipe in (vp.proc.stdout, vp.proc.stderr):
                if pipe is not None:
                    pipe.close()


@pytest.fixture
def mav_client() -> Iterator[Callable[..., MavClient]]:
    """Factory of MavClient; every client is closed at teardown."""
    clients: list[MavClient] = []

    def make(target: Address | None = None, **kwargs: object) -> MavClient:
        client = MavClient(target, **kwargs)  # type: ignore[arg-type]
        clients.append(client)
        return client

    try:
        yield make
    finally:
        for client in clients:
            client.close()
