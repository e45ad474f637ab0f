"""Message mapping of the manager's link (pure): MAVLink fields <-> the manager's quantities.

Reading (:class:`VehicleTelemetry`, :func:`traffic_report`): GLOBAL_POSITION_INT
and ATTITUDE become the vehicle's :class:`mavform.laws.signals.VehicleState` in
the scenario's NED frame around its home (from the global position, so that a
real autopilot whose EKF origin differs still fits the same frame); the turn
rate is the coordinated turn's (eq 1: psi' = g tan(phi) / v). NAMED_VALUE_FLOAT
``MRAC_DEV`` / ``MRAC_ERR`` are the vehicle's MRAC status (eq 14-18), SYSTEM_TIME
with ``time_unix_usec`` 0 its lockstep "done at T" (docs/lockstep.md), and
ADSB_VEHICLE a :class:`TrafficReport`. Writing: the outer loop's (v, omega) of
eq 9 as the velocity profile's SET_POSITION_TARGET_LOCAL_NED or the attitude
profile's DO_CHANGE_SPEED + SET_ATTITUDE_TARGET (docs/mavlink-profile.md), the
GCS HEARTBEAT, COMMAND_LONGs and PARAM_SET.

Degrees, degE7, millimetres, cm/s and centidegrees live only here; everything
else in the package is SI. Bad values (non-finite, negative norms) raise
``ValueError``, which the session counts as a rejected message.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mavlink2

from mavform.laws.signals import Obstacle, VehicleState, VelocityCommand
from mavlayer.codec import MAVLinkMessage
from mavlayer.flight import coordinated_bank_rad_scalar, coordinated_turn_rate_rps_scalar
from mavlayer.modes import FlightMode
from mavlayer.profile import (
    ATTITUDE_MASK_IGNORE_RATES,
    CRASHED_TEXT_PREFIX,
    DEPARTED_TEXT_PREFIX,
    MRAC_DEVIATION_NAME,
    MRAC_ERROR_NAME,
    SIGNING_TEXT_PREFIX,
    VELOCITY_YAWRATE_MASK,
)

AUTOPILOT_COMPID = 1
"""The vehicle's autopilot component: where commands go and whose frames mark first contact."""

HANDLED_FIELDS: dict[int, tuple[str, ...]] = {
    mavlink2.MAVLINK_MSG_ID_HEARTBEAT: ("type", "base_mode", "custom_mode", "autopilot"),
    mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME: ("time_unix_usec", "time_boot_ms"),
    mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: (
        "time_boot_ms",
        "lat",
        "lon",
        "alt",
        "vx",
        "vy",
        "hdg",
    ),
    mavlink2.MAVLINK_MSG_ID_ATTITUDE: (
        "roll",
        "pitch",
        "yaw",
        "rollspeed",
        "pitchspeed",
        "yawspeed",
    ),
    mavlink2.MAVLINK_MSG_ID_COMMAND_ACK: ("command", "result"),
    mavlink2.MAVLINK_MSG_ID_ADSB_VEHICLE: (
        "ICAO_address",
        "lat",
        "lon",
        "altitude",
        "heading",
        "hor_velocity",
        "flags",
    ),
    mavlink2.MAVLINK_MSG_ID_STATUSTEXT: ("severity", "text"),
    mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: ("name", "value"),
}
"""The messages the manager reads, and the fields it reads of each (handler argument order)."""

DEFAULT_QUIET_STREAMS: tuple[int, ...] = (
    mavlink2.MAVLINK_MSG_ID_SYS_STATUS,
    mavlink2.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
    mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink2.MAVLINK_MSG_ID_VFR_HUD,
)
"""Streams switched off (interval -1) to keep the lockstep path lean."""

GCS_HEARTBEAT_FIELDS: tuple[int, ...] = (
    mavlink2.MAV_TYPE_GCS,
    mavlink2.MAV_AUTOPILOT_INVALID,
    0,
    0,
    mavlink2.MAV_STATE_ACTIVE,
    3,  # mavlink_version, as pymavlink's heartbeat_encode
)
"""The manager's HEARTBEAT (``MAVLink_heartbeat_message`` constructor order)."""


