"""The supervisor builds what someone subscribes to: zenoh's matching status, real sessions.

A manager's bus asks, per publish period, whether anyone subscribes to each
vehicle's state and to the formation (``FleetBus.state_wanted``,
``formation_wanted``); with nobody watching it builds no payloads. Here a
client session connects to a bus listening on port 0 (read back), subscribes
to one vehicle's key, then to the whole fleet, and undeclares: the answers
follow within a bounded wait, and what is wanted arrives.
"""

from __future__ import annotations

import json
import queue
from collections.abc import Callable

import pytest
from bus_publisher import state

from mavform.supervision.bus import BusConfig, FleetBus, connecting, open_session
from mavlayer.clock import wall_s, wall_sleep_s

pytestmark = pytest.mark.timeout(60)


def _until(condition: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    """Poll ``condition`` every 10 ms until it holds or ``timeout_s`` passes (wall time)."""
    deadline = wall_s() + timeout_s
    while not condition():
        if wall_s() >= deadline:
            return False
        wall_sleep_s(0.01)
    return True


def test_a_state_is_wanted_while_a_subscriber_in_another_session_matches_it() -> None:
    bus = FleetBus("watched", BusConfig(listen=("tcp/127.0.0.1:0",), admin_space=True))
    try:
        (where,) = bus.endpoints
        assert not bus.state_wanted(7) and not bus.formation_wanted()
        session = open_session(connecting([where], connect_wait_s=10.0))
        try:
            received: queue.Queue[dict[str, object]] = queue.Queue()
            one = session.declare_subscriber(
                "mavform/watched/vehicle/7/state",
                lambda s: received.put(json.loads(s.payload.to_bytes())),
            )
            assert _until(lambda: bus.state_wanted(7))
            assert not bus.state_wanted(8) and not bus.formation_wanted()
            every = session.declare_subscriber("mavform/watched/**", lambda s: None)
            assert _until(lambda: bus.formation_wanted() and bus.state_wanted(8))
            every.undeclare()
            assert _until(lambda: not bus.formation_wanted() and not bus.state_wanted(8))
            assert bus.state_wanted(7)
            bus.publish_state(7, state(7, 1.0, fault=False))  # what is wanted arrives
            got = received.get(timeout=10.0)
            assert got["sysid"] == 7 and got["t_s"] == 1.0
            one.undeclare()
            assert _until(lambda: not bus.state_wanted(7))
        finally:
            session.close()
    finally:
        bus.close()
    assert not bus.state_wanted(7) and not bus.formation_wanted()  # closed: nothing wanted
