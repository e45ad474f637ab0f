"""The MAVLink profile both sides speak: identities, ids, masks, texts and actuators.

One owner for every MAVLink fact that the simulated vehicle and the manager
must agree on (docs/mavlink-profile.md). Message and command ids come from
pymavlink's common dialect; what lives here is which of them we use and how.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

# --- identities -------------------------------------------------------------

GCS_SYSID = 255
"""The manager's MAVLink system id (a ground station)."""
GCS_COMPID = 190
"""The manager's component id (MAV_COMP_ID_MISSIONPLANNER)."""
VEHICLE_COMPID = mavlink2.MAV_COMP_ID_AUTOPILOT1
"""Every simulated vehicle speaks as its autopilot, component 1 (what MAVSDK discovers)."""
TRAFFIC_SYSID = 254
"""The traffic source's system id (it reports ADSB_VEHICLE for the scenario's obstacles)."""
TRAFFIC_COMPID = 156
"""The traffic source's component id (MAV_COMP_ID_ADSB)."""
MAX_VEHICLE_SYSID = 250
"""Vehicles take sysids 1..250 (251-255 are left to ground equipment)."""
AUTOPILOT_DIALECTS: tuple[str, ...] = ("px4", "ardupilot")
"""The autopilot dialects both sides speak: PX4's OFFBOARD and ArduPlane's GUIDED."""

# --- setpoints --------------------------------------------------------------

POSITION_IGNORE = 0b111
"""SET_POSITION_TARGET_LOCAL_NED type-mask bits: ignore x, y, z."""
VELOCITY_IGNORE = 0b111000
"""Type-mask bits: ignore vx, vy, vz."""
ACCELERATION_IGNORE = 0b111000000
"""Type-mask bits: ignore afx, afy, afz."""
YAW_IGNORE = 1024
"""Type-mask bit: ignore yaw."""
YAW_RATE_IGNORE = 2048
"""Type-mask bit: ignore yaw rate."""
VELOCITY_YAWRATE_MASK = POSITION_IGNORE | ACCELERATION_IGNORE | YAW_IGNORE
"""1479: velocity and yaw rate used, the rest ignored (MAVSDK's ``set_velocity_body``)."""
BODY_FRAMES = (mavlink2.MAV_FRAME_BODY_NED, mavlink2.MAV_FRAME_BODY_OFFSET_NED)
"""Frames in which ``vx`` is the forward speed (the velocity profile's frame)."""
ATTITUDE_MASK_IGNORE_RATES = 0b0000_0111
"""SET_ATTITUDE_TARGET type mask: ignore body rates, use the quaternion and thrust."""

# --- lockstep ---------------------------------------------------------------

LOCKSTEP_UNIX_USEC = 0
"""SYSTEM_TIME with ``time_unix_usec`` 0 is a lockstep message, ``time_boot_ms`` its T:
from the clock master "step to T", from a participant "done at T" (docs/lockstep.md)."""

LOCKSTEP_WAIT_S = 0.5
"""Wall time a multi-vehicle host waits for every vehicle's step request before stepping
without the silent ones (the manager itself waits 2 s for a "done")."""

# --- texts and named values -------------------------------------------------

SIGNING_TEXT_PREFIX = "Sig refused"
"""STATUSTEXT of a vehicle refusing wrongly signed frames (counts by kind follow)."""
DEPARTED_TEXT = "departed: outside the linear model's envelope"
"""STATUSTEXT (CRITICAL) a vehicle sends once when it leaves its model's envelope."""
DEPARTED_TEXT_PREFIX = "departed"
"""What the manager matches of :data:`DEPARTED_TEXT`."""
CRASHED_TEXT = "crashed: reached the ground"
"""STATUSTEXT (EMERGENCY) a nonlinear airframe sends once when it hits the ground; it stops."""
CRASHED_TEXT_PREFIX = "crashed"
"""What the manager matches of :data:`CRASHED_TEXT`."""
MRAC_DEVIATION_NAME = "MRAC_DEV"
"""NAMED_VALUE_FLOAT: |Theta_hat - Theta0|_F, the adaptive gains' distance from nominal."""
MRAC_ERROR_NAME = "MRAC_ERR"
"""NAMED_VALUE_FLOAT: |x - xm|, the reference-model tracking error (eq 14)."""

# --- actuators --------------------------------------------------------------

ACTUATOR_NAMES: tuple[str, ...] = ("elevator", "throttle", "aileron", "rudder")
"""The actuators in the paper's input order u = [delta_e, delta_T, delta_a, delta_r]
(Sec. IV); index k is MAV_CMD_INJECT_FAILURE instance k + 1."""


def actuator_instance(name: str) -> int:
    """MAV_CMD_INJECT_FAILURE instance (1..4) of actuator ``name``; ValueError if unknown."""
    return ACTUATOR_NAMES.index(name) + 1


# --- telemetry --------------------------------------------------------------

STREAM_IDS: dict[str, int] = {
    "ATTITUDE": mavlink2.MAVLINK_MSG_ID_ATTITUDE,
    "GLOBAL_POSITION_INT": mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "LOCAL_POSITION_NED": mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "VFR_HUD": mavlink2.MAVLINK_MSG_ID_VFR_HUD,
    "SYS_STATUS": mavlink2.MAVLINK_MSG_ID_SYS_STATUS,
    "SERVO_OUTPUT_RAW": mavlink2.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
    "HOME_POSITION": mavlink2.MAVLINK_MSG_ID_HOME_POSITION,
    "NAMED_VALUE_FLOAT": mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT,
    "GPS_RAW_INT": mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT,
    "BATTERY_STATUS": mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS,
    "EXTENDED_SYS_STATE": mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    "MISSION_CURRENT": mavlink2.MAVLINK_MSG_ID_MISSION_CURRENT,
}
"""The vehicle's streamable telemetry by name (NAMED_VALUE_FLOAT = the MRAC status pair)."""
GCS_STREAM_RATES_HZ: dict[str, float] = {
    "GPS_RAW_INT": 2.0,
    "BATTERY_STATUS": 0.5,
    "EXTENDED_SYS_STATE": 1.0,
    "MISSION_CURRENT": 1.0,
}
"""The ground-station streams (GPS, battery, in-air, mission progress) and their default
rates; on by default in real time, off in lockstep (docs/mavlink-profile.md)."""
