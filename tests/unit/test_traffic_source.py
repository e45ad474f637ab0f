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


class _QuietWire(_Wire):
    """A socket that hears ``heard`` datagrams, one per receive, then nothing; each
    receive moves the hand clock by its timeout (the wait it stands for)."""

    def __init__(self, clock: _WallHand, heard: int) -> None:
        super().__init__()
        self.clock, self.heard, self.receives = clock, heard, 0

    def receive(self, timeout_s: float) -> list[tuple[bytes, Any]]:
        self.receives += 1
        self.clock.t_s += timeout_s
        if self.heard > 0:
            self.heard -= 1
            return [(b"\xfd", ("127.0.0.1", 1))]  # not a frame: counted, ignored
        return []


class _WallHand:
    """A WallClock moved by the wire."""

    def __init__(self) -> None:
        self.t_s = 0.0

    def now_s(self) -> float:
        return self.t_s


@pytest.mark.parametrize("heard", [0, 30])
def test_a_real_time_source_ends_after_its_idle_timeout_without_datagrams(heard: int) -> None:
    clock = _WallHand()
    wire = _QuietWire(clock, heard)
    track = TrafficTrack(2070.0, 368.0, -20.0, -5.0)
    home = Home(47.397742, 8.545594, 488.0)
    source = TrafficSource([track], home, cast(UdpEndpoint, wire), wall=_HandClock())
    source.run_realtime(clock, duration_s=100.0, idle_timeout_s=2.0)
    step_s = source.step_ms * 1e-3
    # the last datagram at heard steps, then just over 2 s of silence (not the 100 s)
    assert clock.t_s == pytest.approx(heard * step_s + 2.0, abs=2.0 * step_s)
    assert wire.sent  # it reported while it ran


def test_a_real_time_source_without_an_idle_timeout_runs_its_duration() -> None:
    clock = _WallHand()
    wire = _QuietWire(clock, 0)
    track = TrafficTrack(2070.0, 368.0, -20.0, -5.0)
    home = Home(47.397742, 8.545594, 488.0)
    source = TrafficSource([track], home, cast(UdpEndpoint, wire), wall=_HandClock())
    source.run_realtime(clock, duration_s=10.0)
    assert clock.t_s >= 10.0
