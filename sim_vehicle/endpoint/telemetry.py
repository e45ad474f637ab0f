"""Pure MAVLink message builders for the simulated vehicle's telemetry.

Each builder turns SI values into one pymavlink message, doing the MAVLink
integer scalings (degE7, mm, cm/s, cdeg, PWM) here and nowhere else. Every
integer field is clamped to its wire range and NaN becomes 0, so a diverging
aircraft (a stuck elevator, say) still produces packable telemetry.

SERVO_OUTPUT_RAW channel order is ArduPilot/PX4 fixed-wing "AETR":
servo1 aileron, servo2 elevator, servo3 throttle, servo4 rudder; PWM is
``1500 + 500 * deflection / limit`` clamped to 1000..2000, so a surface stuck
at 20 deg with a 25 deg limit reads 1900 us.

The hot messages also come as ``*_fields`` builders returning
``(message class, field values)`` (:data:`Fields`), which
:meth:`mavlayer.codec.MavlinkCodec.encode_fields` packs without
building a pymavlink object; the plain builders are ``build(*_fields(...))``.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any, ClassVar

from pymavlink.dialects.v20 import common as mavlink2

from mavlayer.codec import MAVLinkMessage
from mavlayer.modes import FlightMode, PlaneMode
from mavlayer.profile import LOCKSTEP_UNIX_USEC
from mavlayer.records import fast_init

Fields = tuple[type[Any], tuple[Any, ...]]
"""A message class and its field values in constructor order (every field)."""


def build(fields: Fields) -> MAVLinkMessage:
    """The pymavlink message of a ``*_fields`` result."""
    msg_class, values = fields
    return msg_class(*values)


PWM_CENTER_US = 1500
"""Servo PWM at zero deflection, microseconds."""
PWM_HALF_RANGE_US = 500
"""PWM swing from centre to full deflection, microseconds."""

CAPABILITIES = (
    mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)
"""AUTOPILOT_VERSION capabilities: what the endpoint really implements."""

SENSORS = (
    mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink2.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink2.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink2.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)
"""SYS_STATUS sensor bits reported present, enabled and (unless faulted) healthy."""


def clamp_int(value: float, lo: int, hi: int) -> int:
    """Round ``value`` into [lo, hi]; NaN gives 0 (or lo if 0 is outside)."""
    if math.isnan(value):
        return 0 if lo <= 0 <= hi else lo
    if value >= hi:
        return hi
    if value <= lo:
        return lo
    return round(value)


FLOAT32_MAX = 3.4028234e38
"""Largest float a MAVLink ``float`` field can carry."""


def finite(value: float) -> float:
    """``value`` clamped into float32 range; NaN and inf become 0.0 (never sent)."""
    if not math.isfinite(value):
        return 0.0
    return min(max(float(value), -FLOAT32_MAX), FLOAT32_MAX)


def wrap_2pi(angle_rad: float) -> float:
    """Angle in [0, 2 pi)."""
    return math.fmod(math.fmod(finite(angle_rad), math.tau) + math.tau, math.tau)


def wrap_pi(angle_rad: float) -> float:
    """Angle in [-pi, pi)."""
    return wrap_2pi(angle_rad + math.pi) - math.pi


@fast_init
@dataclass(frozen=True)
class Snapshot:
    """One vehicle's state at one instant, in SI units, as telemetry needs it."""

    time_boot_ms: int
    """Simulation time since start, milliseconds."""
    north_m: float
    """Position north of home, m."""
    east_m: float
    """Position east of home, m."""
    down_m: float
    """Position below home, m."""
    lat_deg: float
    """WGS-84 latitude, degrees."""
    lon_deg: float
    """WGS-84 longitude, degrees."""
    alt_amsl_m: float
    """Altitude above mean sea level (home altitude minus down), m."""
    heading_rad: float
    """Course psi, rad from north toward east (eq 1)."""
    airspeed_mps: float
    """Airspeed v, m/s."""
    bank_rad: float
    """Bank phi, rad, right wing down positive."""
    pitch_rad: float
    """Pitch theta, rad."""
    roll_rate_rps: float
    """Body roll rate p, rad/s."""
    pitch_rate_rps: float
    """Body pitch rate q, rad/s."""
    yaw_rate_rps: float
    """Body yaw rate r, rad/s."""
    turn_rate_rps: float
    """Turn rate psi' (eq 1), rad/s."""
    climb_mps: float = 0.0
    """Rate of climb, m/s."""
    ground_velocity_mps: tuple[float, float] | None = None
    """Ground velocity (north, east), m/s, where it is not the airspeed along the course
    (a JSBSim airframe: wind, sideslip); None: eq 1's, no wind."""
    yaw_rad: float | None = None
    """Body yaw, rad, where it is not the course (sideslip, wind); None: the course."""

    @property
    def north_mps(self) -> float:
        """Velocity north, m/s (eq 1, no wind: ground speed = airspeed)."""
        if self.ground_velocity_mps is not None:
            return finite(self.ground_velocity_mps[0])
        return finite(self.airspeed_mps) * math.cos(finite(self.heading_rad))

    @property
    def east_mps(self) -> float:
        """Velocity east, m/s."""
        if self.ground_velocity_mps is not None:
            return finite(self.ground_velocity_mps[1])
        return finite(self.airspeed_mps) * math.sin(finite(self.heading_rad))

    @property
    def groundspeed_mps(self) -> float:
        """Ground speed, m/s (the airspeed without wind and sideslip)."""
        if self.ground_velocity_mps is not None:
            return math.hypot(self.north_mps, self.east_mps)
        return finite(self.airspeed_mps)


