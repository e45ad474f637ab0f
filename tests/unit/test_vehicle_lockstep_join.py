"""A fresh lockstep participant joins a running simulation at its first step request.

A restarted vehicle process receives SYSTEM_TIME(0, T) with T far ahead of its
own 0: it adopts T as its start (no physics for the gap); later requests keep
the 10 s jump limit of mavlayer.clock.lockstep_target_ok.
"""

from __future__ import annotations

import pytest

from mavlayer.clock import LOCKSTEP_MAX_JUMP_MS
from mavlayer.codec import MavlinkCodec
from sim_vehicle.dynamics.fleet import Fleet, InitialState, VehicleConfig
from sim_vehicle.endpoint.errors import EndpointError
from sim_vehicle.endpoint.host import VehicleHost
from sim_vehicle.endpoint.lockstep import LOCKSTEP_ADOPT_MAX_MS
from sim_vehicle.endpoint.param_protocol import params_for_config
from sim_vehicle.endpoint.vehicle_endpoint import VehicleIdentity

ADDR = ("127.0.0.1", 40000)
CONFIG = VehicleConfig()


def _host(adopt: bool = True) -> VehicleHost:
    fleet = Fleet(CONFIG, [InitialState(north_m=500.0, east_m=-200.0, heading_rad=0.3)])
    return VehicleHost(
        fleet,
        [VehicleIdentity(7, 47.0, 8.0, 400.0)],
        params=[params_for_config(CONFIG)],
        adopt_first_lockstep=adopt,
    )


def _step(host: VehicleHost, gcs: MavlinkCodec, t_ms: int) -> int | None:
    host.handle_datagram(gcs.encode(gcs.mav.system_time_encode(0, t_ms)), ADDR)
    return host.finish_lockstep()


def _done_times(host: VehicleHost) -> list[int]:
    rx = MavlinkCodec(255, 190)
    out = []
    for frame, _addr in host.endpoints[0].take_outbox():
        for msg in rx.decode(frame):
            if msg.get_type() == "SYSTEM_TIME" and msg.time_unix_usec == 0:
                out.append(int(msg.time_boot_ms))
    return out


def test_first_request_far_ahead_is_adopted_without_physics() -> None:
    host = _host()
    gcs = MavlinkCodec(255, 190)
    host.endpoints[0].take_outbox()
    t_join = 95_050  # 95 s into the run, far beyond the 10 s jump limit
    assert t_join > LOCKSTEP_MAX_JUMP_MS
    assert _step(host, gcs, t_join) == t_join
    assert host.time_ms == t_join and host.fleet.steps == 0  # no physics for the gap
    assert float(host.fleet.north_m[0]) == pytest.approx(500.0)
    assert _done_times(host) == [t_join]
    # the next ordinary step is flown, and telemetry carries the run's time
    assert _step(host, gcs, t_join + 50) == t_join + 50
    assert host.fleet.steps == 50 // host.dt_ms
    assert _done_times(host) == [t_join + 50]
    # later requests keep the jump limit
    assert _step(host, gcs, t_join + 50 + LOCKSTEP_MAX_JUMP_MS + 1000) is None
    assert host.endpoints[0].counters.lockstep_refused == 1
    assert host.time_ms == t_join + 50


def test_adoption_moves_schedules_along() -> None:
    host = _host()
    gcs = MavlinkCodec(255, 190)
    link = host.endpoints[0]
    _step(host, gcs, 60_000)
    assert link.next_heartbeat_ms >= 60_000
    assert all(s.next_ms >= 60_000 for s in link.streams.values() if s.interval_ms)
    # heartbeats keep their 1 Hz rate right after the join (not a burst of catch-up)
    rx = MavlinkCodec(255, 190)
    link.take_outbox()
    beats = 0
    for k in range(1, 41):  # 2 s
        _step(host, gcs, 60_000 + 50 * k)
        for frame, _ in link.take_outbox():
            beats += sum(m.get_type() == "HEARTBEAT" for m in rx.decode(frame))
    assert 0 < beats <= 3


def test_a_vehicle_that_started_at_zero_keeps_the_jump_limit() -> None:
    host = _host()
    gcs = MavlinkCodec(255, 190)
    assert _step(host, gcs, 0) == 0  # an ordinary run's first request
    assert _step(host, gcs, 3 * 3600 * 1000) is None
    assert host.endpoints[0].counters.lockstep_refused == 1 and host.time_ms == 0
    assert _step(host, gcs, 50) == 50 and host.fleet.steps == 50 // host.dt_ms


def test_library_default_refuses_and_absurd_times_are_never_adopted() -> None:
    gcs = MavlinkCodec(255, 190)
    host = _host(adopt=False)
    assert _step(host, gcs, 95_000) is None and host.time_ms == 0
    host = _host()
    assert _step(host, gcs, LOCKSTEP_ADOPT_MAX_MS + 1000) is None and host.time_ms == 0
    assert host.endpoints[0].counters.lockstep_refused == 1
    # a non-zero time_unix_usec (an ordinary GCS time message) never moves the clock
    host.handle_datagram(gcs.encode(gcs.mav.system_time_encode(1, 95_000)), ADDR)
    assert host.finish_lockstep() is None and host.time_ms == 0
    _step(host, gcs, 100)
    with pytest.raises(EndpointError):
        host.adopt_start_ms(200_000)
