"""A real-time sim-vehicle over real UDP with a pymavlink-codec client.

Streams, SET_MESSAGE_INTERVAL / GET_MESSAGE_INTERVAL / REQUEST_MESSAGE,
every command and its ACK (unsupported ones too), the parameter protocol,
malformed datagrams, and the command line's exit codes. One vehicle process
serves the module; each test has its own client port.
"""

from __future__ import annotations

import itertools
import math
import signal
import subprocess
import sys
from collections import Counter
from collections.abc import Iterator

import pytest
from pymavlink.dialects.v20 import common as m
from vehicle_support import MavClient, VehicleProcess, start_sim_vehicle

from mavlayer.modes import FlightMode
from sim_vehicle.endpoint.params import ParamTable

STREAMS = (
    "ATTITUDE",
    "GLOBAL_POSITION_INT",
    "LOCAL_POSITION_NED",
    "VFR_HUD",
    "SYS_STATUS",
    "SERVO_OUTPUT_RAW",
)


@pytest.fixture(scope="module")
def vehicle() -> Iterator[VehicleProcess]:
    vp = start_sim_vehicle("--sysid", "7")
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


TIMEOUT_S = 10.0
"""Deadline for a condition to be met: generous, since it costs nothing when things work."""


def _of(msgs: list[m.MAVLink_message], msg_type: str) -> list[m.MAVLink_message]:
    return [x for x in msgs if x.get_type() == msg_type]


def _at_least(msg_type: str, n: int):  # type: ignore[no-untyped-def]
    return lambda msgs: len(_of(msgs, msg_type)) >= n


def _sim_span_ms(msgs: list[m.MAVLink_message], msg_type: str) -> int:
    times = [x.time_boot_ms for x in _of(msgs, msg_type)]
    return times[-1] - times[0] if times else 0


def _diffs_ms(msgs: list[m.MAVLink_message], msg_type: str) -> Counter[int]:
    times = [x.time_boot_ms for x in msgs if x.get_type() == msg_type]
    return Counter(b - a for a, b in itertools.pairwise(times))


def test_heartbeat_and_default_streams(client: MavClient) -> None:
    hb = client.wait_for("HEARTBEAT", TIMEOUT_S)
    assert hb.get_srcSystem() == 7 and hb.get_srcComponent() == 1
    assert hb.type == m.MAV_TYPE_FIXED_WING and hb.autopilot == m.MAV_AUTOPILOT_PX4
    assert hb.base_mode & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert FlightMode.from_custom_mode(hb.custom_mode) is not None
    msgs = client.collect_until(
        lambda ms: set(STREAMS) <= {x.get_type() for x in ms} and len(_of(ms, "ATTITUDE")) >= 10,
        TIMEOUT_S,
    )
    # Default 10 Hz in simulation time, whatever the wall-clock jitter.
    assert _diffs_ms(msgs, "ATTITUDE").most_common(1)[0][0] == 100
    gpos = [x for x in msgs if x.get_type() == "GLOBAL_POSITION_INT"][-1]
    assert abs(gpos.lat / 1e7 - 47.397742) < 0.01 and 0 <= gpos.hdg < 36000