def heartbeat(mode: FlightMode | PlaneMode, armed: bool) -> MAVLinkMessage:
    """HEARTBEAT of a PX4 (or, for a :class:`PlaneMode`, an ArduPlane) fixed-wing in ``mode``."""
    return build(heartbeat_fields(mode, armed))


PLANE_GUIDED_FLAG_MODES = frozenset(
    (
        PlaneMode.AUTO,
        PlaneMode.RTL,
        PlaneMode.LOITER,
        PlaneMode.AVOID_ADSB,
        PlaneMode.GUIDED,
        PlaneMode.CIRCLE,
        PlaneMode.TAKEOFF,
        PlaneMode.QRTL,
    )
)
"""ArduPlane modes whose HEARTBEAT sets MAV_MODE_FLAG_GUIDED_ENABLED (GCS_Mavlink.cpp)."""


def plane_heartbeat_fields(mode: PlaneMode, armed: bool) -> Fields:
    """HEARTBEAT of ArduPlane: ``MAV_AUTOPILOT_ARDUPILOTMEGA``, the mode number as custom mode.

    base_mode as ArduPlane computes it: custom mode enabled; stabilise in every
    mode but MANUAL and INITIALISING; guided in the navigation modes; manual
    input in every mode but INITIALISING (stick mixing on, its default); armed.
    """
    base_mode = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if mode not in (PlaneMode.MANUAL, PlaneMode.INITIALISING):
        base_mode |= mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
    if mode in PLANE_GUIDED_FLAG_MODES:
        base_mode |= mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
    if mode is not PlaneMode.INITIALISING:
        base_mode |= mavlink2.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if armed:
            base_mode |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    state = mavlink2.MAV_STATE_ACTIVE if armed else mavlink2.MAV_STATE_STANDBY
    return mavlink2.MAVLink_heartbeat_message, (
        mavlink2.MAV_TYPE_FIXED_WING,
        mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
        base_mode,
        int(mode),
        state,
        3,
    )