class GeodeticToLocal(Protocol):
    """WGS-84 (lat_deg, lon_deg, alt_m) -> (north_m, east_m, down_m) around the scenario's home."""

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """One geodetic point in the local NED frame, metres."""
        ...

    def to_ned_many(
        self, lat_deg: list[float], lon_deg: list[float], alt_m: list[float]
    ) -> tuple[list[float], list[float], list[float]]:
        """Many points at once, each as :meth:`to_ned` gives it."""
        ...


# --- reading ----------------------------------------------------------------


@dataclass(frozen=True)
class TrafficReport:
    """One ADSB_VEHICLE report in the local frame."""

    icao: int
    time_s: float
    """Simulation time at which it was received."""
    north_m: float
    east_m: float
    down_m: float
    north_mps: float
    east_mps: float

    def obstacle_at(self, now_s: float) -> Obstacle:
        """The report dead-reckoned to ``now_s`` as an :class:`Obstacle` (eq 10)."""
        dt = max(0.0, now_s - self.time_s)
        return Obstacle(
            ident=f"traffic-{self.icao:06x}",
            kind="traffic",
            north_m=self.north_m + self.north_mps * dt,
            east_m=self.east_m + self.east_mps * dt,
            north_mps=self.north_mps,
            east_mps=self.east_mps,
        )


def traffic_report(
    frame: GeodeticToLocal,
    now_s: float,
    icao: int,
    lat_e7: int,
    lon_e7: int,
    altitude_mm: int,
    heading_cdeg: int,
    hor_velocity_cmps: int,
    flags: int,
) -> TrafficReport | None:
    """ADSB_VEHICLE fields (:data:`HANDLED_FIELDS` order) -> a report; None without coordinates."""
    if not flags & mavlink2.ADSB_FLAGS_VALID_COORDS:
        return None
    north, east, down = frame.to_ned(lat_e7 * 1e-7, lon_e7 * 1e-7, altitude_mm * 1e-3)
    vn = ve = 0.0
    if flags & mavlink2.ADSB_FLAGS_VALID_VELOCITY and flags & mavlink2.ADSB_FLAGS_VALID_HEADING:
        speed = hor_velocity_cmps * 0.01
        heading = math.radians(heading_cdeg * 0.01)
        vn, ve = speed * math.cos(heading), speed * math.sin(heading)
    values = (north, east, down, vn, ve)
    if not all(math.isfinite(v) for v in values):
        raise ValueError("non-finite traffic")
    return TrafficReport(int(icao), now_s, *values)


def statustext_event(text: str) -> str | None:
    """The event a vehicle's STATUSTEXT stands for (signing refusals, departures, crashes),
    or None."""
    if text.startswith(SIGNING_TEXT_PREFIX):
        return "signing_refused"
    if text.startswith(DEPARTED_TEXT_PREFIX):
        return "departed"
    if text.startswith(CRASHED_TEXT_PREFIX):
        return "crashed"
    return None


