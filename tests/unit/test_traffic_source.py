"""The traffic source as a library: no sockets, its wall clock passed in (no sleeps)."""

from __future__ import annotations

import logging
from typing import Any, cast

import pytest

from mavlayer.codec import MavlinkCodec
from mavlayer.geodesy import Home
from mavlayer.keyfile import SecretKey
from mavlayer.udp import UdpEndpoint
from sim_vehicle.launch import TrafficTrack
from sim_vehicle.traffic import TrafficSource

KEY = SecretKey(bytes(range(32)))


class _Wire:
    """Stands in for the UDP endpoint: keeps what would be broadcast."""

    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def send_all(self, data: bytes) -> None:
        self.sent.append(data)


class _HandClock:
    """A MonotonicClock moved by the test."""

    def __init__(self) -> None:
        self.now_s = 100.0

    def monotonic_s(self) -> float:
        return self.now_s


def _source(clock: _HandClock) -> TrafficSource:
    endpoint = cast(UdpEndpoint, _Wire())
    track = TrafficTrack(2070.0, 368.0, -20.0, -5.0)
    home = Home(47.397742, 8.545594, 488.0)
    return TrafficSource([track], home, endpoint, signing_key=KEY, lockstep=True, wall=clock)


def test_signing_warnings_are_rate_limited_on_the_clock_passed_in(
    caplog: pytest.LogCaptureFixture,
) -> None:
    clock = _HandClock()
    source = _source(clock)
    unsigned = MavlinkCodec(255, 190)
    step: Any = unsigned.mav.system_time_encode(0, 200)
    caplog.set_level(logging.WARNING, logger="sim_vehicle.traffic")
    for _ in range(3):
        assert source.handle(unsigned.encode(step)) is None  # refused: no lockstep step
    assert source.steps_refused == 3
    assert len(caplog.records) == 1, "one warning, then quiet within the interval"
    clock.now_s += 4.9
    source.handle(unsigned.encode(step))
    assert len(caplog.records) == 1
    clock.now_s += 0.2
    source.handle(unsigned.encode(step))
    assert len(caplog.records) == 2 and "step requests 5" in caplog.records[-1].getMessage()


def test_a_signed_step_request_is_served() -> None:
    source = _source(_HandClock())
    manager = MavlinkCodec(255, 190, timestamp_fn=lambda: 1)
    manager.setup_signing(KEY.reveal())
    t_ms = source.handle(manager.encode(manager.mav.system_time_encode(0, 400)))
    assert t_ms == 400 and source.serve_step(t_ms)
    assert source.time_ms == 400 and source.sent == 3  # reports at 0, 200 and 400 ms


def test_a_track_reported_late_is_silent_until_its_first_report_time() -> None:
    from sim_vehicle.launch import LaunchError, track_arg
    from sim_vehicle.traffic import parse_track

    late = TrafficTrack(0.0, 0.0, 10.0, 0.0, 0.0, 0xA00001, reported_from_s=40.0)
    assert parse_track(track_arg(late)) == late
    with pytest.raises(LaunchError, match="icao_address"):
        track_arg(TrafficTrack(0.0, 0.0, 1.0, 0.0, reported_from_s=1.0))
    home = Home(47.397742, 8.545594, 488.0)
    wire = _Wire()
    source = TrafficSource([late], home, cast(UdpEndpoint, wire), lockstep=True, wall=_HandClock())
    source.advance_to_ms(39_800)
    assert source.sent == 0  # reports due every 200 ms, none before 40 s
    source.advance_to_ms(40_400)
    assert source.sent == 3  # 40.0, 40.2, 40.4 s
