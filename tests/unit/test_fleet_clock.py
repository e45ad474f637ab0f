"""The fleet clock, the SITL speedup governor and the ArduPlane pre-flight, without processes.

Sessions are fed hand-made SYSTEM_TIME frames, the wall clock is a plain
object moved by hand (no sleep), and the pre-flight is driven with the
messages ArduPlane SITL sends on the way up (measured order).
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

from mavform.link.session import SessionConfig, VehicleSession
from mavform.running.ardupilot_sitl import (
    WP_LOITER_RAD_M,
    Preflight,
    SpeedupGovernor,
    Stage,
)
from mavform.running.fleet_clock import FleetClock
from mavlayer.codec import MavlinkCodec
from mavlayer.geodesy import Home, LocalFrame
from mavlayer.modes import PlaneMode

HOME = Home(-35.363261, 149.16523, 584.0)


class Wall:
    def __init__(self) -> None:
        self.t = 100.0

    def monotonic_s(self) -> float:
        return self.t


def _sessions() -> tuple[dict[int, VehicleSession], dict[int, MavlinkCodec]]:
    sessions = {s: VehicleSession(SessionConfig(s, HOME), lambda _d: True) for s in (1, 2)}
    return sessions, {s: MavlinkCodec(s, 1) for s in sessions}


def _time(session: VehicleSession, codec: MavlinkCodec, ms: int) -> None:
    session.receive_datagram(codec.encode(mavlink2.MAVLink_system_time_message(123, ms)), 0.0)


def test_fleet_time_is_the_slowest_vehicles_and_a_dead_one_is_dropped() -> None:
    wall = Wall()
    sessions, codecs = _sessions()
    clock = FleetClock(sessions, wall)
    assert clock.unsynced() == [1, 2]
    _time(sessions[1], codecs[1], 50_000)  # booted long ago
    _time(sessions[2], codecs[2], 7_000)
    clock.sync()
    assert clock.now_s() == 0.0
    _time(sessions[1], codecs[1], 51_000)
    _time(sessions[2], codecs[2], 7_400)
    wall.t += 0.1
    assert math.isclose(clock.now_s(), 0.4)  # vehicle 2 is behind: the fleet waits for it
    assert math.isclose(clock.ahead_s(1), 0.6) and clock.ahead_s(2) == 0.0
    assert math.isclose(clock.spread_s(), 0.6)
    # Vehicle 2 goes silent: after 3 s of wall time it no longer holds the fleet back.
    wall.t += 3.5
    _time(sessions[1], codecs[1], 52_000)
    assert math.isclose(clock.now_s(), 2.0)
    assert not clock.stalled()
    wall.t += 11.0
    assert clock.stalled()  # nobody's clock moved for 10 s of wall time


def _position(session: VehicleSession, codec: MavlinkCodec, ms: int, vx_cmps: int) -> None:
    lat, lon = round(HOME.lat_deg * 1e7), round(HOME.lon_deg * 1e7)
    gpos = mavlink2.MAVLink_global_position_int_message(
        ms, lat, lon, 684_000, 100_000, vx_cmps, 0, 0, 0
    )
    attitude = mavlink2.MAVLink_attitude_message(ms, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0)
    session.receive_datagram(codec.encode(gpos) + codec.encode(attitude), 0.0)


def test_a_position_received_before_the_sync_is_timed_on_the_fleet_clock() -> None:
    # ArduPlane SITL is handed over minutes after its boot: the state the first tick reads
    # (no GLOBAL_POSITION_INT since the sync) must be "now" on the fleet clock, not minutes
    # ago, or the manager dead-reckons it minutes back along its arc (a heading 130 deg
    # off, and the protected law's leader turned to it: docs/porting.md).
    wall = Wall()
    sessions, codecs = _sessions()
    clock = FleetClock(sessions, wall)
    for sid, session in sessions.items():
        _position(session, codecs[sid], 264_950, 2200)
        _time(session, codecs[sid], 265_000)
    clock.sync()
    for sid, session in sessions.items():
        state = session.telemetry.state
        assert state is not None
        assert math.isclose(state.time_s, -0.05, abs_tol=1e-9), (sid, state.time_s)
        _position(session, codecs[sid], 265_100, 2200)  # and the next one as before
        state = session.telemetry.state
        assert state is not None and math.isclose(state.time_s, 0.1, abs_tol=1e-9)


def test_governor_slows_the_instance_that_runs_ahead() -> None:
    wall = Wall()
    sessions, codecs = _sessions()
    sent: dict[int, list[bytes]] = {1: [], 2: []}
    for sid, session in sessions.items():
        session.outbox._send = sent[sid].append  # type: ignore[assignment]
    clock = FleetClock(sessions, wall)
    for sid in sessions:
        _time(sessions[sid], codecs[sid], 1000)
    clock.sync()
    governor = SpeedupGovernor(5.0)
    assert governor.target(0.0) == 5.0 and governor.target(10.0) == 0.5
    _time(sessions[1], codecs[1], 1400)  # 0.4 s ahead of vehicle 2
    _time(sessions[2], codecs[2], 1000)
    governor(clock, sessions)
    for session in sessions.values():
        session.flush()
    reader = MavlinkCodec(255, 190)
    sets = [m for d in sent[1] for m in reader.decode(d) if m.get_type() == "PARAM_SET"]
    assert [(m.param_id, round(m.param_value, 2)) for m in sets] == [("SIM_SPEEDUP", 1.0)]
    assert not sent[2] and governor.changes == 1


def test_preflight_walks_arduplane_from_power_on_to_its_start_circle() -> None:
    frame = LocalFrame(HOME.lat_deg, HOME.lon_deg, HOME.alt_m)
    plan = Preflight(2, -220.0, 220.0, 100.0, frame, heading_deg=0.0)
    sitl = MavlinkCodec(2, 1)

    def tell(msg: mavlink2.MAVLink_message) -> None:
        (decoded,) = MavlinkCodec(255, 190).decode(sitl.encode(msg))
        plan.on_message(decoded)

    def at(t_s: float) -> list[str]:
        tell(mavlink2.MAVLink_system_time_message(0, round(t_s * 1000)))
        return [f"{m.get_type()}:{getattr(m, 'command', '')}" for m in plan.actions()]

    def heartbeat(mode: PlaneMode, armed: bool) -> None:
        base = 1 | (mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        tell(mavlink2.MAVLink_heartbeat_message(1, 3, base, int(mode), 4, 3))

    def position(north: float, east: float, rel_alt: float, vn: float = 22.0) -> None:
        lat, lon, alt = (float(v) for v in frame.to_geodetic(north, east, -rel_alt))
        tell(
            mavlink2.MAVLink_global_position_int_message(
                0,
                round(lat * 1e7),
                round(lon * 1e7),
                round(alt * 1e3),
                round(rel_alt * 1e3),
                round(vn * 100),
                0,
                0,
                0,
            )
        )

    assert [m.get_type() for m in plan.first_messages()].count("COMMAND_LONG") == 3
    heartbeat(PlaneMode.INITIALISING, False)
    assert at(1.0) == [] and plan.stage is Stage.GPS
    tell(mavlink2.MAVLink_gps_raw_int_message(0, 6, 0, 0, 0, 0, 0, 0, 0, 10))
    assert at(8.0) == ["COMMAND_LONG:176"]  # TAKEOFF
    heartbeat(PlaneMode.TAKEOFF, False)
    assert at(8.5) == ["COMMAND_LONG:400"]  # arm
    assert at(9.0) == []  # retried every 2 s only
    assert at(10.6) == ["COMMAND_LONG:400"]
    heartbeat(PlaneMode.TAKEOFF, True)
    position(-220.0, -220.0, 50.0)
    assert at(20.0) == [] and plan.stage is Stage.CLIMB
    position(-220.0, -220.0, 85.0)
    assert at(30.0) == ["COMMAND_LONG:176"]  # GUIDED
    heartbeat(PlaneMode.GUIDED, True)
    assert at(30.1) == ["COMMAND_INT:192"]  # DO_REPOSITION
    tell(mavlink2.MAVLink_command_ack_message(192, 0, 0, 0, 255, 190))
    assert at(31.0) == [] and plan.stage is Stage.ARRIVE
    cn, ce = plan.centre_m
    assert (cn, ce) == (-220.0, 220.0 + WP_LOITER_RAD_M)  # the circle's west point: heading north
    position(-220.0, 220.0, 100.0)  # on the circle, at the start point, heading north
    at(60.0)
    assert plan.ready and plan.at_start
