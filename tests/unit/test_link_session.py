"""The manager's session with one vehicle, without a socket: bring-up, loss, setpoints, traffic.

A fake vehicle (a codec with the vehicle's identity) writes the datagrams
the session receives; the session's outgoing datagrams land on a list (the
wire) and are decoded back to check what it sent. Time is simulation time
handed in; nothing sleeps.
"""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mavform.laws.signals import VelocityCommand
from mavform.link.bring_up import Phase
from mavform.link.local_frame import ScenarioFrame
from mavform.link.session import SessionConfig, VehicleSession
from mavlayer.codec import MavlinkCodec, MAVLinkMessage
from mavlayer.flight import GRAVITY_MPS2
from mavlayer.geodesy import Home
from mavlayer.modes import FlightMode
from mavlayer.profile import VELOCITY_YAWRATE_MASK

HOME = Home(47.397742, 8.545594, 488.0)
SYSID = 2
ARM = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mavlink2.MAV_CMD_DO_SET_MODE
INTERVAL = mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
ARMED_FLAG = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED | mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


class Wire:
    """The transport's send: keeps every datagram; ``refuse`` makes it fail like a dead port."""

    def __init__(self) -> None:
        self.datagrams: list[bytes] = []
        self.refuse = False
        self._reader = MavlinkCodec(SYSID, 1)

    def __call__(self, datagram: bytes) -> bool:
        if self.refuse:
            return False
        self.datagrams.append(datagram)
        return True

    def take(self) -> list[MAVLinkMessage]:
        """The messages sent since the last take, decoded."""
        out = [m for d in self.datagrams for m in self._reader.decode(d)]
        self.datagrams.clear()
        return out


def commands(msgs: list[MAVLinkMessage]) -> list[int]:
    return [m.command for m in msgs if m.get_type() == "COMMAND_LONG"]


class Vehicle:
    """Frames a vehicle (or another system) would send."""

    def __init__(self, sysid: int = SYSID) -> None:
        self.codec = MavlinkCodec(sysid, 1)

    def heartbeat(self, armed: bool, mode: FlightMode) -> bytes:
        base = ARMED_FLAG if armed else mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        return self.codec.encode(
            mavlink2.MAVLink_heartbeat_message(
                mavlink2.MAV_TYPE_FIXED_WING,
                mavlink2.MAV_AUTOPILOT_PX4,
                base,
                mode.custom_mode,
                4,
                3,
            )
        )

    def ack(self, command: int, result: int = ACCEPTED) -> bytes:
        return self.codec.encode(
            mavlink2.MAVLink_command_ack_message(command, result, 0, 0, 255, 190)
        )

    def adsb(self, icao: int, lat_deg: float, lon_deg: float, flags: int) -> bytes:
        return self.codec.encode(
            mavlink2.MAVLink_adsb_vehicle_message(
                icao,
                round(lat_deg * 1e7),
                round(lon_deg * 1e7),
                mavlink2.ADSB_ALTITUDE_TYPE_GEOMETRIC,
                round(HOME.alt_m * 1000),
                9000,  # heading 90.00 deg: east
                1500,  # 15 m/s
                0,
                b"TRAFFIC\0\0",
                mavlink2.ADSB_EMITTER_TYPE_UAV,
                1,
                flags,
                0,
            )
        )


def make_session(**config: object) -> tuple[VehicleSession, Wire, list[dict[str, object]]]:
    wire = Wire()
    events: list[dict[str, object]] = []
    session = VehicleSession(SessionConfig(SYSID, HOME, **config), wire, event_sink=events.append)  # type: ignore[arg-type]
    return session, wire, events


CMD = VelocityCommand(SYSID, 12.0, 0.05)


def fly_up(session: VehicleSession, wire: Wire, vehicle: Vehicle) -> None:
    """Heartbeat, setpoints, ARM acked, OFFBOARD acked at t = 0 .. 0.1 s."""
    session.receive_datagram(vehicle.heartbeat(False, FlightMode.MANUAL), 0.0)
    session.set_command(CMD)
    session.update(0.0)
    session.flush()
    session.receive_datagram(vehicle.ack(ARM), 0.02)
    session.update(0.05)
    session.flush()
    session.receive_datagram(vehicle.ack(SET_MODE), 0.07)
    wire.take()