class VehicleTelemetry:
    """The latest telemetry of one vehicle, mapped into the scenario's frame (pure).

    ``map_vehicle_clock``: express state times in the manager's clock (real
    time): ``time_boot_ms`` plus the smallest (receive time - vehicle time)
    seen since :meth:`restart_clock`; a sample more than ``clock_jump_s``
    above that offset is taken as a restarted vehicle clock.
    """

    def __init__(
        self,
        sysid: int,
        frame: GeodeticToLocal,
        *,
        map_vehicle_clock: bool = False,
        clock_jump_s: float = 3.0,
    ) -> None:
        self.sysid = sysid
        self._frame = frame
        self._map_clock = map_vehicle_clock
        self._clock_jump_s = clock_jump_s
        self._clock_offset_s: float | None = None
        """Manager time minus vehicle time (``map_vehicle_clock``), smallest seen."""
        self.time_s = -1.0
        self._position_ms: int | None = None
        """The last GLOBAL_POSITION_INT's ``time_boot_ms`` (the vehicle's clock), if any."""
        self._ned = (0.0, 0.0, 0.0)
        """The last position in the scenario's frame (north_m, east_m, down_m), once resolved."""
        self._geodetic: tuple[float, float, float] | None = None
        """The last GLOBAL_POSITION_INT's (lat_deg, lon_deg, alt_m) until converted, else None."""
        self.course_rad = self.speed_mps = 0.0
        self.bank_rad = self.yaw_rad = self.pitch_rad = 0.0
        self.have_position = False
        self.have_attitude = False
        self.mrac_gain_norm: float | None = None
        """Latest NAMED_VALUE_FLOAT MRAC_DEV: the adaptive gains' distance from nominal."""
        self.mrac_error_norm: float | None = None
        """Latest NAMED_VALUE_FLOAT MRAC_ERR: the reference-model tracking error (eq 14)."""
        self.done_ms: int | None = None
        """Time of the last lockstep "done at T" (SYSTEM_TIME with time_unix_usec 0)."""
        self.vehicle_ms: int | None = None
        """The newest ``time_boot_ms`` seen (SYSTEM_TIME, GLOBAL_POSITION_INT): its clock now."""
        self.fixed_offset_s: float | None = None
        """Vehicle time minus fleet time, set by a manager that paces itself by the vehicles'
        clocks (:meth:`set_fleet_offset`); state times are then fleet times."""
        self._state: VehicleState | None = None

    def restart_clock(self) -> None:
        """Forget the vehicle-clock offset (the link (re)connected; its clock may restart)."""
        self._clock_offset_s = None

    def set_fleet_offset(self, offset_s: float) -> None:
        """From now on state times are ``time_boot_ms`` minus ``offset_s`` (the fleet's clock).

        The position already received is re-timed too: until the next
        GLOBAL_POSITION_INT the state read is that one, and with its time left on
        the vehicle's clock (minutes of boot time) the first tick dead-reckoned it
        minutes back along its arc (on ArduPlane SITL: heading 130 deg off, a leader
        under the protected law turning to that heading for 10 s).
        """
        self.fixed_offset_s = offset_s
        if self._position_ms is not None:
            self.time_s = self._position_ms * 1e-3 - offset_s
        self._state = None

    def _saw_vehicle_ms(self, time_boot_ms: int) -> None:
        if self.vehicle_ms is None or time_boot_ms > self.vehicle_ms:
            self.vehicle_ms = int(time_boot_ms)

    def on_system_time(self, time_unix_usec: int, time_boot_ms: int) -> None:
        """SYSTEM_TIME: with ``time_unix_usec`` 0, the vehicle's lockstep "done at T"."""
        if time_unix_usec == 0:
            self.done_ms = int(time_boot_ms)
        self._saw_vehicle_ms(time_boot_ms)

    def on_position(
        self,
        now_s: float,
        time_boot_ms: int,
        lat_e7: int,
        lon_e7: int,
        alt_mm: int,
        vx_cmps: int,
        vy_cmps: int,
        hdg_cdeg: int,
    ) -> None:
        """GLOBAL_POSITION_INT: position, ground speed and course (heading when slow).

        The position stays in WGS-84 until it is read (:attr:`state`), so that
        :func:`resolve_positions` converts a tick's positions of every vehicle
        in one call. A latitude beyond +-90 deg, the only input whose
        conversion is not finite (tests/unit/test_geodesy.py, over the int32 range), is
        refused here.
        """
        lat, lon, alt = lat_e7 * 1e-7, lon_e7 * 1e-7, alt_mm * 1e-3
        if not abs(lat) <= 90.0:
            raise ValueError(f"latitude {lat!r} deg outside +-90")
        vn, ve = vx_cmps * 0.01, vy_cmps * 0.01
        speed = math.hypot(vn, ve)
        self.time_s = time_boot_ms * 1e-3
        self._position_ms = int(time_boot_ms)
        self._saw_vehicle_ms(time_boot_ms)
        if self.fixed_offset_s is not None:
            self.time_s -= self.fixed_offset_s
        elif self._map_clock:
            sample = now_s - self.time_s
            offset = self._clock_offset_s
            if offset is None or sample < offset or sample > offset + self._clock_jump_s:
                offset = self._clock_offset_s = sample  # first, faster, or a restarted clock
            self.time_s += offset
        self._geodetic = (lat, lon, alt)
        self.speed_mps = speed
        if speed > 0.5:
            self.course_rad = math.atan2(ve, vn)
        elif hdg_cdeg != 65535:
            self.course_rad = math.radians(hdg_cdeg * 0.01)
        else:
            self.course_rad = self.yaw_rad
        self.have_position = True
        self._state = None

    def on_attitude(
        self, roll: float, pitch: float, yaw: float, p: float, q: float, r: float
    ) -> None:
        """ATTITUDE: bank and yaw (the body rates are only checked)."""
        if not math.isfinite(roll + pitch + yaw + p + q + r):
            raise ValueError("non-finite attitude")
        self.bank_rad = float(roll)
        self.yaw_rad = float(yaw)
        # Body rates are perturbations of the inner-loop model and need not match the
        # kinematics; the turn rate is taken from the coordinated turn instead (eq 1:
        # psi' = g tan(phi) / v), which holds for the sim and for a coordinated real turn.
        self.pitch_rad = float(pitch)
        self.have_attitude = True
        self._state = None

    def on_named_value(self, name: str, value: float) -> None:
        """MRAC status (NAMED_VALUE_FLOAT MRAC_DEV, MRAC_ERR); non-finite values are rejected."""
        if name not in (MRAC_DEVIATION_NAME, MRAC_ERROR_NAME):
            return
        value = float(value)
        if not math.isfinite(value) or value < 0.0:
            raise ValueError(f"bad {name} {value!r}")
        if name == MRAC_DEVIATION_NAME:
            self.mrac_gain_norm = value
        else:
            self.mrac_error_norm = value

    @property
    def pending_position(self) -> bool:
        """A GLOBAL_POSITION_INT's position is still in WGS-84 (converted when read)."""
        return self._geodetic is not None

    @property
    def ned(self) -> tuple[float, float, float]:
        """The last position in the scenario's frame (north_m, east_m, down_m), m."""
        geodetic = self._geodetic
        if geodetic is not None:
            self._geodetic = None
            self._ned = self._frame.to_ned(*geodetic)
        return self._ned

    @property
    def state(self) -> VehicleState | None:
        """The latest decoded state, or None before position and attitude arrived."""
        if self._state is not None:
            return self._state
        if not (self.have_position and self.have_attitude):
            return None
        north, east, down = self.ned
        self._state = VehicleState(
            sysid=self.sysid,
            time_s=self.time_s,
            north_m=north,
            east_m=east,
            down_m=down,
            heading_rad=self.course_rad,
            speed_mps=self.speed_mps,
            turn_rate_rps=float(
                coordinated_turn_rate_rps_scalar(self.speed_mps, self.bank_rad, min_speed_mps=1.0)
            ),
            bank_rad=self.bank_rad,
        )
        return self._state


