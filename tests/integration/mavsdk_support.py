"""Shared steps of the tests where unmodified MAVSDK-Python flies our vehicles.

MAVSDK 4.1 is an in-process binding: ``Mavsdk``, ``add_any_connection``,
``first_autopilot``. It discovers HEARTBEATs from component 1 only, and
offboard ``start()`` needs a COMMAND_ACK (ACCEPTED) to DO_SET_MODE.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from mavlayer.clock import wall_s, wall_sleep_s

OFFBOARD_MAIN_MODE = 7
"""mavsdk Telemetry.FlightMode.OFFBOARD."""
HOME_LAT_DEG = 47.397742
"""The vehicles' default home (PX4 SITL's)."""
GCS_SYSID = 245
"""MAVSDK's own sysid in these tests (not 255, which our MavClient uses)."""


def wait_until(cond: Callable[[], Any], timeout_s: float, poll_s: float = 0.1) -> bool:
    """Poll ``cond`` until it holds or ``timeout_s`` of wall time passed (bounded)."""
    deadline = wall_s() + timeout_s
    while wall_s() < deadline:
        if cond():
            return True
        wall_sleep_s(poll_s)
    return bool(cond())


def start_offboard(system: Any, speed_mps: float, turn_dps: float) -> tuple[Any, Any]:
    """Check position, arm, set a VelocityBodyYawspeed setpoint, enter offboard.

    Returns (telemetry, offboard) plugins; asserts each step on the way.
    """
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import Offboard, VelocityBodyYawspeed
    from mavsdk.plugins.telemetry import Telemetry

    telemetry, action, offboard = Telemetry(system), Action(system), Offboard(system)
    assert wait_until(lambda: math.isfinite(telemetry.position().latitude_deg), 15.0)
    assert abs(telemetry.position().latitude_deg - HOME_LAT_DEG) < 0.01
    # ATTITUDE is a stream of its own: its first sample may arrive after the position's
    # (seen once through two bridges and a router), so it is waited for, bounded, too.
    assert wait_until(
        lambda: (
            math.isfinite(telemetry.attitude_euler().roll_deg)
            and math.isfinite(telemetry.attitude_euler().yaw_deg)
        ),
        15.0,
    )
    action.arm()
    assert wait_until(lambda: telemetry.armed(), 10.0)
    offboard.set_velocity_body(VelocityBodyYawspeed(speed_mps, 0.0, 0.0, turn_dps))
    offboard.start()
    assert wait_until(lambda: int(telemetry.flight_mode()) == OFFBOARD_MAIN_MODE, 10.0)
    return telemetry, offboard


def flown_turn_dps(
    telemetry: Any, settle_s: float, window_s: float, timeout_s: float = 60.0
) -> tuple[float, list[float]]:
    """The turn rate flown over ``window_s`` after ``settle_s``, and the airspeeds seen.

    Both spans are the vehicle's own time (ATTITUDE time_boot_ms): a loaded
    machine that slows the vehicle down, or the test, changes neither what
    is measured nor how long the vehicle had to settle (bounded by ``timeout_s``).
    """

    def vehicle_s() -> float:
        return float(telemetry.attitude_euler().timestamp_us) / 1e6

    start_s = vehicle_s()
    assert wait_until(lambda: vehicle_s() >= start_s + settle_s, timeout_s), "vehicle stalled"
    yaw0 = telemetry.heading().heading_deg
    t0 = vehicle_s()
    speeds: list[float] = []

    def sample() -> bool:
        speeds.append(telemetry.fixedwing_metrics().airspeed_m_s)
        return vehicle_s() >= t0 + window_s

    assert wait_until(sample, timeout_s, poll_s=0.2), "vehicle stalled"
    yaw1 = telemetry.heading().heading_deg
    dt_s = vehicle_s() - t0
    return ((yaw1 - yaw0 + 180.0) % 360.0 - 180.0) / dt_s, speeds
