"""A second run whose bus port is taken listens on a free loopback port and says which.

Before, a second ``mavform run`` on the default port ran with its bus off.
Here the first bus listens on port 0 and the port P it got is read back
(never 7447, which a real run may hold); a second one asked for P with
``fallback`` listens on another port, read back from its admin space, and a
subscriber that connects there receives what it publishes.
"""

from __future__ import annotations

import json
import queue
import re

import pytest

from mavform.supervision.bus import (
    BusConfig,
    BusError,
    FleetBus,
    connecting,
    open_fleet_bus,
    open_listening_session,
    open_session,
)


def test_taken_port_falls_back_to_a_free_one_that_a_subscriber_reaches() -> None:
    first = FleetBus("first", BusConfig(listen=("tcp/127.0.0.1:0",), admin_space=True))
    (taken,) = first.endpoints  # the port it really got, held while the test runs
    try:
        with pytest.raises(BusError):
            FleetBus("second", BusConfig(listen=(taken,)))
        second = open_fleet_bus("second", BusConfig(listen=(taken,)), fallback=True)
        try:
            (where,) = second.endpoints
            m = re.fullmatch(r"tcp/127\.0\.0\.1:(\d+)", where)
            assert m is not None and int(m.group(1)) > 0 and where != taken
            assert first.endpoints == (taken,)
            received: queue.Queue[dict[str, object]] = queue.Queue()
            session = open_session(connecting([where], connect_wait_s=10.0))
            try:
                sub = session.declare_subscriber(
                    "mavform/second/events",
                    lambda s: received.put(json.loads(s.payload.to_bytes())),
                )
                # Publish until the subscriber sees one (bounded), rather than once after a sleep.
                got = None
                for k in range(100):
                    second.publish_event(
                        {
                            "t_s": float(k),
                            "kind": "note",
                            "sysid": None,
                            "detail": "hello",
                            "data": {},
                        }
                    )
                    try:
                        got = received.get(timeout=0.1)
                        break
                    except queue.Empty:
                        continue
                assert got is not None and got["detail"] == "hello"
                sub.undeclare()
            finally:
                session.close()
        finally:
            second.close()
    finally:
        first.close()


def test_without_fallback_a_taken_port_is_an_error() -> None:
    first = FleetBus("first", BusConfig(listen=("tcp/127.0.0.1:0",), admin_space=True))
    (taken,) = first.endpoints  # the port it really got, held while the test runs
    try:
        with pytest.raises(BusError):
            open_fleet_bus("second", BusConfig(listen=(taken,)))
    finally:
        first.close()


def test_listening_session_reports_the_port_it_got_and_a_client_reaches_it() -> None:
    session, endpoint = open_listening_session()
    try:
        assert re.fullmatch(r"tcp/127\.0\.0\.1:[1-9][0-9]*", endpoint), endpoint
        got: queue.Queue[bytes] = queue.Queue()
        client = open_session(connecting([endpoint]))
        try:
            sub = client.declare_subscriber("probe/x", lambda s: got.put(s.payload.to_bytes()))
            for _ in range(100):  # bounded: until the subscription has reached the publisher
                session.put("probe/x", b"ping")
                try:
                    assert got.get(timeout=0.1) == b"ping"
                    break
                except queue.Empty:
                    continue
            else:
                raise AssertionError("the client never received from the listening session")
            sub.undeclare()
        finally:
            client.close()
    finally:
        session.close()
