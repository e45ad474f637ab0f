"""Targeted MAVLink messages: what each parser receives in real life, with hostile fields.

Each builder takes the :class:`Values` source and the target's
:class:`Profile` and returns one message (setpoints with speed 1e9 or a NaN
yaw rate, unknown modes and commands, PARAM_SET of NaN, lockstep
SYSTEM_TIME jumps, ADS-B at the poles, ...). :data:`VEHICLE_TEMPLATES` and
:data:`MANAGER_TEMPLATES` weight them (names repeated) for the two sides.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from tools.fuzz.values import Values


@dataclass(frozen=True)
class Profile:
    """What a target receives in real life, to aim the generator."""

    target_sysid: int
    """sysid the target answers to (targeted frames carry it as target_system)."""
    src_sysid: int
    """sysid of the target's legitimate peer."""
    src_compid: int
    """compid of the legitimate peer."""
    templates: tuple[str, ...]
    """Names of the targeted message builders to favour."""
    param_names: tuple[str, ...] = ()
    """Known parameter names (PARAM_SET hits real entries)."""
    clock_jumps: bool = False
    """Lockstep SYSTEM_TIME(0, T) with T hours to weeks ahead (the "hostile clock" probe)."""


TemplateFn = Callable[[Values, Profile], mavlink2.MAVLink_message]


def _target(v: Values, p: Profile) -> tuple[int, int]:
    system = p.target_sysid if v.chance(0.75) else int(v.pick((0, 2, 255, v.i("B"))))
    component = int(v.pick((1, 1, 0, v.i("B"))))
    return system, component


def _px4_mode(v: Values) -> int:
    main = int(v.pick((1, 4, 6, 0, 2, 7, 255)))
    sub = int(v.pick((0, 3, 0, 1, 255)))
    return main << 16 | sub << 24 if v.chance(0.7) else v.i("I")