def resolve_positions(telemetries: Iterable[VehicleTelemetry]) -> None:
    """Convert the positions still in WGS-84 among ``telemetries``, each frame's in one call.

    The manager's tick reads every vehicle's state; through here the 250
    GLOBAL_POSITION_INTs of a tick cost one conversion through arrays (the
    point path's bits, :meth:`GeodeticToLocal.to_ned_many`) instead of 250 of
    about 6 us each. What a state says does not change, only when the
    conversion runs.
    """
    by_frame: dict[int, list[tuple[VehicleTelemetry, tuple[float, float, float]]]] = {}
    for t in telemetries:
        if (geodetic := t._geodetic) is not None:
            by_frame.setdefault(id(t._frame), []).append((t, geodetic))
    for waiting in by_frame.values():
        north, east, down = waiting[0][0]._frame.to_ned_many(
            [g[0] for _, g in waiting], [g[1] for _, g in waiting], [g[2] for _, g in waiting]
        )
        for (t, _), n, e, d in zip(waiting, north, east, down, strict=True):
            t._ned = (n, e, d)
            t._geodetic = None


# --- writing ----------------------------------------------------------------


def command_long(sysid: int, command: int, params: Sequence[float]) -> MAVLinkMessage:
    """COMMAND_LONG to the vehicle's autopilot, params padded with zeros to seven."""
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    return mavlink2.MAVLink_command_long_message(sysid, AUTOPILOT_COMPID, command, 0, *p[:7])


