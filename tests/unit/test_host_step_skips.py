"""The host's skipped per-vehicle loops change nothing: a tick stepped whole equals its steps.

Within one ``step_to_ms`` the host skips the vehicles' checks (timed faults,
housekeeping, the dialect's setpoint timeout and navigation) and the telemetry
scan on the inner steps before the earliest time one of them can act. Each
call starts by looking at every vehicle, so a host stepped one inner step per
call never skips: two hosts given the same datagrams, one stepped a 70 ms tick
per call and one 10 ms per call, must queue the same frames and fly the same
states. The run puts every kind of schedule inside a tick: a setpoint
timeout that expires mid-tick (LOITER at 1620 ms), RTL's navigation, a timed
fault at 2405 ms, a stream rate that is not a multiple of the tick, a
failsafe's HEARTBEAT. The times are off the housekeeping's 50 ms grid, so that
no schedule's loop hides a skip missed by another: each of the five lower
bounds made 10 ms late fails this test.
"""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mavlayer.codec import MavlinkCodec
from sim_vehicle.dynamics.fleet import Fleet, InitialState, VehicleConfig
from sim_vehicle.endpoint.host import VehicleHost
from sim_vehicle.endpoint.param_protocol import params_for_config
from sim_vehicle.endpoint.vehicle_endpoint import VehicleIdentity

ADDR = ("127.0.0.1", 40000)
CONFIG = VehicleConfig()
TICK_MS = 70  # not a multiple of the navigator's or the housekeeping's 50 ms
N = 3


def _host(autopilot: str) -> VehicleHost:
    fleet = Fleet(CONFIG, [InitialState(east_m=150.0 * i) for i in range(N)])
    host = VehicleHost(
        fleet,
        [VehicleIdentity(1 + i, 47.0, 8.0, 400.0) for i in range(N)],
        params=[params_for_config(CONFIG, autopilot=autopilot) for _ in range(N)],
        autopilot=autopilot,
    )
    host.failures.schedule(2, 2, 5.0, 2.405)  # aileron stuck at 5 deg, mid-tick
    return host


def _datagrams(k: int, codecs: list[MavlinkCodec], autopilot: str) -> list[bytes]:
    """What each vehicle receives before tick ``k`` (the same for both hosts)."""
    t_ms = k * TICK_MS
    out = []
    for v, c in enumerate(codecs):
        m, sysid = c.mav, v + 1
        frames = []
        if not (v == 0 and 20 <= k < 40):  # vehicle 1's setpoints stop for a second
            frames.append(
                c.encode(
                    m.set_position_target_local_ned_encode(
                        t_ms, sysid, 1, 8, 1479, 0, 0, 0, 11.0 + v, 0, 0, 0, 0, 0, 0, 0.03 * v
                    )
                )
            )
        if k == 1:
            frames.append(c.encode(m.command_long_encode(sysid, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)))
            mode = 6 if autopilot == "px4" else 15  # OFFBOARD / GUIDED
            frames.append(c.encode(m.command_long_encode(sysid, 1, 176, 0, 1, mode, 0, 0, 0, 0, 0)))
            frames.append(c.encode(m.param_set_encode(sysid, 1, b"COM_OF_LOSS_T", 0.35, 9)))
            frames.append(c.encode(m.param_set_encode(sysid, 1, b"SR_ATT_HZ", 7.0, 9)))
        if v == 1 and k == 50:
            rtl = mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH
            frames.append(c.encode(m.command_long_encode(sysid, 1, rtl, 0, 0, 0, 0, 0, 0, 0, 0)))
        out.append(b"".join(frames))
    return out


def _fly(autopilot: str, per_call_ms: int) -> tuple[list[list[bytes]], np.ndarray, list[str]]:
    host = _host(autopilot)
    codecs = [MavlinkCodec(255, 190) for _ in range(N)]
    frames: list[list[bytes]] = []
    for k in range(1, 61):
        for v, datagram in enumerate(_datagrams(k, codecs, autopilot)):
            host.handle_datagram(datagram, ADDR, vehicle=v)
        for t_ms in range(host.time_ms + per_call_ms, k * TICK_MS + 1, per_call_ms):
            host.step_to_ms(t_ms)
        frames.append([f for ep in host.endpoints for f, _addr in ep.take_outbox()])
    f = host.fleet
    states = np.stack([f.north_m, f.east_m, f.heading_rad, f.airspeed_mps, f.bank_rad])
    return frames, states, [str(ep.mode) for ep in host.endpoints]


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_a_tick_stepped_whole_equals_its_inner_steps_one_by_one(autopilot: str) -> None:
    whole, whole_states, whole_modes = _fly(autopilot, TICK_MS)
    one_by_one, states, modes = _fly(autopilot, 10)
    assert whole_modes == modes
    assert np.array_equal(whole_states, states)
    for k, (a, b) in enumerate(zip(whole, one_by_one, strict=True)):
        assert a == b, f"tick {k + 1}: the frames differ"
    if autopilot == "px4":  # the schedules the skip must honour were exercised
        texts = b"".join(f for tick in whole for f in tick)
        assert b"Failsafe: offboard lost" in texts
        assert b"stuck" in texts
        assert "LOITER" in whole_modes[0] and "RTL" in whole_modes[1]