def t_heartbeat(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_heartbeat_message(
        v.pick((mavlink2.MAV_TYPE_GCS, mavlink2.MAV_TYPE_FIXED_WING, v.i("B"))),
        v.pick((mavlink2.MAV_AUTOPILOT_PX4, mavlink2.MAV_AUTOPILOT_INVALID, v.i("B"))),
        v.i("B", (0, 255)),
        _px4_mode(v),
        v.i("B", (0, 8)),
        v.pick((3, v.i("B"))),
    )


def t_setpoint(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    system, component = _target(v, p)
    frame = int(v.pick((mavlink2.MAV_FRAME_BODY_NED, mavlink2.MAV_FRAME_LOCAL_NED, v.i("B"))))
    mask = int(v.pick((1479, 1479, 3527, 0, 0xFFFF, v.i("H"))))
    speed = float(v.pick((1e9, -1e9, math.nan, math.inf, 0.0, -5.0, 15.0, v.f(30.0, 0.5))))
    yaw_rate = float(v.pick((math.nan, math.inf, -math.inf, 1e9, 0.05, -0.05, v.f(1.0, 0.5))))
    return mavlink2.MAVLink_set_position_target_local_ned_message(
        v.i("I", (0, 10**6)),
        system,
        component,
        frame,
        mask,
        v.f(),
        v.f(),
        v.f(),
        speed,
        v.f(),
        v.f(),
        v.f(),
        v.f(),
        v.f(),
        v.f(),
        yaw_rate,
    )


def t_attitude_target(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    system, component = _target(v, p)
    q = v.pick(
        (
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.0],
            [math.nan, 0.0, 0.0, 0.0],
            [v.f(), v.f(), v.f(), v.f()],
            [0.9, 0.43, 0.0, 0.0],
        )
    )
    return mavlink2.MAVLink_set_attitude_target_message(
        v.i("I", (0, 10**6)),
        system,
        component,
        v.i("B", (0, 255)),
        list(q),
        v.f(),
        v.f(),
        v.f(),
        float(v.pick((0.5, 1e9, math.nan, -1.0, v.f(1.0)))),
    )


_COMMANDS = (
    mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
    mavlink2.MAV_CMD_DO_SET_MODE,
    mavlink2.MAV_CMD_INJECT_FAILURE,
    mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
    mavlink2.MAV_CMD_REQUEST_MESSAGE,
    mavlink2.MAV_CMD_DO_CHANGE_SPEED,
    mavlink2.MAV_CMD_NAV_LOITER_UNLIM,
    mavlink2.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
)


def _command_params(v: Values, command: int) -> list[float]:
    params = [v.f(5.0) for _ in range(7)]
    if command == mavlink2.MAV_CMD_DO_SET_MODE and v.chance(0.7):
        params[0] = float(v.pick((1.0, 0.0, 217.0, math.nan, 1e9)))
        params[1] = float(v.pick((1.0, 4.0, 6.0, 0.0, 5.0, 99.0, -1.0, 1e9, math.nan, 6.5)))
        params[2] = float(v.pick((0.0, 3.0, 1.0, 255.0, math.nan, -3.0)))
    elif command == mavlink2.MAV_CMD_INJECT_FAILURE and v.chance(0.7):
        params[0] = float(v.pick((mavlink2.FAILURE_UNIT_SYSTEM_SERVO, 0.0, 99.0, math.nan)))
        params[1] = float(
            v.pick((mavlink2.FAILURE_TYPE_STUCK, mavlink2.FAILURE_TYPE_OK, 7.0, -1.0, math.inf))
        )
        params[2] = float(v.pick((1.0, 2.0, 3.0, 4.0, 0.0, 5.0, 1e9, math.nan)))
    elif command in (mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAV_CMD_REQUEST_MESSAGE):
        params[0] = float(v.pick((33.0, 30.0, 0.0, 2.0**24, math.nan, v.i("H"))))
        params[1] = float(v.pick((1.0, 0.0, -1.0, 1e12, math.nan, math.inf, 1e-9)))
    elif command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
        params[0] = float(v.pick((0.0, 1.0, math.nan, 2.0)))
        params[1] = float(v.pick((0.0, 21196.0, math.nan)))
    return params


def t_command_long(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    system, component = _target(v, p)
    command = int(v.pick((*_COMMANDS, *_COMMANDS, v.i("H"), 0, 65535)))
    return mavlink2.MAVLink_command_long_message(
        system, component, command, v.i("B", (0, 3)), *_command_params(v, command)
    )


def t_command_int(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    system, component = _target(v, p)
    command = int(v.pick((*_COMMANDS, v.i("H"))))
    params = _command_params(v, command)
    return mavlink2.MAVLink_command_int_message(
        system,
        component,
        v.i("B", (0, 11)),
        command,
        v.i("B", (0, 1)),
        v.i("B", (0, 1)),
        params[0],
        params[1],
        params[2],
        params[3],
        v.i("i"),
        v.i("i"),
        params[6],
    )


def t_param_set(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    system, component = _target(v, p)
    return mavlink2.MAVLink_param_set_message(
        system,
        component,
        v.text(16, p.param_names),
        v.f(10.0, 0.5),
        v.i("B", (0, 10)),
    )


def t_param_request_read(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    system, component = _target(v, p)
    return mavlink2.MAVLink_param_request_read_message(
        system, component, v.text(16, p.param_names), v.i("h", (-1, 40))
    )


def t_param_request_list(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    system, component = _target(v, p)
    return mavlink2.MAVLink_param_request_list_message(system, component)


def t_system_time(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    unix = 0 if v.chance(0.7) else v.i("Q")
    if p.clock_jumps:
        boot = int(v.pick((2**32 - 1, 2**31, 10**8, 10**7)))
    else:
        boot = int(v.pick((0, 10, 50, 1000, int(v.rng.integers(0, 5001)))))
    return mavlink2.MAVLink_system_time_message(unix, boot)


def t_set_mode(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    system, _ = _target(v, p)
    return mavlink2.MAVLink_set_mode_message(system, v.i("B", (0, 255)), _px4_mode(v))


def t_statustext(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_statustext_message(v.i("B", (0, 7)), v.text(50), v.i("H"), v.i("B"))


def t_global_position(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_global_position_int_message(
        v.i("I", (0, 10**6)),
        v.i("i", (473_000_000, 474_000_000)),
        v.i("i", (85_000_000, 86_000_000)),
        v.i("i", (400_000, 600_000)),
        v.i("i", (0, 200_000)),
        v.i("h", (-2000, 2000)),
        v.i("h", (-2000, 2000)),
        v.i("h", (-200, 200)),
        v.i("H", (0, 35999)),
    )


def t_attitude(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_attitude_message(
        v.i("I", (0, 10**6)), v.f(0.5), v.f(0.2), v.f(3.0), v.f(0.1), v.f(0.1), v.f(0.1)
    )


def t_vfr_hud(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_vfr_hud_message(
        v.f(15.0), v.f(15.0), v.i("h", (0, 359)), v.i("H", (0, 100)), v.f(500.0), v.f(2.0)
    )


def t_command_ack(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    command = int(v.pick((*_COMMANDS, v.i("H"))))
    return mavlink2.MAVLink_command_ack_message(
        command, v.i("B", (0, 9)), v.i("B"), v.i("i"), v.pick((255, v.i("B"))), v.i("B", (0, 190))
    )


def t_adsb(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    flags = int(v.pick((0x1F, 0x07, 0x01, 0, 0xFFFF, v.i("H"))))
    return mavlink2.MAVLink_adsb_vehicle_message(
        v.i("I", (0, 10)),
        v.i("i", (-900_000_000, 900_000_000)),
        v.i("i", (-1_800_000_000, 1_800_000_000)),
        v.i("B", (0, 1)),
        v.i("i", (-(10**6), 10**7)),
        v.i("H", (0, 35999)),
        v.i("H", (0, 5000)),
        v.i("h", (-500, 500)),
        v.text(9),
        v.i("B", (0, 20)),
        v.i("B"),
        flags,
        v.i("H"),
    )


TEMPLATES: dict[str, TemplateFn] = {
    "heartbeat": t_heartbeat,
    "setpoint": t_setpoint,
    "attitude_target": t_attitude_target,
    "command_long": t_command_long,
    "command_int": t_command_int,
    "param_set": t_param_set,
    "param_request_read": t_param_request_read,
    "param_request_list": t_param_request_list,
    "system_time": t_system_time,
    "set_mode": t_set_mode,
    "statustext": t_statustext,
    "global_position": t_global_position,
    "attitude": t_attitude,
    "vfr_hud": t_vfr_hud,
    "command_ack": t_command_ack,
    "adsb": t_adsb,
}

VEHICLE_TEMPLATES = (
    "heartbeat",
    "setpoint",
    "setpoint",
    "setpoint",
    "attitude_target",
    "command_long",
    "command_long",
    "command_int",
    "param_set",
    "param_request_read",
    "param_request_list",
    "system_time",
    "set_mode",
    "adsb",
)
MANAGER_TEMPLATES = (
    "heartbeat",
    "global_position",
    "global_position",
    "attitude",
    "attitude",
    "vfr_hud",
    "command_ack",
    "system_time",
    "statustext",
    "adsb",
)