def heartbeat_fields(mode: FlightMode | PlaneMode, armed: bool) -> Fields:
    """:func:`heartbeat` as fields."""
    if isinstance(mode, PlaneMode):
        return plane_heartbeat_fields(mode, armed)
    base_mode = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if armed:
        base_mode |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    if mode is FlightMode.MANUAL:
        base_mode |= mavlink2.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    else:
        base_mode |= (
            mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED | mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
        )
        if mode in (FlightMode.LOITER, FlightMode.MISSION, FlightMode.RTL):
            base_mode |= mavlink2.MAV_MODE_FLAG_AUTO_ENABLED
    state = mavlink2.MAV_STATE_ACTIVE if armed else mavlink2.MAV_STATE_STANDBY
    return mavlink2.MAVLink_heartbeat_message, (
        mavlink2.MAV_TYPE_FIXED_WING,
        mavlink2.MAV_AUTOPILOT_PX4,
        base_mode,
        mode.custom_mode,
        state,
        3,
    )


def attitude(s: Snapshot) -> MAVLinkMessage:
    """ATTITUDE: roll = bank, pitch, yaw = body yaw (the heading on the linear airframe)."""
    return build(attitude_fields(s))


def attitude_fields(s: Snapshot) -> Fields:
    """:func:`attitude` as fields."""
    return mavlink2.MAVLink_attitude_message, (
        s.time_boot_ms,
        finite(s.bank_rad),
        finite(s.pitch_rad),
        wrap_pi(s.heading_rad if s.yaw_rad is None else s.yaw_rad),
        finite(s.roll_rate_rps),
        finite(s.pitch_rate_rps),
        finite(s.yaw_rate_rps),
    )


def global_position_int(s: Snapshot, home_alt_m: float) -> MAVLinkMessage:
    """GLOBAL_POSITION_INT: degE7, mm, cm/s, cdeg heading."""
    return build(global_position_int_fields(s, home_alt_m))


def global_position_int_fields(s: Snapshot, home_alt_m: float) -> Fields:
    """:func:`global_position_int` as fields."""
    i32 = (-(2**31), 2**31 - 1)
    i16 = (-(2**15), 2**15 - 1)
    return mavlink2.MAVLink_global_position_int_message, (
        s.time_boot_ms,
        clamp_int(s.lat_deg * 1e7, *i32),
        clamp_int(s.lon_deg * 1e7, *i32),
        clamp_int(s.alt_amsl_m * 1000.0, *i32),
        clamp_int((s.alt_amsl_m - home_alt_m) * 1000.0, *i32),
        clamp_int(s.north_mps * 100.0, *i16),
        clamp_int(s.east_mps * 100.0, *i16),
        clamp_int(-s.climb_mps * 100.0, *i16),
        clamp_int(math.degrees(wrap_2pi(s.heading_rad)) * 100.0, 0, 35_999),
    )


def local_position_ned(s: Snapshot) -> MAVLinkMessage:
    """LOCAL_POSITION_NED around home, metres and m/s."""
    return build(local_position_ned_fields(s))


def local_position_ned_fields(s: Snapshot) -> Fields:
    """:func:`local_position_ned` as fields."""
    return mavlink2.MAVLink_local_position_ned_message, (
        s.time_boot_ms,
        finite(s.north_m),
        finite(s.east_m),
        finite(s.down_m),
        s.north_mps,
        s.east_mps,
        -finite(s.climb_mps),
    )


def vfr_hud(s: Snapshot, throttle_frac: float) -> MAVLinkMessage:
    """VFR_HUD: airspeed, ground speed, heading (deg), throttle (%), altitude, climb."""
    return build(vfr_hud_fields(s, throttle_frac))


def vfr_hud_fields(s: Snapshot, throttle_frac: float) -> Fields:
    """:func:`vfr_hud` as fields."""
    return mavlink2.MAVLink_vfr_hud_message, (
        finite(s.airspeed_mps),
        s.groundspeed_mps,
        clamp_int(math.degrees(wrap_2pi(s.heading_rad)), 0, 359),
        clamp_int(throttle_frac * 100.0, 0, 100),
        finite(s.alt_amsl_m),
        finite(s.climb_mps),
    )