def test_message_interval_and_request_message(client: MavClient) -> None:
    ack = client.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_ATTITUDE, 20_000)
    assert ack.result == m.MAV_RESULT_ACCEPTED
    fast = client.collect_until(_at_least("ATTITUDE", 30), TIMEOUT_S)
    assert _diffs_ms(fast, "ATTITUDE").most_common(1)[0][0] == 20
    ack = client.command(m.MAV_CMD_GET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_ATTITUDE)
    assert ack.result == m.MAV_RESULT_ACCEPTED
    assert client.wait_for("MESSAGE_INTERVAL", TIMEOUT_S).interval_us == 20_000
    ack = client.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_ATTITUDE, -1)
    assert ack.result == m.MAV_RESULT_ACCEPTED
    # One socket pair keeps order: whatever follows the ACK was sent after the change.
    # Watch one second of simulation time (by LOCAL_POSITION_NED stamps) for ATTITUDE.
    after = client.collect_until(lambda ms: _sim_span_ms(ms, "LOCAL_POSITION_NED") >= 1000)
    assert not _of(after, "ATTITUDE")
    ack = client.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_ATTITUDE, 0)
    assert ack.result == m.MAV_RESULT_ACCEPTED
    assert client.wait_for("ATTITUDE", TIMEOUT_S)
    ack = client.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000)
    assert ack.result == m.MAV_RESULT_DENIED

    for msg_id, name in (
        (m.MAVLINK_MSG_ID_AUTOPILOT_VERSION, "AUTOPILOT_VERSION"),
        (m.MAVLINK_MSG_ID_HOME_POSITION, "HOME_POSITION"),
    ):
        ack = client.command(m.MAV_CMD_REQUEST_MESSAGE, msg_id)
        assert ack.result == m.MAV_RESULT_ACCEPTED
        reply = client.wait_for(name, TIMEOUT_S)
        if name == "AUTOPILOT_VERSION":
            assert reply.capabilities & m.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        else:
            assert abs(reply.latitude / 1e7 - 47.397742) < 1e-6
    assert client.command(m.MAV_CMD_REQUEST_MESSAGE, 4242).result == m.MAV_RESULT_DENIED
    # The same request as COMMAND_INT.
    client.send(
        client.mav.command_int_encode(
            7,
            1,
            0,
            m.MAV_CMD_REQUEST_MESSAGE,
            0,
            0,
            m.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
            0,
            0,
            0,
            0,
            0,
            0,
        )
    )
    ack = client.wait_for(
        "COMMAND_ACK", TIMEOUT_S, lambda a: a.command == m.MAV_CMD_REQUEST_MESSAGE
    )
    assert ack.result == m.MAV_RESULT_ACCEPTED