def test_bring_up_arms_then_enters_offboard_on_acks() -> None:
    session, wire, events = make_session()
    vehicle = Vehicle()
    session.update(0.0)
    session.flush()
    assert [m.get_type() for m in wire.take()] == ["HEARTBEAT"]  # nobody heard yet
    assert not session.link_ok and session.phase is Phase.WAITING

    session.receive_datagram(vehicle.heartbeat(False, FlightMode.MANUAL), 0.05)
    assert (
        session.link_ok
        and session.mode is not None
        and session.mode.name == "MANUAL"
        and not session.armed
    )
    session.update(0.05)
    session.flush()
    assert commands(wire.take()) == [INTERVAL] * 6  # streams asked for, no setpoint yet
    assert session.phase is Phase.ARMING  # waits for a setpoint before arming

    session.set_command(CMD)
    session.update(0.1)
    session.flush()
    sent = wire.take()
    assert [m.get_type() for m in sent] == ["SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG"]
    assert commands(sent) == [ARM] and sent[1].param1 == 1.0

    session.receive_datagram(vehicle.ack(ARM), 0.12)
    assert session.armed and session.phase is Phase.OFFBOARD
    session.update(0.15)
    session.flush()
    (set_mode,) = [m for m in wire.take() if m.get_type() == "COMMAND_LONG"]
    assert set_mode.command == SET_MODE
    assert FlightMode.from_main_sub(int(set_mode.param2), int(set_mode.param3)) is (
        FlightMode.OFFBOARD
    )
    assert not session.flying

    session.receive_datagram(vehicle.ack(SET_MODE), 0.17)
    assert session.flying and session.mode is not None and session.mode.name == "OFFBOARD"
    assert [e["event"] for e in events] == ["offboard"]
    assert events[0]["time_s"] == 0.17 and events[0]["sysid"] == SYSID
    assert session.counters.commands_acked == 2 and session.acks == [(ARM, 0), (SET_MODE, 0)]


def test_unanswered_command_is_resent_every_retry_then_given_up() -> None:
    session, wire, events = make_session()
    vehicle = Vehicle()
    session.set_command(CMD)
    sent_at: list[float] = []
    for k in range(80):  # 4 s at 20 Hz; the vehicle's heartbeats keep the link up
        t = round(k * 0.05, 3)
        if k % 20 == 0:
            session.receive_datagram(vehicle.heartbeat(False, FlightMode.MANUAL), t)
        session.update(t)
        session.flush()
        if ARM in commands(wire.take()):
            sent_at.append(t)
    # Six attempts 0.5 s apart, given up at 3.0 s, then the sequence starts again.
    assert sent_at[:6] == [0.0, 0.5, 1.0, 1.5, 2.0, 2.5]
    assert sent_at[6] == 3.05
    assert session.counters.commands_timed_out == 1
    assert [e["event"] for e in events] == ["command_failed"]
    assert events[0]["command"] == ARM and events[0]["time_s"] == 3.0


def test_refused_command_is_counted_and_started_again() -> None:
    session, wire, _ = make_session()
    vehicle = Vehicle()
    session.receive_datagram(vehicle.heartbeat(False, FlightMode.MANUAL), 0.0)
    session.set_command(CMD)
    session.update(0.0)
    session.flush()
    session.receive_datagram(vehicle.ack(ARM, mavlink2.MAV_RESULT_DENIED), 0.01)
    assert session.counters.commands_refused == 1 and session.phase is Phase.ARMING
    wire.take()
    session.update(0.05)  # no retry wait: a refusal ends the attempt at once
    session.flush()
    assert commands(wire.take()) == [ARM]


def test_link_lost_after_3_s_without_any_frame_and_regained() -> None:
    session, wire, events = make_session()
    vehicle = Vehicle()
    fly_up(session, wire, vehicle)
    assert session.flying
    t = 0.1
    while t <= 3.05 + 1e-9:  # last frame (the OFFBOARD ack) at t = 0.07: up at 3.05 s
        session.update(round(t, 3))
        session.flush()
        t += 0.05
    assert session.link_ok and session.counters.losses == 0
    wire.take()
    session.update(3.1)
    session.flush()
    assert [m.get_type() for m in wire.take()] == []  # lost: no setpoints, no commands
    assert not session.link_ok and not session.flying and session.phase is Phase.WAITING
    assert events[-1] == {"time_s": 3.1, "sysid": SYSID, "event": "link_lost"}

    session.receive_datagram(vehicle.heartbeat(True, FlightMode.LOITER), 5.0)
    assert session.link_ok and session.counters.regains == 1
    # Regained; and the failsafe the vehicle took meanwhile is reported (issue 14).
    assert [e["event"] for e in events if e["time_s"] == 5.0] == ["link_regained", "mode_changed"]
    assert events[-1]["mode"] == "LOITER"
    session.update(5.05)
    session.flush()
    sent = commands(wire.take())
    assert sent.count(INTERVAL) == 6  # streams asked for again
    assert sent[-1] == SET_MODE  # armed already: straight back to OFFBOARD


