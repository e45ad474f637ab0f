"""A ``--lockstep`` sim-vehicle driven over UDP by a pymavlink client as clock master.

Lockstep makes the time-based behaviour fast and exact: the setpoint-timeout
failsafe and its re-entry, an injected fault in SERVO_OUTPUT_RAW and its
clearing, setpoint validation, the porting profile, and bit-identical
telemetry from two runs of the same script (docs/lockstep.md).
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import pytest
from pymavlink.dialects.v20 import common as m
from vehicle_support import MavClient, VehicleProcess, start_sim_vehicle

from mavlayer.clock import wall_s
from mavlayer.modes import FlightMode

SYSID = 5
CUSTOM = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


@pytest.fixture
def lockstep_vehicle() -> Iterator[tuple[VehicleProcess, MavClient]]:
    vp = start_sim_vehicle("--sysid", str(SYSID), "--lockstep")
    client = MavClient(vp.address)
    try:
        client.heartbeat()
        client.lockstep_to(0)
        yield vp, client
    finally:
        client.close()
        vp.stop()


def _setpoint(client: MavClient, speed_mps: float, turn_rps: float, mask: int = 1479) -> None:
    client.send(
        client.mav.set_position_target_local_ned_encode(
            0, SYSID, 1, m.MAV_FRAME_BODY_NED, mask, 0, 0, 0, speed_mps, 0, 0, 0, 0, 0, 0, turn_rps
        )
    )


def _fly(
    client: MavClient, t0_ms: int, t1_ms: int, speed: float | None, turn: float = 0.0
) -> list[m.MAVLink_message]:
    """Lockstep from t0 to t1 in 100 ms ticks, sending a setpoint each tick if ``speed``."""
    out: list[m.MAVLink_message] = []
    for t in range(t0_ms + 100, t1_ms + 1, 100):
        if speed is not None:
            _setpoint(client, speed, turn)
        out += client.lockstep_to(t)
    return out


def _of(msgs: list[m.MAVLink_message], msg_type: str) -> list[m.MAVLink_message]:
    return [x for x in msgs if x.get_type() == msg_type]


def test_lockstep_telemetry_then_done_and_gcs_time_ignored(lockstep_vehicle) -> None:  # type: ignore[no-untyped-def]
    _, client = lockstep_vehicle
    for t in (100, 200, 1000, 1000):
        msgs = client.lockstep_to(t)
        assert msgs[-1].get_type() == "SYSTEM_TIME" and msgs[-1].time_boot_ms == t
        stamps = [x.time_boot_ms for x in msgs[:-1] if hasattr(x, "time_boot_ms")]
        assert all(s <= t for s in stamps)
        assert stamps == sorted(stamps)
    # 1000 -> 1000 answered at once without telemetry; 200 -> 1000 gave 8 ATTITUDE (10 Hz).
    # A GCS SYSTEM_TIME (non-zero unix time) never moves the clock.
    # What the vehicle sends in reply to it would come before the next step's "done"
    # (one socket pair keeps order), so the next step shows it: only its own ATTITUDE.
    client.send(client.mav.system_time_encode(1_700_000_000_000_000, 5000))
    msgs = client.lockstep_to(1100)
    assert [x.time_boot_ms for x in _of(msgs, "ATTITUDE")] == [1100]
    assert [x.time_boot_ms for x in _of(msgs, "SYSTEM_TIME")] == [1100]


def test_failsafe_to_loiter_and_reentry(lockstep_vehicle) -> None:  # type: ignore[no-untyped-def]
    _, client = lockstep_vehicle
    assert client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == m.MAV_RESULT_ACCEPTED
    _fly(client, 0, 200, 14.0)
    assert client.command(m.MAV_CMD_DO_SET_MODE, CUSTOM, 6, 0).result == m.MAV_RESULT_ACCEPTED
    msgs = _fly(client, 200, 6000, 14.0)
    modes = {FlightMode.from_custom_mode(h.custom_mode) for h in _of(msgs, "HEARTBEAT")}
    assert modes == {FlightMode.OFFBOARD}
    assert _of(msgs, "VFR_HUD")[-1].airspeed == pytest.approx(14.0, abs=0.3)

    msgs = _fly(client, 6000, 8000, None)  # the setpoints stop (COM_OF_LOSS_T = 1 s)
    texts = [t.text for t in _of(msgs, "STATUSTEXT")]
    assert any("Failsafe" in t for t in texts), texts
    beats = _of(msgs, "HEARTBEAT")
    assert FlightMode.from_custom_mode(beats[-1].custom_mode) is FlightMode.LOITER
    failsafe_at = next(h.time_boot_ms for h in _of(msgs, "ATTITUDE") if h.time_boot_ms > 7000)
    assert failsafe_at <= 7200  # within the timeout plus one tick, in simulation time
    # Re-entry: a stale setpoint is not enough; a fresh one is.
    stale = client.command(m.MAV_CMD_DO_SET_MODE, CUSTOM, 6, 0)
    assert stale.result == m.MAV_RESULT_DENIED
    _fly(client, 8000, 8200, 12.0, math.radians(3.0))
    assert client.command(m.MAV_CMD_DO_SET_MODE, CUSTOM, 6, 0).result == m.MAV_RESULT_ACCEPTED
    msgs = _fly(client, 8200, 16000, 12.0, math.radians(3.0))
    assert FlightMode.from_custom_mode(_of(msgs, "HEARTBEAT")[-1].custom_mode) is (
        FlightMode.OFFBOARD
    )
    att = [a for a in _of(msgs, "ATTITUDE") if a.time_boot_ms >= 12000]
    turn = (att[-1].yaw - att[0].yaw) / ((att[-1].time_boot_ms - att[0].time_boot_ms) / 1000.0)
    assert math.degrees(turn) == pytest.approx(3.0, abs=0.2)


def test_injected_fault_shows_in_servo_output_and_clears(lockstep_vehicle) -> None:  # type: ignore[no-untyped-def]
    _, client = lockstep_vehicle
    client.send(client.mav.param_set_encode(SYSID, 1, b"FTC_STUCK_DEG", 20.0, 9))
    client.wait_for("PARAM_VALUE", 10.0)
    msgs = _fly(client, 0, 1000, None)
    assert abs(_of(msgs, "SERVO_OUTPUT_RAW")[-1].servo1_raw - 1500) < 50  # level flight
    aileron = 3
    ack = client.command(m.MAV_CMD_INJECT_FAILURE, m.FAILURE_UNIT_SYSTEM_SERVO, 2, aileron)
    assert ack.result == m.MAV_RESULT_ACCEPTED
    msgs = _fly(client, 1000, 4000, None)
    servo = _of(msgs, "SERVO_OUTPUT_RAW")
    assert all(s.servo1_raw == 1900 for s in servo)  # 20 deg of a 25 deg limit
    assert any("stuck" in t.text for t in _of(client.received, "STATUSTEXT"))
    status = _of(msgs, "SYS_STATUS")[-1]
    assert not status.onboard_control_sensors_health & m.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    assert max(abs(s.servo4_raw - 1500) for s in servo[-3:]) > 100, "rudder compensates"

    ack = client.command(m.MAV_CMD_INJECT_FAILURE, m.FAILURE_UNIT_SYSTEM_SERVO, 0, aileron)
    assert ack.result == m.MAV_RESULT_ACCEPTED
    msgs = _fly(client, 4000, 12000, None)
    assert all(abs(s.servo1_raw - 1500) < 50 for s in _of(msgs, "SERVO_OUTPUT_RAW")[-4:])
    assert _of(msgs, "SYS_STATUS")[-1].onboard_control_sensors_health & (
        m.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    )


def test_bad_setpoints_rejected_and_counted(lockstep_vehicle) -> None:  # type: ignore[no-untyped-def]
    _, client = lockstep_vehicle
    client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    _fly(client, 0, 200, 13.0)
    assert client.command(m.MAV_CMD_DO_SET_MODE, CUSTOM, 6, 0).result == m.MAV_RESULT_ACCEPTED
    before = _of(_fly(client, 200, 1100, 13.0), "SYS_STATUS")[-1].errors_comm
    bad = [(math.nan, 0.0), (1e9, 0.0), (13.0, math.nan), (13.0, math.inf), (-5.0, 0.0)]
    msgs: list[m.MAVLink_message] = []
    t = 1100
    for _ in range(10):
        for speed, turn in bad:
            _setpoint(client, speed, turn)
        _setpoint(client, 13.0, 0.0, mask=0)  # position setpoint: unsupported
        _setpoint(client, 13.0, 0.0)  # and the good one keeps offboard alive
        msgs += client.lockstep_to(t + 100)
        t += 100
    msgs += _fly(client, t, t + 1000, 13.0)
    errors = _of(msgs, "SYS_STATUS")[-1].errors_comm - before
    assert errors == 10 * (len(bad) + 1)
    assert FlightMode.from_custom_mode(_of(msgs, "HEARTBEAT")[-1].custom_mode) is (
        FlightMode.OFFBOARD
    )
    assert _of(msgs, "VFR_HUD")[-1].airspeed == pytest.approx(13.0, abs=0.3)
    assert any("Rejected" in x.text for x in _of(msgs, "STATUSTEXT"))


def test_attitude_target_porting_profile(lockstep_vehicle) -> None:  # type: ignore[no-untyped-def]
    _, client = lockstep_vehicle
    client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert client.command(m.MAV_CMD_DO_CHANGE_SPEED, 0, 15.0, -1).result == m.MAV_RESULT_ACCEPTED
    assert client.command(m.MAV_CMD_DO_CHANGE_SPEED, 0, 1e6, -1).result == m.MAV_RESULT_DENIED
    bank = math.radians(20.0)
    q = [math.cos(bank / 2), math.sin(bank / 2), 0.0, 0.0]
    mask = m.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE | (
        m.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
        | m.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
    )
    msgs: list[m.MAVLink_message] = []
    for k in range(1, 81):
        client.send(client.mav.set_attitude_target_encode(0, SYSID, 1, mask, q, 0, 0, 0, 0.5))
        msgs += client.lockstep_to(100 * k)
        if k == 2:
            ack = client.command(m.MAV_CMD_DO_SET_MODE, CUSTOM, 6, 0)
            assert ack.result == m.MAV_RESULT_ACCEPTED
    assert math.degrees(_of(msgs, "ATTITUDE")[-1].roll) == pytest.approx(20.0, abs=1.0)
    assert _of(msgs, "VFR_HUD")[-1].airspeed == pytest.approx(15.0, abs=0.3)


def _scripted_run() -> list[tuple[str, bytes]]:
    vp = start_sim_vehicle("--sysid", str(SYSID), "--lockstep", "--fault", "aileron:20@2.5")
    client = MavClient(vp.address)
    try:
        client.heartbeat()
        client.lockstep_to(0)
        client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        _fly(client, 0, 200, 12.0, 0.05)
        client.command(m.MAV_CMD_DO_SET_MODE, CUSTOM, 6, 0)
        _fly(client, 200, 5000, 12.0, 0.05)
        return [(x.get_type(), bytes(x.get_msgbuf())) for x in client.received]
    finally:
        client.close()
        vp.stop()


def test_two_lockstep_runs_are_identical() -> None:
    first, second = _scripted_run(), _scripted_run()
    assert len(first) > 200
    assert first == second
    assert any(t == "STATUSTEXT" and b"stuck" in b for t, b in first)


def _raw_step(client: MavClient, t_ms: int, timeout_s: float = 5.0) -> list[bytes]:
    """Send a step request; the datagrams received up to the one holding "done at T"."""
    client.send(client.mav.system_time_encode(0, t_ms))
    deadline = wall_s() + timeout_s
    got: list[bytes] = []
    while wall_s() < deadline:
        for data, _ in client.udp.receive(min(0.05, max(0.0, deadline - wall_s()))):
            got.append(data)
            msgs = client.codec.decode(data)
            if any(x.get_type() == "SYSTEM_TIME" and x.time_boot_ms >= t_ms for x in msgs):
                return got
    raise TimeoutError(f"no done at {t_ms} ms")


def test_step_reply_is_one_datagram_and_far_jumps_are_refused(lockstep_vehicle) -> None:  # type: ignore[no-untyped-def]
    _, client = lockstep_vehicle
    for t in (100, 200, 300, 400):
        _setpoint(client, 11.0, 0.02)
        datagrams = _raw_step(client, t)
        assert len(datagrams) == 1, "a step's telemetry and its done travel as one datagram"
        msgs = client.codec.decode(datagrams[0])
        assert msgs[-1].get_type() == "SYSTEM_TIME" and msgs[-1].time_boot_ms == t
        assert _of(msgs, "ATTITUDE") or t % 200 != 0
    # A forged request hours ahead is refused: no done, the clock stays, SYS_STATUS counts it.
    # A "done" for it would come before the next step's (one socket pair keeps order).
    client.send(client.mav.system_time_encode(0, 3 * 3600 * 1000))
    msgs = client.lockstep_to(1500)
    assert [x.time_boot_ms for x in _of(msgs, "SYSTEM_TIME")] == [1500]
    assert [x.time_boot_ms for x in _of(msgs, "ATTITUDE")][-1] == 1500
    status = _of(msgs, "SYS_STATUS")
    assert status and status[-1].errors_comm >= 1
