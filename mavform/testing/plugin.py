"""The pytest plugin of mavform (registered as ``pytest11`` entry point ``mavform``).

Installed with mavform, so a test file in any project gets these fixtures
(docs/testing-plugin.md); everything a fixture starts is stopped at the end
of the test, pass or fail:

- ``mavform_vehicle(sysid=1, *, lockstep=False, faults=(), signing_key_file=None, ...)``:
  one simulated UAV on a free loopback port -> :class:`~mavform.testing.vehicles.SitlVehicle`;
- ``mavform_fleet(scenario, *, lockstep=True, vehicles_per_process=1, ...)``: a
  scenario's fleet and traffic source -> :class:`~mavform.testing.vehicles.SitlFleet`;
- ``mavform_client(target=None, **kwargs)``: a GCS-like MAVLink 2 client with
  bounded waits -> :class:`~mavform.testing.client.MavClient`;
- ``mavform_run(scenario, *, mode="inprocess", law=None, params=None, duration_s=None, ...)``:
  fly a scenario -> :class:`~mavform.testing.runs.RunRecord` (metrics and time series);
- ``mavform_signing_key``: a fresh MAVLink 2 signing key file (mode 600), its path.

The assertions are plain functions: ``from mavform.testing import
assert_separation_kept, assert_in_slot, assert_fault_recovered``. The
modules behind the fixtures are imported when a fixture is first used, so
the plugin costs nothing to test sessions that do not use it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:
    from mavform.testing.client import MavClient
    from mavform.testing.runs import RunRecord
    from mavform.testing.vehicles import SitlFleet, SitlVehicle


@pytest.fixture
def mavform_vehicle() -> Iterator[Callable[..., SitlVehicle]]:
    """Factory: ``mavform_vehicle(sysid=1, lockstep=False, faults=(...))``; stopped at the end."""
    from mavform.testing.vehicles import start_vehicle

    started: list[SitlVehicle] = []

    def start(sysid: int = 1, **kwargs: Any) -> SitlVehicle:
        vehicle = start_vehicle(sysid, **kwargs)
        started.append(vehicle)
        return vehicle

    try:
        yield start
    finally:
        for vehicle in started:
            vehicle.close()


@pytest.fixture
def mavform_fleet(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Callable[..., SitlFleet]]:
    """Factory: ``mavform_fleet("paper-s1", lockstep=True)``; every process stopped at the end."""
    from mavform.scenario.loader import Scenario, load_scenario
    from mavform.testing.vehicles import start_fleet

    started: list[SitlFleet] = []

    def start(scenario: str | Path | Scenario, **kwargs: Any) -> SitlFleet:
        s = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        fleet = start_fleet(s, tmp_path_factory.mktemp("mavform-fleet"), **kwargs)
        started.append(fleet)
        return fleet

    try:
        yield start
    finally:
        for fleet in started:
            fleet.stop()


@pytest.fixture
def mavform_client() -> Iterator[Callable[..., MavClient]]:
    """Factory: ``mavform_client(vehicle.address)``; every client closed at the end."""
    from mavform.testing.client import MavClient

    clients: list[MavClient] = []

    def make(target: tuple[str, int] | None = None, **kwargs: Any) -> MavClient:
        client = MavClient(target, **kwargs)
        clients.append(client)
        return client

    try:
        yield make
    finally:
        for client in clients:
            client.close()


@pytest.fixture
def mavform_run(tmp_path_factory: pytest.TempPathFactory) -> Callable[..., RunRecord]:
    """Factory: ``mavform_run("paper-s1", law="mine:Law", mode="inprocess")`` -> RunRecord.

    End-to-end runs (``mode="e2e"``) write their run directory under the
    test's temporary directory; every process they start is stopped before
    the call returns.
    """
    from mavform.scenario.loader import Scenario
    from mavform.testing.runs import fly

    def run(scenario: str | Path | Scenario, **kwargs: Any) -> RunRecord:
        if kwargs.get("mode", "inprocess") == "e2e" and kwargs.get("out_dir") is None:
            kwargs["out_dir"] = tmp_path_factory.mktemp("mavform-run") / "run"
        return fly(scenario, **kwargs)

    return run


@pytest.fixture
def mavform_signing_key(tmp_path: Path) -> Path:
    """A fresh MAVLink 2 signing key file (64 hex characters, mode 600): its path."""
    from mavlayer.keyfile import generate_key_file

    path = tmp_path / "mavform-signing.key"
    generate_key_file(path)
    return path
