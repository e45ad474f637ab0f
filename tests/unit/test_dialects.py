"""The manager's autopilot dialects: modes, bring-up and setpoints of PX4 and ArduPlane.

A session is driven with hand-made HEARTBEATs and ACKs (no socket, no
sleep): its dialect comes from the HEARTBEAT's ``autopilot`` unless named,
ArduPlane's bring-up asks for GUIDED without waiting for setpoints, and its
setpoints are the roll-only SET_ATTITUDE_TARGET (bank of the coordinated turn,
eq 1) with GUIDED_CHANGE_SPEED only when the speed moved.
"""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mavform.laws.signals import VelocityCommand
from mavform.link.dialects import (
    ARDUPLANE,
    PX4,
    DialectError,
    ModeRole,
    dialect_for_autopilot,
    dialect_named,
)
from mavform.link.dialects.ardupilot import ROLL_ONLY_MASK, SPEED_REFRESH_S
from mavform.link.session import SessionConfig, VehicleSession
from mavform.supervision.supervisor import event_payload
from mavlayer.codec import MavlinkCodec, MAVLinkMessage
from mavlayer.flight import GRAVITY_MPS2
from mavlayer.geodesy import Home
from mavlayer.modes import FlightMode, PlaneMode

HOME = Home(47.397742, 8.545594, 488.0)
SYSID = 4
SET_MODE = mavlink2.MAV_CMD_DO_SET_MODE
ARM = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM


class Wire:
    def __init__(self) -> None:
        self.datagrams: list[bytes] = []
        self._reader = MavlinkCodec(SYSID, 1)

    def __call__(self, datagram: bytes) -> bool:
        self.datagrams.append(datagram)
        return True

    def take(self, session: VehicleSession) -> list[MAVLinkMessage]:
        session.flush()
        out = [m for d in self.datagrams for m in self._reader.decode(d)]
        self.datagrams.clear()
        return out


def heartbeat(codec: MavlinkCodec, autopilot: int, custom_mode: int, armed: bool) -> bytes:
    base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if armed:
        base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    msg = mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_FIXED_WING, autopilot, base, custom_mode, 4, 3
    )
    return codec.encode(msg)


def ack(codec: MavlinkCodec, command: int, result: int = 0) -> bytes:
    return codec.encode(mavlink2.MAVLink_command_ack_message(command, result, 0, 0, 255, 190))


def test_dialects_by_name_and_autopilot() -> None:
    assert dialect_named("px4") is PX4 and dialect_named("ardupilot") is ARDUPLANE
    assert dialect_for_autopilot(mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA) is ARDUPLANE
    assert dialect_for_autopilot(mavlink2.MAV_AUTOPILOT_PX4) is PX4
    assert dialect_for_autopilot(mavlink2.MAV_AUTOPILOT_GENERIC) is PX4
    with pytest.raises(DialectError, match="unknown autopilot dialect"):
        dialect_named("inav")


def test_mode_names_roles_and_set_mode_params() -> None:
    guided = ARDUPLANE.mode(15)
    assert guided is not None and guided.name == "GUIDED" and guided.role is ModeRole.CONTROL
    for number, role in ((11, ModeRole.RETURN), (12, ModeRole.HOLD), (1, ModeRole.HOLD)):
        mode = ARDUPLANE.mode(number)
        assert mode is not None and mode.role is role
    assert ARDUPLANE.mode(9) is None  # ArduPlane has no mode 9
    assert ARDUPLANE.set_mode_params(ModeRole.CONTROL) == (1.0, 15.0, 0.0)
    assert ARDUPLANE.set_mode_params(ModeRole.HOLD) == (1.0, 12.0, 0.0)
    loiter = PX4.mode(FlightMode.LOITER.custom_mode)
    assert loiter is not None and loiter.name == "LOITER" and loiter.role is ModeRole.HOLD
    assert PX4.set_mode_params(ModeRole.CONTROL) == (1.0, 6.0, 0.0)
    assert PX4.profile("velocity") == "velocity"
    assert ARDUPLANE.profile("velocity") == "attitude"  # ArduPlane has no velocity setpoints