DEPARTED_UNHEALTHY = (
    mavlink2.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink2.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
)
"""Health bits cleared once the vehicle has left the linear model's envelope (latched)."""


def sys_status(
    *, rejected: int, faulted: bool, load_frac: float = 0.0, departed: bool = False
) -> MAVLinkMessage:
    """SYS_STATUS: ``errors_comm`` carries the rejected-datagram count (saturating).

    A fault clears the motor-outputs health bit, so a GCS shows it red; a
    departure from the linear model's envelope clears the rate, attitude and
    position control bits (:data:`DEPARTED_UNHEALTHY`).
    """
    return build(
        sys_status_fields(
            rejected=rejected, faulted=faulted, load_frac=load_frac, departed=departed
        )
    )


def sys_status_fields(
    *, rejected: int, faulted: bool, load_frac: float = 0.0, departed: bool = False
) -> Fields:
    """:func:`sys_status` as fields (every field, extensions zero)."""
    health = SENSORS & ~mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS if faulted else SENSORS
    if departed:
        health &= ~DEPARTED_UNHEALTHY
    u16 = (0, 65_535)
    errors = clamp_int(rejected, *u16)
    return mavlink2.MAVLink_sys_status_message, (
        SENSORS,
        SENSORS,
        health,
        clamp_int(load_frac * 1000.0, 0, 1000),
        65_535,
        -1,
        -1,
        0,
        errors,
        errors,
        0,
        0,
        0,
        0,
        0,
        0,
    )


def pwm_us(deflection_rad: float, limit_rad: float) -> int:
    """Servo PWM for a deflection: 1500 +/- 500 us at +/- the limit, clamped."""
    if not limit_rad > 0.0:
        return PWM_CENTER_US
    return clamp_int(PWM_CENTER_US + PWM_HALF_RANGE_US * deflection_rad / limit_rad, 1000, 2000)


def servo_output_raw(
    time_boot_ms: int,
    actuator_rad: tuple[float, float, float, float],
    surface_limit_rad: float,
    throttle_limit: float,
) -> MAVLinkMessage:
    """SERVO_OUTPUT_RAW of the actual (post-fault) deflections (e, T, a, r) in AETR order."""
    return build(
        servo_output_raw_fields(time_boot_ms, actuator_rad, surface_limit_rad, throttle_limit)
    )


def servo_output_raw_fields(
    time_boot_ms: int,
    actuator_rad: tuple[float, float, float, float],
    surface_limit_rad: float,
    throttle_limit: float,
) -> Fields:
    """:func:`servo_output_raw` as fields (every field, extension servos 9..16 zero)."""
    elevator, throttle, aileron, rudder = actuator_rad
    return mavlink2.MAVLink_servo_output_raw_message, (
        clamp_int(time_boot_ms * 1000.0, 0, 2**32 - 1),
        0,
        pwm_us(aileron, surface_limit_rad),
        pwm_us(elevator, surface_limit_rad),
        pwm_us(throttle, throttle_limit),
        pwm_us(rudder, surface_limit_rad),
        0,
        0,
        0,
        0,
        *([0] * 8),
    )


def home_position(
    lat_deg: float, lon_deg: float, alt_m: float, time_boot_ms: int
) -> MAVLinkMessage:
    """HOME_POSITION: the origin of the local frame."""
    i32 = (-(2**31), 2**31 - 1)
    return mavlink2.MAVLink_home_position_message(
        clamp_int(lat_deg * 1e7, *i32),
        clamp_int(lon_deg * 1e7, *i32),
        clamp_int(alt_m * 1000.0, *i32),
        0.0,
        0.0,
        0.0,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        clamp_int(time_boot_ms * 1000.0, 0, 2**63 - 1),
    )


def autopilot_version(sysid: int, version: tuple[int, int, int] = (0, 1, 0)) -> MAVLinkMessage:
    """AUTOPILOT_VERSION with our real capabilities; uid = sysid."""
    major, minor, patch = version
    sw = (major << 24) | (minor << 16) | (patch << 8) | 255  # 255 = FIRMWARE_VERSION_TYPE_OFFICIAL
    return mavlink2.MAVLink_autopilot_version_message(
        CAPABILITIES, sw, sw, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, sysid
    )