def test_commands_arm_modes_and_unsupported(client: MavClient) -> None:
    assert client.command(m.MAV_CMD_NAV_TAKEOFF).result == m.MAV_RESULT_UNSUPPORTED
    assert client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 5).result == m.MAV_RESULT_DENIED
    assert client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == m.MAV_RESULT_ACCEPTED
    hb = client.wait_for(
        "HEARTBEAT", TIMEOUT_S, lambda h: h.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED
    )
    assert hb.system_status == m.MAV_STATE_ACTIVE
    custom = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    # OFFBOARD needs a fresh setpoint first (as PX4).
    offboard = client.command(m.MAV_CMD_DO_SET_MODE, custom, 6, 0)
    assert offboard.result == m.MAV_RESULT_DENIED
    assert client.command(m.MAV_CMD_DO_SET_MODE, custom, 4, 3).result == m.MAV_RESULT_ACCEPTED
    client.wait_for(
        "HEARTBEAT", TIMEOUT_S, lambda h: h.custom_mode == FlightMode.LOITER.custom_mode
    )
    assert client.command(m.MAV_CMD_DO_SET_MODE, custom, 9, 9).result == m.MAV_RESULT_DENIED
    assert client.command(m.MAV_CMD_DO_SET_MODE, custom, 1, 0).result == m.MAV_RESULT_ACCEPTED
    client.wait_for(
        "HEARTBEAT", TIMEOUT_S, lambda h: h.custom_mode == FlightMode.MANUAL.custom_mode
    )
    # Unknown failure unit / type.
    assert client.command(m.MAV_CMD_INJECT_FAILURE, 0, 2, 3).result == m.MAV_RESULT_UNSUPPORTED
    assert (
        client.command(m.MAV_CMD_INJECT_FAILURE, m.FAILURE_UNIT_SYSTEM_SERVO, 2, 9).result
        == m.MAV_RESULT_DENIED
    )
    assert client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == m.MAV_RESULT_ACCEPTED
    client.wait_for(
        "HEARTBEAT", TIMEOUT_S, lambda h: not h.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED
    )
    # A command for another system gets no answer: the ACK of the next command (for
    # us) comes first (one socket pair keeps order), and nothing answered the first.
    n0 = len(client.received)
    arm = m.MAV_CMD_COMPONENT_ARM_DISARM
    client.send(client.mav.command_long_encode(42, 1, arm, 0, 1, 0, 0, 0, 0, 0, 0))
    ack = client.command(m.MAV_CMD_REQUEST_MESSAGE, m.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == m.MAV_RESULT_ACCEPTED
    upto = next(k for k, x in enumerate(client.received) if x is ack)
    acks = _of(client.received[n0:upto], "COMMAND_ACK")
    assert not [a for a in acks if a.command == arm], acks


def test_parameter_protocol(client: MavClient) -> None:
    expected = ParamTable().names
    client.send(client.mav.param_request_list_encode(7, 1))
    values = [client.wait_for("PARAM_VALUE", TIMEOUT_S) for _ in expected]
    names = [v.param_id for v in values]
    assert sorted(set(names)) == sorted(expected)
    assert {v.param_count for v in values} == {len(expected)}
    assert sorted(v.param_index for v in values) == list(range(len(expected)))

    client.send(client.mav.param_request_read_encode(7, 1, b"COM_OF_LOSS_T", -1))
    pv = client.wait_for("PARAM_VALUE", TIMEOUT_S)
    assert pv.param_id == "COM_OF_LOSS_T" and pv.param_value == pytest.approx(1.0)
    client.send(client.mav.param_request_read_encode(7, 1, b"", pv.param_index))
    assert client.wait_for("PARAM_VALUE", TIMEOUT_S).param_id == "COM_OF_LOSS_T"

    client.send(client.mav.param_set_encode(7, 1, b"NAV_LOITER_RAD", 150.0, 9))
    pv = client.wait_for("PARAM_VALUE", TIMEOUT_S, lambda p: p.param_id == "NAV_LOITER_RAD")
    assert pv.param_value == pytest.approx(150.0)

    for bad in (math.nan, 1e9, -5.0):
        client.send(client.mav.param_set_encode(7, 1, b"NAV_LOITER_RAD", bad, 9))
        text = client.wait_for("STATUSTEXT", TIMEOUT_S, lambda t: "NAV_LOITER_RAD" in t.text)
        assert "rejected" in text.text.lower()
        pv = client.wait_for("PARAM_VALUE", TIMEOUT_S, lambda p: p.param_id == "NAV_LOITER_RAD")
        assert pv.param_value == pytest.approx(150.0), "a rejected set must not change it"
    client.send(client.mav.param_set_encode(7, 1, b"FW_AIRSPD_TRIM", 15.0, 9))
    pv = client.wait_for("PARAM_VALUE", TIMEOUT_S, lambda p: p.param_id == "FW_AIRSPD_TRIM")
    assert pv.param_value == pytest.approx(10.0), "startup-only params are read-only"
    # The NaN stuck value is meaningful ("current deflection") and accepted.
    client.send(client.mav.param_set_encode(7, 1, b"FTC_STUCK_DEG", 20.0, 9))
    assert client.wait_for(
        "PARAM_VALUE", TIMEOUT_S, lambda p: p.param_id == "FTC_STUCK_DEG"
    ).param_value == pytest.approx(20.0)
    client.send(client.mav.param_set_encode(7, 1, b"FTC_STUCK_DEG", math.nan, 9))
    pv = client.wait_for("PARAM_VALUE", TIMEOUT_S, lambda p: p.param_id == "FTC_STUCK_DEG")
    assert math.isnan(pv.param_value)
    # A stream-rate parameter moves its stream.
    client.send(client.mav.param_set_encode(7, 1, b"SR_LPOS_HZ", 25.0, 9))
    client.wait_for("PARAM_VALUE", TIMEOUT_S, lambda p: p.param_id == "SR_LPOS_HZ")
    lpos = client.collect_until(_at_least("LOCAL_POSITION_NED", 30), TIMEOUT_S)
    assert _diffs_ms(lpos, "LOCAL_POSITION_NED").most_common(1)[0][0] == 40


def test_malformed_datagrams_counted_while_flying(client: MavClient) -> None:
    before = client.wait_for("SYS_STATUS", TIMEOUT_S).errors_comm
    pos0 = client.wait_for("LOCAL_POSITION_NED", TIMEOUT_S)
    good = client.codec.encode(client.mav.heartbeat_encode(6, 8, 0, 0, 0))
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    junk = [b"", b"\x00" * 7, b"hello world", bytes(range(256)), good[:9], bytes(bad_crc)]
    unknown = bytearray(good)
    unknown[7:10] = (200, 200, 0)  # message id 51400: not in the dialect
    junk.append(bytes(unknown))
    for data in junk * 5:
        client.send_raw(data)
    # NaN / absurd setpoints and an unsupported mask.
    for vx, rate, mask in ((12.0, math.nan, 1479), (1e9, 0.0, 1479), (12.0, 0.0, 0)):
        client.send(
            client.mav.set_position_target_local_ned_encode(
                0, 7, 1, m.MAV_FRAME_BODY_NED, mask, 0, 0, 0, vx, 0, 0, 0, 0, 0, 0, rate
            )
        )
    status = client.wait_for("SYS_STATUS", TIMEOUT_S, lambda s: s.errors_comm > before)
    status = client.wait_for("SYS_STATUS", TIMEOUT_S)
    assert status.errors_comm - before >= len(junk) * 5 - 5 + 3
    assert client.wait_for("HEARTBEAT", TIMEOUT_S)
    pos1 = client.wait_for(
        "LOCAL_POSITION_NED", TIMEOUT_S, lambda p: p.time_boot_ms >= pos0.time_boot_ms + 2000
    )
    moved = math.hypot(pos1.x - pos0.x, pos1.y - pos0.y)
    assert moved > 5.0, "the vehicle keeps flying"


def _run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "sim_vehicle.cli", *args],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )


