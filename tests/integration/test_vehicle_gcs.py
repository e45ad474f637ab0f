"""A vehicle a ground station is at home with, over real UDP with a pymavlink client.

QGroundControl's start-up sequence against ``sim-vehicle`` (issue 14's table):
HEARTBEAT, AUTOPILOT_VERSION, the mission, fence and rally lists, TIMESYNC,
MAV_CMD_REQUEST_PROTOCOL_VERSION, GPS_RAW_INT, BATTERY_STATUS,
EXTENDED_SYS_STATE and the RTL button; mission upload (with a request left
unanswered, so the vehicle must ask again), download and clear of all three
plan types; AUTO flying an uploaded plan in lockstep and loitering at its end
(PX4) or returning home (ArduPlane); RTL flying home; the low-battery failsafe.
Waits are bounded, on messages or on simulation time.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as m
from pymavlink.generator.mavcrc import x25crc
from vehicle_support import MavClient, VehicleProcess, start_sim_vehicle

from mavlayer.geodesy import LocalFrame
from mavlayer.modes import FlightMode, PlaneMode

SYSID = 5
HOME = (47.397742, 8.545594, 488.0)
"""sim-vehicle's default home (PX4 SITL's)."""
FRAME = LocalFrame(*HOME)
TIMEOUT_S = 10.0
CUSTOM = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
TYPES = (m.MAV_MISSION_TYPE_MISSION, m.MAV_MISSION_TYPE_FENCE, m.MAV_MISSION_TYPE_RALLY)


@pytest.fixture(scope="module")
def vehicle() -> Iterator[VehicleProcess]:
    vp = start_sim_vehicle("--sysid", str(SYSID))
    try:
        yield vp
    finally:
        vp.stop()


@pytest.fixture
def client(vehicle: VehicleProcess) -> Iterator[MavClient]:
    c = MavClient(vehicle.address)
    try:
        c.heartbeat()
        c.wait_for("HEARTBEAT", TIMEOUT_S)
        yield c
    finally:
        c.close()


def item_int(
    kind: int, seq: int, north_m: float, east_m: float, command: int = m.MAV_CMD_NAV_WAYPOINT
) -> m.MAVLink_mission_item_int_message:
    lat, lon, _ = FRAME.to_geodetic(north_m, east_m, 0.0)
    p1 = 4.0 if command == m.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION else 0.0
    return m.MAVLink_mission_item_int_message(
        SYSID,
        1,
        seq,
        m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        command,
        0,
        1,
        p1,
        0.0,
        0.0,
        0.0,
        round(float(lat) * 1e7),
        round(float(lon) * 1e7),
        50.0,
        kind,
    )


def upload(client: MavClient, kind: int, items: list[m.MAVLink_message], skip_first: bool) -> int:
    """Upload ``items``; ``skip_first`` leaves the first request unanswered (a lost frame)."""
    client.send(client.mav.mission_count_encode(SYSID, 1, len(items), kind))
    if skip_first:
        first = client.wait_for("MISSION_REQUEST_INT", TIMEOUT_S, lambda r: r.seq == 0)
        assert first.mission_type == kind
    while True:
        msg = client.wait_for(
            "",
            TIMEOUT_S,
            lambda x: x.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"),
            any_type=True,
        )
        if msg.get_type() == "MISSION_ACK":
            assert msg.mission_type == kind
            return int(msg.type)
        client.send(items[msg.seq])


def download(client: MavClient, kind: int) -> list[m.MAVLink_message]:
    client.send(client.mav.mission_request_list_encode(SYSID, 1, kind))
    count = client.wait_for("MISSION_COUNT", TIMEOUT_S, lambda x: x.mission_type == kind)
    items = []
    for seq in range(count.count):
        client.send(client.mav.mission_request_int_encode(SYSID, 1, seq, kind))
        items.append(client.wait_for("MISSION_ITEM_INT", TIMEOUT_S, lambda x, s=seq: x.seq == s))
    client.send(client.mav.mission_ack_encode(SYSID, 1, m.MAV_MISSION_ACCEPTED, kind))
    return items


def protocol_version_frames(client: MavClient, timeout_s: float) -> list[tuple[int, int, int]]:
    """PROTOCOL_VERSION frames (id 300, not in pymavlink's common dialect) checked by hand."""
    found: list[tuple[int, int, int]] = []
    for data, _addr in client.udp.receive(timeout_s):
        k = 0
        while k + 12 <= len(data) and data[k] == 0xFD:
            length = data[k + 1]
            end = k + 10 + length + 2 + (13 if data[k + 2] & 1 else 0)
            msg_id = int.from_bytes(data[k + 7 : k + 10], "little")
            if msg_id == 300:
                payload = data[k + 10 : k + 10 + length] + bytes(22 - length)
                crc = x25crc(data[k + 1 : k + 10 + length])
                crc.accumulate(bytes([217]))
                assert crc.crc == struct.unpack("<H", data[k + 10 + length : k + 12 + length])[0]
                found.append(struct.unpack("<HHH", payload[:6]))
            k = end
    return found


def _in_mode(autopilot: str, name: str):  # type: ignore[no-untyped-def]
    """A HEARTBEAT condition: the vehicle reports mode ``name`` in its dialect."""
    if autopilot == "px4":
        return lambda x: FlightMode.from_custom_mode(x.custom_mode) is FlightMode[name]
    return lambda x: x.custom_mode == int(PlaneMode[name])


def startup_answers(client: MavClient, autopilot: str) -> None:
    """The table of issue 14, row by row, as QGroundControl asks at connect."""
    hb = client.wait_for("HEARTBEAT", TIMEOUT_S)
    expected = m.MAV_AUTOPILOT_PX4 if autopilot == "px4" else m.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.autopilot == expected
    ack = client.command(m.MAV_CMD_REQUEST_MESSAGE, m.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == m.MAV_RESULT_ACCEPTED
    version = client.wait_for("AUTOPILOT_VERSION", TIMEOUT_S)
    assert version.capabilities & m.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert version.capabilities & m.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    for kind in TYPES:  # QGroundControl asks for all three at connect
        client.send(client.mav.mission_request_list_encode(SYSID, 1, kind))
        count = client.wait_for("MISSION_COUNT", TIMEOUT_S, lambda x, k=kind: x.mission_type == k)
        home_item = autopilot == "ardupilot" and kind == m.MAV_MISSION_TYPE_MISSION
        assert count.count == (1 if home_item else 0) and count.target_system == 255
    client.send(client.mav.timesync_encode(0, 123_456_789))
    sync = client.wait_for("TIMESYNC", TIMEOUT_S)
    assert sync.ts1 == 123_456_789 and sync.tc1 > 0  # our simulation time, ns
    client.send(
        client.mav.command_long_encode(
            SYSID, 1, m.MAV_CMD_REQUEST_PROTOCOL_VERSION, 0, 1, 0, 0, 0, 0, 0, 0
        )
    )
    frames: list[tuple[int, int, int]] = []
    for _ in range(50):  # bounded: 50 short reads
        frames += protocol_version_frames(client, 0.1)
        if frames:
            break
    assert frames and frames[0] == (200, 100, 200)
    gps = client.wait_for("GPS_RAW_INT", TIMEOUT_S)
    assert gps.fix_type == m.GPS_FIX_TYPE_3D_FIX and gps.satellites_visible >= 6
    assert abs(gps.lat * 1e-7 - HOME[0]) < 0.01 and abs(gps.lon * 1e-7 - HOME[1]) < 0.01
    bat = client.wait_for("BATTERY_STATUS", TIMEOUT_S)
    assert 90 <= bat.battery_remaining <= 100 and 14_000 < sum(bat.voltages[:4]) < 17_000
    assert bat.current_battery > 0
    state = client.wait_for("EXTENDED_SYS_STATE", TIMEOUT_S)
    assert state.landed_state == m.MAV_LANDED_STATE_IN_AIR
    current = client.wait_for("MISSION_CURRENT", TIMEOUT_S)
    assert current.mission_state == m.MISSION_STATE_NO_MISSION
    ack = client.command(m.MAV_CMD_NAV_RETURN_TO_LAUNCH)  # the RTL button
    assert ack.result == m.MAV_RESULT_ACCEPTED
    client.wait_for("HEARTBEAT", TIMEOUT_S, _in_mode(autopilot, "RTL"))
    ack = client.command(m.MAV_CMD_NAV_LOITER_UNLIM)
    assert ack.result == m.MAV_RESULT_ACCEPTED
    client.wait_for("HEARTBEAT", TIMEOUT_S, _in_mode(autopilot, "LOITER"))


def test_gcs_startup_gets_every_answer(client: MavClient) -> None:
    startup_answers(client, "px4")


def test_gcs_startup_gets_every_answer_from_arduplane() -> None:
    vp = start_sim_vehicle("--sysid", str(SYSID), "--autopilot", "ardupilot")
    client = MavClient(vp.address)
    try:
        client.heartbeat()
        startup_answers(client, "ardupilot")
    finally:
        client.close()
        vp.stop()


def test_upload_download_clear_all_three_types_with_a_lost_request(client: MavClient) -> None:
    plans = {
        m.MAV_MISSION_TYPE_MISSION: [item_int(0, k, 200.0 * (k + 1), 0.0) for k in range(3)],
        m.MAV_MISSION_TYPE_FENCE: [
            item_int(
                1,
                k,
                500.0 * math.cos(k * 1.6),
                500.0 * math.sin(k * 1.6),
                m.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
            )
            for k in range(4)
        ],
        m.MAV_MISSION_TYPE_RALLY: [item_int(2, 0, -300.0, 0.0, m.MAV_CMD_NAV_RALLY_POINT)],
    }
    for kind, items in plans.items():
        assert upload(client, kind, items, skip_first=True) == m.MAV_MISSION_ACCEPTED
    for kind, items in plans.items():
        got = download(client, kind)
        assert [(x.seq, x.command, x.x, x.y, x.z) for x in got] == [
            (x.seq, x.command, x.x, x.y, x.z) for x in items
        ]
    client.send(client.mav.mission_clear_all_encode(SYSID, 1, m.MAV_MISSION_TYPE_ALL))
    ack = client.wait_for("MISSION_ACK", TIMEOUT_S)
    assert ack.type == m.MAV_MISSION_ACCEPTED
    for kind in TYPES:
        assert download(client, kind) == []
    bad = item_int(0, 0, 0.0, 0.0, m.MAV_CMD_DO_JUMP)
    assert upload(client, 0, [bad], skip_first=False) == m.MAV_MISSION_UNSUPPORTED


# --- flying, in lockstep --------------------------------------------------------------------


def _lockstep(*args: str) -> tuple[VehicleProcess, MavClient]:
    vp = start_sim_vehicle("--sysid", str(SYSID), "--lockstep", *args)
    client = MavClient(vp.address)
    client.heartbeat()
    client.lockstep_to(0)
    return vp, client


def _positions(msgs: list[m.MAVLink_message]) -> list[tuple[int, float, float]]:
    return [(x.time_boot_ms, x.x, x.y) for x in msgs if x.get_type() == "LOCAL_POSITION_NED"]


def _lockstep_upload(client: MavClient, kind: int, items: list[m.MAVLink_message]) -> int:
    """An upload to a lockstep vehicle: the exchange needs no stepping (no request is lost)."""
    return upload(client, kind, items, skip_first=False)


def test_auto_flies_the_plan_in_order_then_loiters_at_its_end() -> None:
    vp, client = _lockstep()
    try:
        plan = [
            item_int(0, 0, 300.0, 0.0),
            item_int(0, 1, 300.0, 300.0),
            item_int(0, 2, 0.0, 300.0),
        ]
        assert _lockstep_upload(client, 0, plan) == m.MAV_MISSION_ACCEPTED
        assert client.command(m.MAV_CMD_DO_SET_MODE, CUSTOM, 4, 4).result == 0
        msgs = client.step_to(140.0, tick_ms=200)
        reached = [x.seq for x in msgs if x.get_type() == "MISSION_ITEM_REACHED"]
        assert reached == [0, 1, 2]
        states = [x.mission_state for x in msgs if x.get_type() == "MISSION_CURRENT"]
        assert states[-1] == m.MISSION_STATE_COMPLETE
        modes = [
            FlightMode.from_custom_mode(x.custom_mode) for x in msgs if x.get_type() == "HEARTBEAT"
        ]
        assert modes[-1] is FlightMode.MISSION
        late = [p for p in _positions(client.step_to(180.0, tick_ms=200)) if p[0] >= 150_000]
        distances = [math.hypot(n, e - 300.0) for _t, n, e in late]
        # measured 99.98..100.00 m (the same lockstep flight as tests/unit/test_mission.py)
        assert distances and all(95.0 < d < 105.0 for d in distances)
    finally:
        client.close()
        vp.stop()


def test_ardupilot_auto_then_rtl_home() -> None:
    vp, client = _lockstep("--autopilot", "ardupilot")
    try:
        ack = client.command(m.MAV_CMD_DO_SET_MODE, CUSTOM, int(PlaneMode.AUTO))
        assert ack.result == m.MAV_RESULT_FAILED  # no plan yet
        (home,) = download(client, 0)  # ArduPilot's item 0 is home
        assert abs(home.x * 1e-7 - HOME[0]) < 1e-6
        plan = [item_int(0, 0, 0.0, 0.0), item_int(0, 1, 300.0, 0.0), item_int(0, 2, 300.0, 300.0)]
        assert _lockstep_upload(client, 0, plan) == m.MAV_MISSION_ACCEPTED
        ack = client.command(m.MAV_CMD_DO_SET_MODE, CUSTOM, int(PlaneMode.AUTO))
        assert ack.result == m.MAV_RESULT_ACCEPTED
        msgs = client.step_to(120.0, tick_ms=200)
        assert [x.seq for x in msgs if x.get_type() == "MISSION_ITEM_REACHED"] == [1, 2]
        texts = [str(x.text) for x in msgs if x.get_type() == "STATUSTEXT"]
        assert "Mission complete, changing mode to RTL" in texts
        modes = [x.custom_mode for x in msgs if x.get_type() == "HEARTBEAT"]
        assert modes[-1] == PlaneMode.RTL
        late = [p for p in _positions(client.step_to(220.0, tick_ms=200)) if p[0] >= 200_000]
        assert late and all(95.0 < math.hypot(n, e) < 105.0 for _t, n, e in late)  # 100.0 m
    finally:
        client.close()
        vp.stop()


def test_rtl_from_afar_flies_home_and_loiters() -> None:
    vp, client = _lockstep("--north", "600")
    try:
        assert client.command(m.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == m.MAV_RESULT_ACCEPTED
        late = [p for p in _positions(client.step_to(140.0, tick_ms=200)) if p[0] >= 100_000]
        assert late and all(95.0 < math.hypot(n, e) < 105.0 for _t, n, e in late)  # 100.0 m
    finally:
        client.close()
        vp.stop()


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_low_battery_failsafe_over_udp(autopilot: str, tmp_path: Path) -> None:
    config = tmp_path / "battery.toml"
    config.write_text("[battery]\ncapacity_mah = 40.0\n", encoding="utf-8")
    vp, client = _lockstep("--config", str(config), "--autopilot", autopilot)
    try:
        # Off in lockstep by default; a GCS turns it on.
        ack = client.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_BATTERY_STATUS, 1e6)
        assert ack.result == m.MAV_RESULT_ACCEPTED
        msgs = client.step_to(20.0, tick_ms=200)
        left = [x.battery_remaining for x in msgs if x.get_type() == "BATTERY_STATUS"]
        assert left == sorted(left, reverse=True) and left[0] > 80 and left[-1] < 10
        texts = [str(x.text) for x in msgs if x.get_type() == "STATUSTEXT"]
        assert any("attery" in t for t in texts), texts
        rtl = FlightMode.RTL.custom_mode if autopilot == "px4" else int(PlaneMode.RTL)
        assert [x.custom_mode for x in msgs if x.get_type() == "HEARTBEAT"][-1] == rtl
    finally:
        client.close()
        vp.stop()