def statustext(severity: int, text: str) -> MAVLinkMessage:
    """STATUSTEXT (first 50 characters, ASCII)."""
    data = text.encode("ascii", errors="replace")[:50]
    return mavlink2.MAVLink_statustext_message(severity, data)


def command_ack(
    command: int, result: int, target_system: int, target_component: int
) -> MAVLinkMessage:
    """COMMAND_ACK to the sender of a COMMAND_LONG/COMMAND_INT."""
    return mavlink2.MAVLink_command_ack_message(
        clamp_int(command, 0, 65_535), result, 0, 0, target_system, target_component
    )


def param_value(name: str, value: float, count: int, index: int) -> MAVLinkMessage:
    """PARAM_VALUE of one REAL32 parameter (NaN is sent as NaN: it is meaningful)."""
    return mavlink2.MAVLink_param_value_message(
        name.encode("ascii"), float(value), mavlink2.MAV_PARAM_TYPE_REAL32, count, index
    )


def system_time_done(time_boot_ms: int) -> MAVLinkMessage:
    """The lockstep "done at T" marker: SYSTEM_TIME with ``time_unix_usec = 0``."""
    return build(system_time_done_fields(time_boot_ms))


def system_time_done_fields(time_boot_ms: int) -> Fields:
    """:func:`system_time_done` as fields."""
    return mavlink2.MAVLink_system_time_message, (
        LOCKSTEP_UNIX_USEC,
        clamp_int(time_boot_ms, 0, 2**32 - 1),
    )


def named_value_float_fields(time_boot_ms: int, name: str, value: float) -> Fields:
    """NAMED_VALUE_FLOAT ``name`` (at most 10 ASCII characters) = ``value`` (float32-safe)."""
    return mavlink2.MAVLink_named_value_float_message, (
        clamp_int(time_boot_ms, 0, 2**32 - 1),
        name.encode("ascii", errors="replace")[:10],
        finite(value),
    )


def named_value_float(time_boot_ms: int, name: str, value: float) -> MAVLinkMessage:
    """:func:`named_value_float_fields` as a message."""
    return build(named_value_float_fields(time_boot_ms, name, value))


# --- GCS telemetry: GPS, battery, landed state, mission progress, version ----------------

GPS_SATELLITES = 12
"""Satellites a simulated receiver reports in view."""
GPS_HDOP = 0.8
"""Its horizontal dilution of precision."""
GPS_VDOP = 1.2
"""Its vertical dilution of precision."""


def gps_raw_int_fields(s: Snapshot, crashed: bool = False) -> Fields:
    """GPS_RAW_INT of a 3D fix at the vehicle's position (no fix once it crashed)."""
    i32 = (-(2**31), 2**31 - 1)
    fix = mavlink2.GPS_FIX_TYPE_NO_FIX if crashed else mavlink2.GPS_FIX_TYPE_3D_FIX
    return mavlink2.MAVLink_gps_raw_int_message, (
        clamp_int(s.time_boot_ms * 1000.0, 0, 2**63 - 1),
        fix,
        clamp_int(s.lat_deg * 1e7, *i32),
        clamp_int(s.lon_deg * 1e7, *i32),
        clamp_int(s.alt_amsl_m * 1000.0, *i32),
        clamp_int(GPS_HDOP * 100.0, 0, 65_535),
        clamp_int(GPS_VDOP * 100.0, 0, 65_535),
        clamp_int(s.groundspeed_mps * 100.0, 0, 65_534),
        clamp_int(math.degrees(math.atan2(s.east_mps, s.north_mps) % math.tau) * 100.0, 0, 35_999),
        GPS_SATELLITES,
        0,
        500,
        800,
        200,
        0,
        0,
    )