@pytest.mark.parametrize(
    "args",
    [
        ("--sysid", "0"),
        ("--sysid", "1", "--fault", "wing:20@3"),
        ("--sysid", "1", "--home", "95,8,400"),
        ("--sysid", "1", "--listen", "0.0.0.0:0"),  # not loopback without --allow-remote
        ("--sysid", "1", "--out", "192.0.2.1:14550"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(args: tuple[str, ...]) -> None:
    result = _run_cli(*args)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sim-vehicle: error:")
    assert result.stdout == ""


def test_out_streams_to_a_listening_gcs_and_sigint_exits_0() -> None:
    gcs = MavClient()
    try:
        host, port = gcs.address
        vp = start_sim_vehicle("--sysid", "3", "--out", f"{host}:{port}")
        try:
            hb = gcs.wait_for("HEARTBEAT", TIMEOUT_S)  # without ever sending first
            assert hb.get_srcSystem() == 3
            assert gcs.target is not None
            ack = gcs.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1)  # and it answers us
            assert ack.result == m.MAV_RESULT_ACCEPTED
            vp.proc.send_signal(signal.SIGINT)
            assert vp.proc.wait(timeout=5) == 0
        finally:
            vp.stop()
    finally:
        gcs.close()


def test_allow_remote_still_serves_loopback() -> None:
    """``--allow-remote`` only widens who may talk to it; tests stay on 127.0.0.1."""
    vp = start_sim_vehicle("--sysid", "6", "--allow-remote", "--listen", "127.0.0.1:0")
    client = MavClient(vp.address)
    try:
        client.heartbeat()
        assert client.wait_for("HEARTBEAT", TIMEOUT_S).get_srcSystem() == 6
        ack = client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == m.MAV_RESULT_ACCEPTED
    finally:
        client.close()
        code = vp.stop()
    assert code == 0
    assert "--allow-remote" in vp.stderr_text(), "the wider exposure is announced"
