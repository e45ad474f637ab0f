"""The simulated vehicle in ArduPlane's dialect (``--autopilot ardupilot``), without sockets.

A VehicleHost with the real Fleet is driven with a GCS codec's frames and
stepped in simulation time: the HEARTBEAT and COMMAND_ACK results ArduPlane
gives, GUIDED's forced roll and its 3 s hold, GUIDED_CHANGE_SPEED, ArduPlane's
parameter names, and the GCS failsafe (FS_GCS_ENABL, FS_LONG_ACTN RTL).
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

from mavlayer.codec import MavlinkCodec, MAVLinkMessage
from mavlayer.modes import PlaneMode
from sim_vehicle.dynamics.fleet import Fleet, InitialState, VehicleConfig
from sim_vehicle.endpoint.guided import FORCED_ATTITUDE_MS, loiter_turn_rate_rps
from sim_vehicle.endpoint.host import VehicleHost
from sim_vehicle.endpoint.param_protocol import params_for_config
from sim_vehicle.endpoint.vehicle_endpoint import VehicleIdentity

ADDR = ("127.0.0.1", 40000)
CONFIG = VehicleConfig()
SYSID = 7
ACCEPTED, FAILED = mavlink2.MAV_RESULT_ACCEPTED, mavlink2.MAV_RESULT_FAILED


class Gcs:
    def __init__(self) -> None:
        self.fleet = Fleet(CONFIG, [InitialState()])
        ident = VehicleIdentity(SYSID, 47.0, 8.0, 400.0)
        params = [params_for_config(CONFIG, autopilot="ardupilot")]
        self.host = VehicleHost(self.fleet, [ident], params=params, autopilot="ardupilot")
        self.codec = MavlinkCodec(255, 190)
        self.rx = MavlinkCodec(255, 190)

    @property
    def ep(self):  # type: ignore[no-untyped-def]
        return self.host.endpoints[0]

    def send(self, msg: MAVLinkMessage) -> list[MAVLinkMessage]:
        self.host.handle_datagram(self.codec.encode(msg), ADDR)
        return self.take()

    def take(self) -> list[MAVLinkMessage]:
        return [m for frame, _ in self.ep.take_outbox() for m in self.rx.decode(frame)]

    def command(self, command: int, *params: float, as_int: bool = False) -> int:
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        if as_int:
            msg = self.codec.mav.command_int_encode(
                SYSID, 1, 0, command, 0, 0, *p[:4], int(p[4]), int(p[5]), p[6]
            )
        else:
            msg = self.codec.mav.command_long_encode(SYSID, 1, command, 0, *p)
        (answer,) = [m for m in self.send(msg) if m.get_type() == "COMMAND_ACK"]
        assert answer.command == command
        return int(answer.result)

    def heartbeat(self) -> None:
        self.send(self.codec.mav.heartbeat_encode(6, 8, 0, 0, 4))

    def roll_target(self, bank_deg: float, mask: int = 198) -> None:
        half = math.radians(bank_deg) / 2.0
        q = [math.cos(half), math.sin(half), 0.0, 0.0]
        self.send(self.codec.mav.set_attitude_target_encode(0, SYSID, 1, mask, q, 0, 0, 0, 0))


def test_heartbeat_and_start_mode_are_arduplanes() -> None:
    gcs = Gcs()
    gcs.host.emit_initial()
    gcs.ep.add_peer(ADDR)
    gcs.host.step_to_ms(1000)
    beats = [m for m in gcs.take() if m.get_type() == "HEARTBEAT"]
    assert beats and beats[-1].autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert beats[-1].type == mavlink2.MAV_TYPE_FIXED_WING
    assert PlaneMode(beats[-1].custom_mode) is PlaneMode.CRUISE


def test_guided_commands_answer_as_arduplane() -> None:
    gcs = Gcs()
    speed = mavlink2.MAV_CMD_GUIDED_CHANGE_SPEED
    assert gcs.command(speed, 0, 15, as_int=True) == FAILED  # not in GUIDED
    assert gcs.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert gcs.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, 10) == FAILED  # AUTO: not emulated
    assert gcs.command(mavlink2.MAV_CMD_DO_SET_MODE, 0, 15) == mavlink2.MAV_RESULT_UNSUPPORTED
    assert gcs.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, 15) == ACCEPTED
    assert gcs.ep.mode is PlaneMode.GUIDED
    assert gcs.command(speed, 0, 15, as_int=True) == ACCEPTED
    assert gcs.command(speed, 0, 35, as_int=True) == FAILED  # above AIRSPEED_MAX
    assert gcs.command(speed, 1, 15, as_int=True) == mavlink2.MAV_RESULT_DENIED  # groundspeed
    assert gcs.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0) == FAILED  # flying
    gcs.host.step_to_ms(20_000)
    assert abs(float(gcs.fleet.airspeed_mps[0]) - 15.0) < 0.5


def test_forced_roll_holds_three_seconds_then_guided_circles() -> None:
    gcs = Gcs()
    gcs.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, 15)
    gcs.roll_target(20.0)
    assert gcs.ep.counters.setpoints_accepted == 1
    gcs.host.step_to_ms(FORCED_ATTITUDE_MS - 100)
    assert math.degrees(float(gcs.fleet.bank_rad[0])) > 15.0
    assert gcs.ep.guided.forced_roll_ms is not None
    gcs.host.step_to_ms(FORCED_ATTITUDE_MS + 100)
    assert gcs.ep.guided.forced_roll_ms is None  # the hold ran out: GUIDED navigates again
    # A target with the attitude used but outside GUIDED is ignored, as ArduPlane does.
    gcs.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, 12)
    before = gcs.ep.counters.ignored_messages
    gcs.roll_target(20.0, mask=7)
    assert gcs.ep.counters.ignored_messages == before + 1


def test_arduplane_parameter_names() -> None:
    gcs = Gcs()
    listed = gcs.send(gcs.codec.mav.param_request_list_encode(SYSID, 1))
    names = {m.param_id for m in listed if m.get_type() == "PARAM_VALUE"}
    assert {"ROLL_LIMIT_DEG", "AIRSPEED_CRUISE", "AIRSPEED_MIN", "WP_LOITER_RAD"} <= names
    assert {"FS_GCS_ENABL", "FS_SHORT_TIMEOUT", "FS_LONG_TIMEOUT", "FS_LONG_ACTN"} <= names
    assert not {"FW_R_LIM", "COM_OF_LOSS_T"} & names
    (value,) = gcs.send(gcs.codec.mav.param_set_encode(SYSID, 1, b"ROLL_LIMIT_DEG", 45.0, 9))
    assert value.param_id == "ROLL_LIMIT_DEG" and value.param_value == 45.0
    assert gcs.ep.params.get("FW_R_LIM") == 45.0  # the code's name for the same setting


def test_gcs_failsafe_long_action_rtl() -> None:
    gcs = Gcs()
    for name, value in (("FS_GCS_ENABL", 1.0), ("FS_LONG_ACTN", 1.0)):
        gcs.send(gcs.codec.mav.param_set_encode(SYSID, 1, name.encode(), value, 9))
    gcs.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    gcs.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, 15)
    gcs.heartbeat()
    gcs.host.step_to_ms(4000)  # short timeout 1.5 s: GUIDED stays (FS_SHORT_ACTN 0)
    texts = [m.text for m in gcs.take() if m.get_type() == "STATUSTEXT"]
    assert "Failsafe. Short event on: type=3/reason=5" in texts
    assert gcs.ep.mode is PlaneMode.GUIDED
    gcs.host.step_to_ms(5500)  # long timeout 5 s: RTL
    texts = [m.text for m in gcs.take() if m.get_type() == "STATUSTEXT"]
    assert "Failsafe. Long event on: type=3/reason=5" in texts
    assert gcs.ep.mode is PlaneMode.RTL
    gcs.heartbeat()
    gcs.host.step_to_ms(5600)
    assert any("event off" in m.text for m in gcs.take() if m.get_type() == "STATUSTEXT")


def test_loiter_field_joins_the_circle() -> None:
    # Far north of the centre, heading north: turn back toward it (right or left, not straight).
    assert abs(loiter_turn_rate_rps(1000.0, 0.0, 0.0, (0.0, 0.0), 100.0, 10.0)) > 0.1
    # On the circle at its north point heading east (clockwise): the circle's own rate v / R.
    rate = loiter_turn_rate_rps(100.0, 0.0, math.pi / 2, (0.0, 0.0), 100.0, 10.0)
    assert rate == 0.1
