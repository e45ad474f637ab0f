"""Issue 2 "done means": unmodified MAVSDK-Python flies a real sim-vehicle in offboard.

``sim-vehicle --sysid 1 --out 127.0.0.1:<port>`` streams to MAVSDK listening
on ``udpin://``, as PX4 SITL does to 14540. MAVSDK discovers the autopilot,
reads position and attitude, arms, sets a VelocityBodyYawspeed setpoint,
starts offboard; the flown speed and turn rate must match the command.
"""

from __future__ import annotations

import math
import socket

import pytest

from mavform.clock import wall_s

mavsdk = pytest.importorskip("mavsdk")
from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.offboard import Offboard, VelocityBodyYawspeed  # noqa: E402
from mavsdk.plugins.telemetry import Telemetry  # noqa: E402

SPEED_MPS = 12.0
TURN_DPS = 3.0
OFFBOARD_MAIN_MODE = 7  # mavsdk Telemetry.FlightMode.OFFBOARD


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait(cond, timeout_s: float, poll) -> bool:  # type: ignore[no-untyped-def]
    deadline = wall_s() + timeout_s
    while wall_s() < deadline:
        if cond():
            return True
        poll(0.1)
    return bool(cond())


@pytest.mark.timeout(90)
def test_mavsdk_flies_velocity_body_yawspeed(sim_vehicle) -> None:  # type: ignore[no-untyped-def]
    from mavform.clock import wall_sleep_s

    port = _free_udp_port()
    drone = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        assert int(drone.add_any_connection(f"udpin://127.0.0.1:{port}")) in (0, 1)
        vehicle = sim_vehicle("--sysid", "1", "--out", f"127.0.0.1:{port}")
        system = drone.first_autopilot(15.0)
        assert system is not None, "MAVSDK did not discover the autopilot"
        telemetry, action, offboard = Telemetry(system), Action(system), Offboard(system)

        assert _wait(lambda: math.isfinite(telemetry.position().latitude_deg), 10.0, wall_sleep_s)
        position = telemetry.position()
        assert abs(position.latitude_deg - 47.397742) < 0.01
        attitude = telemetry.attitude_euler()
        assert math.isfinite(attitude.roll_deg) and math.isfinite(attitude.yaw_deg)

        action.arm()
        assert _wait(lambda: telemetry.armed(), 5.0, wall_sleep_s)
        offboard.set_velocity_body(VelocityBodyYawspeed(SPEED_MPS, 0.0, 0.0, TURN_DPS))
        offboard.start()
        assert _wait(lambda: int(telemetry.flight_mode()) == OFFBOARD_MAIN_MODE, 5.0, wall_sleep_s)

        wall_sleep_s(4.0)  # settle: bank and speed steps take about 2 s
        yaw0 = telemetry.heading().heading_deg
        t0 = telemetry.attitude_euler().timestamp_us
        speeds = []
        for _ in range(15):
            wall_sleep_s(0.2)
            speeds.append(telemetry.fixedwing_metrics().airspeed_m_s)
        yaw1 = telemetry.heading().heading_deg
        t1 = telemetry.attitude_euler().timestamp_us
        dt_s = (t1 - t0) / 1e6  # simulation time from the vehicle's time_boot_ms
        assert dt_s > 2.0
        turn_dps = ((yaw1 - yaw0 + 180.0) % 360.0 - 180.0) / dt_s
        assert abs(turn_dps - TURN_DPS) < 0.3, turn_dps
        assert all(abs(v - SPEED_MPS) < 0.3 for v in speeds), speeds

        offboard.stop()
        assert _wait(lambda: int(telemetry.flight_mode()) != OFFBOARD_MAIN_MODE, 5.0, wall_sleep_s)
        assert vehicle.stop() == 0
    finally:
        drone.destroy()