def test_thinned_telemetry_without_heartbeats_keeps_the_link() -> None:
    # A lossy link (issue 9: 40 % loss) drops three 1 Hz heartbeats in a row every few
    # tens of seconds while the telemetry still arrives: that vehicle is not lost.
    session, wire, events = make_session()
    vehicle = Vehicle()
    fly_up(session, wire, vehicle)
    for k in range(1, 200):  # 10 s, no heartbeat, one other frame every 0.5 s
        t = round(0.05 * k, 3)
        if k % 10 == 0:
            session.receive_datagram(vehicle.ack(SET_MODE), t)
        session.update(t)
        session.flush()
    assert session.link_ok and session.counters.losses == 0
    assert not any(e["event"] == "link_lost" for e in events)
    for k in range(200, 262):  # then nothing at all: lost 3 s after the last frame (9.5 s)
        session.update(round(0.05 * k, 3))
        session.flush()
    assert not session.link_ok and events[-1] == {
        "time_s": 12.55,
        "sysid": SYSID,
        "event": "link_lost",
    }


def test_velocity_setpoints_at_the_setpoint_rate_batched_with_system_time_last() -> None:
    session, wire, _ = make_session(setpoint_rate_hz=10.0)
    vehicle = Vehicle()
    fly_up(session, wire, vehicle)
    setpoints = []
    for k in range(2, 12):  # 0.1 .. 0.55 s at 20 Hz: a setpoint every other tick
        t_ms = k * 50
        session.update(t_ms / 1000.0)
        session.send_system_time(t_ms + 50)
        assert len(wire.datagrams) <= 1  # the tick's frames share one datagram
        msgs = wire.take()
        assert msgs[-1].get_type() == "SYSTEM_TIME"
        assert (msgs[-1].time_unix_usec, msgs[-1].time_boot_ms) == (0, t_ms + 50)
        setpoints += [m for m in msgs if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert [m.time_boot_ms for m in setpoints] == [100, 200, 300, 400, 500]
    sp = setpoints[0]
    assert (sp.target_system, sp.coordinate_frame) == (SYSID, mavlink2.MAV_FRAME_BODY_NED)
    assert sp.type_mask == VELOCITY_YAWRATE_MASK
    assert sp.vx == pytest.approx(12.0) and sp.yaw_rate == pytest.approx(0.05)
    session.set_command(None)
    session.update(1.0)
    session.flush()
    assert not [m for m in wire.take() if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]


def test_attitude_profile_sends_speed_then_the_coordinated_bank() -> None:
    session, wire, _ = make_session(profile="attitude")
    vehicle = Vehicle()
    fly_up(session, wire, vehicle)
    session.update(0.1)
    session.flush()
    msgs = [m for m in wire.take() if m.get_type() != "HEARTBEAT"]
    assert [m.get_type() for m in msgs] == ["COMMAND_LONG", "SET_ATTITUDE_TARGET"]
    assert msgs[0].command == mavlink2.MAV_CMD_DO_CHANGE_SPEED
    assert msgs[0].param2 == pytest.approx(12.0)
    w, x, _y, _z = msgs[1].q
    bank = 2.0 * math.atan2(x, w)
    assert bank == pytest.approx(math.atan(12.0 * 0.05 / GRAVITY_MPS2), abs=1e-6)


def test_filters_see_one_frame_per_datagram_and_drops_are_counted() -> None:
    wire = Wire()
    seen: list[bytes] = []

    def drop_all(datagram: bytes) -> tuple[bytes, ...]:
        seen.append(datagram)
        return ()

    session = VehicleSession(SessionConfig(SYSID, HOME), wire, tx_filter=drop_all)
    session.update(0.0)
    session.send_system_time(50)
    assert len(seen) == 2 and wire.datagrams == []  # HEARTBEAT and SYSTEM_TIME, each alone
    assert session.counters.tx_filtered_out == 2 and session.counters.tx_datagrams == 0


def test_what_a_filter_passes_in_a_tick_leaves_as_one_datagram() -> None:
    """Frames are judged one by one but leave together, as without a filter (one per tick).

    The vehicle then reads a lockstep tick in one go and answers it with one
    datagram, whatever the timing of its socket (docs/reliability.md).
    """
    wire = Wire()
    seen: list[bytes] = []
    held: list[bytes] = []

    class HoldFirst:
        """Passes every frame but the first, which it releases on the next poll."""

        def __call__(self, datagram: bytes) -> tuple[bytes, ...]:
            seen.append(datagram)
            if len(seen) == 1:
                held.append(datagram)
                return ()
            return (datagram,)

        def poll(self) -> list[bytes]:
            out = list(held)
            held.clear()
            return out

    session = VehicleSession(SessionConfig(SYSID, HOME), wire, tx_filter=HoldFirst())
    assert session.delays
    session.update(0.0)  # HEARTBEAT: held
    session.send_system_time(0)  # passes, leaves alone
    assert len(wire.datagrams) == 1 and [m.get_type() for m in wire.take()] == ["SYSTEM_TIME"]
    session.poll_filters(0.05)  # the held HEARTBEAT waits for the tick's datagram
    assert wire.datagrams == []
    session.send_system_time(50)
    assert len(seen) == 3 and len(wire.datagrams) == 1
    assert [m.get_type() for m in wire.take()] == ["HEARTBEAT", "SYSTEM_TIME"]
    assert session.counters.tx_filtered_out == 1 and session.counters.tx_datagrams == 2
    wire.refuse = True
    passing = VehicleSession(SessionConfig(SYSID, HOME), wire)
    passing.update(0.0)
    passing.flush()
    assert passing.counters.tx_datagrams == 0  # refused by the transport: not counted as sent


def test_adsb_traffic_from_any_system_lands_in_the_local_frame() -> None:
    session, _, _ = make_session()
    traffic = Vehicle(sysid=254)
    frame = ScenarioFrame(HOME)
    lat, lon, _alt = frame.to_geodetic(300.0, -200.0, 0.0)
    valid = (
        mavlink2.ADSB_FLAGS_VALID_COORDS
        | mavlink2.ADSB_FLAGS_VALID_VELOCITY
        | mavlink2.ADSB_FLAGS_VALID_HEADING
    )
    session.receive_datagram(traffic.adsb(0xABCDEF, lat, lon, valid), 2.0)
    session.receive_datagram(traffic.adsb(0x123456, lat, lon, 0), 2.0)  # no coordinates
    (report,) = session.traffic
    assert report.icao == 0xABCDEF and report.time_s == 2.0
    assert (report.north_m, report.east_m) == (
        pytest.approx(300.0, abs=0.02),
        pytest.approx(-200.0, abs=0.02),
    )
    assert (report.north_mps, report.east_mps) == (
        pytest.approx(0.0, abs=1e-9),
        pytest.approx(15.0),
    )
    obstacle = report.obstacle_at(4.0)  # dead-reckoned 2 s east (eq 10)
    assert obstacle.ident == "traffic-abcdef" and obstacle.east_m == pytest.approx(-170.0, abs=0.02)
    assert session.counters.adsb == 1 and session.counters.rx_foreign == 0
    session.receive_datagram(traffic.heartbeat(True, FlightMode.MANUAL), 2.0)
    assert session.counters.rx_foreign == 1 and not session.link_ok  # not our vehicle


def test_leaving_offboard_while_flying_is_reported_and_undone() -> None:
    session, wire, events = make_session()
    vehicle = Vehicle()
    fly_up(session, wire, vehicle)
    session.receive_datagram(vehicle.heartbeat(True, FlightMode.LOITER), 0.5)
    assert events[-1]["event"] == "left_offboard" and events[-1]["mode"] == "LOITER"
    assert session.phase is Phase.OFFBOARD and not session.flying
    session.update(0.55)
    session.flush()
    assert commands(wire.take()) == [SET_MODE]


def test_gcs_rtl_and_later_mode_changes_are_events() -> None:
    """Issue 14: a GCS's RTL shows in the events (its name known), then each later change."""
    session, wire, events = make_session()
    vehicle = Vehicle()
    fly_up(session, wire, vehicle)
    session.receive_datagram(vehicle.heartbeat(True, FlightMode.OFFBOARD), 0.2)
    assert [e["event"] for e in events] == ["offboard"]  # entering control: its own event
    session.receive_datagram(vehicle.heartbeat(True, FlightMode.RTL), 0.5)
    assert events[-1] == {"time_s": 0.5, "sysid": SYSID, "event": "left_offboard", "mode": "RTL"}
    session.release()  # the router saw the GCS's command: the manager lets go
    session.receive_datagram(vehicle.heartbeat(True, FlightMode.LOITER), 1.0)
    assert events[-1]["event"] == "mode_changed"
    assert (events[-1]["mode"], events[-1]["previous"]) == ("LOITER", "RTL")
    session.receive_datagram(vehicle.heartbeat(True, FlightMode.LOITER), 2.0)
    session.receive_datagram(vehicle.heartbeat(True, FlightMode.MISSION), 3.0)
    assert [e.get("mode") for e in events[-2:]] == ["LOITER", "MISSION"]  # no repeats