def param_set(sysid: int, name: str, value: float) -> MAVLinkMessage:
    """PARAM_SET of a REAL32 parameter on the vehicle's autopilot."""
    return mavlink2.MAVLink_param_set_message(
        sysid,
        AUTOPILOT_COMPID,
        name.encode("ascii"),
        float(value),
        mavlink2.MAV_PARAM_TYPE_REAL32,
    )


def set_mode_params(mode: FlightMode) -> tuple[float, float, float]:
    """MAV_CMD_DO_SET_MODE params 1-3 of a PX4 custom mode."""
    main, sub = mode.value
    return float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub)


def inject_failure_params(instance: int, stuck: bool) -> tuple[float, float, float]:
    """MAV_CMD_INJECT_FAILURE params 1-3: servo ``instance`` stuck (True) or released."""
    failure_type = mavlink2.FAILURE_TYPE_STUCK if stuck else mavlink2.FAILURE_TYPE_OK
    return mavlink2.FAILURE_UNIT_SYSTEM_SERVO, failure_type, instance


def stream_requests(
    telemetry_rate_hz: float, quiet_streams: Sequence[int], clock_rate_hz: float = 0.0
) -> list[tuple[float, float]]:
    """MAV_CMD_SET_MESSAGE_INTERVAL params (msg id, interval us): position and attitude at
    ``telemetry_rate_hz``, then every quiet stream off (-1); with ``clock_rate_hz`` > 0,
    SYSTEM_TIME last at that rate (a manager paced by the vehicles' clocks)."""
    interval_us = 1e6 / telemetry_rate_hz
    wanted = (mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink2.MAVLINK_MSG_ID_ATTITUDE)
    out: list[tuple[float, float]] = [(msg_id, interval_us) for msg_id in wanted]
    out += [(msg_id, -1.0) for msg_id in quiet_streams]
    if clock_rate_hz > 0.0:
        out.append((mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME, 1e6 / clock_rate_hz))
    return out


def velocity_setpoint_fields(t_ms: int, sysid: int, command: VelocityCommand) -> tuple[Any, ...]:
    """The velocity profile's SET_POSITION_TARGET_LOCAL_NED (constructor order).

    Body frame, forward speed v_i and yaw rate omega_i of eq 9 only
    (:data:`mavlayer.profile.VELOCITY_YAWRATE_MASK`).
    """
    return (
        t_ms,
        sysid,
        AUTOPILOT_COMPID,
        mavlink2.MAV_FRAME_BODY_NED,
        VELOCITY_YAWRATE_MASK,
        0.0,
        0.0,
        0.0,
        command.speed_mps,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        command.turn_rate_rps,
    )


def attitude_setpoint(
    t_ms: int, sysid: int, command: VelocityCommand
) -> tuple[MAVLinkMessage, MAVLinkMessage]:
    """The attitude profile: DO_CHANGE_SPEED (airspeed v_i), then SET_ATTITUDE_TARGET.

    The bank is the coordinated turn's for (v_i, omega_i) (eq 1), level pitch,
    yaw free; thrust 0.5 is ignored by the vehicle (speed comes from the command).
    """
    bank = coordinated_bank_rad_scalar(command.speed_mps, command.turn_rate_rps)
    q = quaternion_from_euler(bank, 0.0, 0.0)
    speed = mavlink2.MAVLink_command_long_message(
        sysid,
        AUTOPILOT_COMPID,
        mavlink2.MAV_CMD_DO_CHANGE_SPEED,
        0,
        0.0,
        command.speed_mps,
        -1.0,
        0.0,
        0.0,
        0.0,
        0.0,
    )
    attitude = mavlink2.MAVLink_set_attitude_target_message(
        t_ms, sysid, AUTOPILOT_COMPID, ATTITUDE_MASK_IGNORE_RATES, q, 0.0, 0.0, 0.0, 0.5
    )
    return speed, attitude


def quaternion_from_euler(roll: float, pitch: float, yaw: float) -> list[float]:
    """Unit quaternion (w, x, y, z) of ZYX Euler angles, radians."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]