def extended_sys_state_fields(in_air: bool) -> Fields:
    """EXTENDED_SYS_STATE: a fixed-wing (no VTOL state), in the air or on the ground."""
    landed = mavlink2.MAV_LANDED_STATE_IN_AIR if in_air else mavlink2.MAV_LANDED_STATE_ON_GROUND
    return mavlink2.MAVLink_extended_sys_state_message, (
        mavlink2.MAV_VTOL_STATE_UNDEFINED,
        landed,
    )


def battery_status_fields(
    *,
    cells: int,
    voltage_v: float,
    current_a: float,
    consumed_mah: float,
    remaining_frac: float,
    charge_state: int,
) -> Fields:
    """BATTERY_STATUS of one LiPo pack: cell voltages (mV), cA, mAh, %, charge state."""
    cell_mv = clamp_int(voltage_v / cells * 1000.0, 0, 65_534)
    voltages = [cell_mv] * cells + [65_535] * (10 - cells)
    return mavlink2.MAVLink_battery_status_message, (
        0,
        mavlink2.MAV_BATTERY_FUNCTION_ALL,
        mavlink2.MAV_BATTERY_TYPE_LIPO,
        32_767,
        voltages,
        clamp_int(current_a * 100.0, -1, 32_767),
        clamp_int(consumed_mah, -1, 2**31 - 1),
        -1,
        clamp_int(remaining_frac * 100.0, 0, 100),
        0,
        charge_state,
        [0, 0, 0, 0],
        0,
        0,
    )


def mission_current_fields(seq: int, total: int, state: int, in_auto: bool) -> Fields:
    """MISSION_CURRENT: the current item, the plan's size (65535: none), state and mode."""
    return mavlink2.MAVLink_mission_current_message, (
        clamp_int(seq, 0, 65_535),
        clamp_int(total, 0, 65_535),
        state,
        1 if in_auto else 2,
    )


class ProtocolVersionMessage(mavlink2.MAVLink_message):
    """PROTOCOL_VERSION (id 300), which pymavlink's common dialect no longer carries.

    Sent after the COMMAND_ACK of MAV_CMD_REQUEST_PROTOCOL_VERSION: MAVLink 2
    (version 200, min 100, max 200), hashes zero (not known). Its CRC extra
    217 and its 22-byte payload are those of the MAVLink C library.
    """

    id = 300
    msgname = "PROTOCOL_VERSION"
    fieldnames: ClassVar[list[str]] = [
        "version",
        "min_version",
        "max_version",
        "spec_version_hash",
        "library_version_hash",
    ]
    ordered_fieldnames: ClassVar[list[str]] = fieldnames
    fieldtypes: ClassVar[list[str]] = ["uint16_t", "uint16_t", "uint16_t", "uint8_t", "uint8_t"]
    crc_extra = 217
    unpacker = struct.Struct("<HHH8s8s")
    instance_field = None
    instance_offset = -1

    def __init__(self, version: int = 200, min_version: int = 100, max_version: int = 200) -> None:
        mavlink2.MAVLink_message.__init__(
            self, ProtocolVersionMessage.id, ProtocolVersionMessage.msgname
        )
        self._fieldnames = ProtocolVersionMessage.fieldnames
        self._instance_field = None
        self._instance_offset = -1
        self.version = version
        self.min_version = min_version
        self.max_version = max_version
        self.spec_version_hash = bytes(8)
        self.library_version_hash = bytes(8)

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        """The frame (MAVLink 2; the payload's trailing zeros cut as MAVLink 2 does)."""
        payload = self.unpacker.pack(
            self.version,
            self.min_version,
            self.max_version,
            self.spec_version_hash,
            self.library_version_hash,
        )
        return bytes(self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1))


def timesync_reply(tc1_ns: int, ts1: int) -> MAVLinkMessage:
    """TIMESYNC answering a request: ``tc1`` our time (ns), ``ts1`` the request's."""
    return mavlink2.MAVLink_timesync_message(tc1_ns, ts1)