def test_ardupilot_session_flies_guided_from_its_heartbeat() -> None:
    wire, events = Wire(), []
    session = VehicleSession(SessionConfig(SYSID, HOME), wire, event_sink=events.append)
    plane = MavlinkCodec(SYSID, 1)
    ardupilot = mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
    session.receive_datagram(heartbeat(plane, ardupilot, int(PlaneMode.CRUISE), False), 0.0)
    assert session.dialect is ARDUPLANE and session.mode is not None
    assert session.mode.name == "CRUISE" and session.profile == "attitude"
    # No setpoint yet (no state): ArduPlane does not need them first, so it arms at once.
    session.update(0.05)
    sent = wire.take(session)
    arm = [m for m in sent if m.get_type() == "COMMAND_LONG" and m.command == ARM]
    assert len(arm) == 1
    session.receive_datagram(ack(plane, ARM), 0.1)
    session.update(0.1)
    (set_mode,) = [m for m in wire.take(session) if m.get_type() == "COMMAND_LONG"]
    assert (set_mode.command, set_mode.param1, set_mode.param2) == (SET_MODE, 1.0, 15.0)
    session.receive_datagram(ack(plane, SET_MODE), 0.15)
    assert session.flying and [e["event"] for e in events] == ["guided"]
    # Setpoints: a roll-only attitude target and the airspeed, once.
    session.set_command(VelocityCommand(SYSID, 22.0, math.radians(3.0)))
    session.update(0.2)
    frames = wire.take(session)
    (target,) = [m for m in frames if m.get_type() == "SET_ATTITUDE_TARGET"]
    (speed,) = [m for m in frames if m.get_type() == "COMMAND_INT"]
    assert target.type_mask == ROLL_ONLY_MASK == 198
    w, x, _y, _z = target.q
    bank = 2.0 * math.atan2(x, w)
    assert bank == pytest.approx(math.atan(22.0 * math.radians(3.0) / GRAVITY_MPS2), abs=1e-6)
    assert speed.command == mavlink2.MAV_CMD_GUIDED_CHANGE_SPEED
    assert (speed.param1, speed.param2, speed.param3) == (0.0, pytest.approx(22.0), 0.0)
    # The same speed is not resent until the refresh period; a changed one is.
    session.update(0.25)
    assert [m.get_type() for m in wire.take(session)].count("COMMAND_INT") == 0
    session.set_command(VelocityCommand(SYSID, 23.0, 0.0))
    session.update(0.3)
    assert [m.get_type() for m in wire.take(session)].count("COMMAND_INT") == 1
    session.update(0.3 + SPEED_REFRESH_S)
    assert [m.get_type() for m in wire.take(session)].count("COMMAND_INT") == 1
    # Its own failsafe (RTL) is reported in the dialect's words, and is a failsafe on the bus.
    session.receive_datagram(heartbeat(plane, ardupilot, int(PlaneMode.RTL), True), 2.0)
    assert events[-1]["event"] == "left_guided" and events[-1]["mode"] == "RTL"
    assert event_payload(events[-1]).kind == "failsafe"
    assert not session.flying


def test_named_dialect_wins_over_the_heartbeat() -> None:
    wire = Wire()
    session = VehicleSession(SessionConfig(SYSID, HOME, dialect="ardupilot"), wire)
    assert session.dialect is ARDUPLANE  # known before any HEARTBEAT
    px4 = MavlinkCodec(SYSID, 1)
    session.receive_datagram(
        heartbeat(px4, mavlink2.MAV_AUTOPILOT_PX4, FlightMode.MANUAL.custom_mode, False), 0.0
    )
    assert session.dialect is ARDUPLANE
    assert session.request_mode(ModeRole.HOLD)
    (msg,) = [m for m in wire.take(session) if m.get_type() == "COMMAND_LONG"]
    assert (msg.command, msg.param2) == (SET_MODE, 12.0)
