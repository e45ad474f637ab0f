"""Issue 2 "done means": unmodified MAVSDK-Python flies a real sim-vehicle in offboard.

``sim-vehicle --sysid 1`` listens on a port it binds itself (port 0, read
back from its "listening on" line); MAVSDK connects to it with ``udpout://``
and sends heartbeats, which make it the vehicle's peer (as a GCS does with
PX4 SITL's 18570). MAVSDK discovers the autopilot, reads position and
attitude, arms, sets a VelocityBodyYawspeed setpoint, starts offboard; the
flown speed and turn rate must match the command. (``--out`` streaming to a
listening GCS is tested in test_vehicle_mavlink.py; MAVSDK's ``udpin://``
cannot bind port 0, and a port picked free beforehand could be taken.)
MAVSDK is a declared test dependency: without it this test fails.
"""

from __future__ import annotations

import pytest
from mavsdk import Configuration, ConnectionResult, Mavsdk
from mavsdk_support import (
    GCS_SYSID,
    OFFBOARD_MAIN_MODE,
    flown_turn_dps,
    start_offboard,
    wait_until,
)

SPEED_MPS = 12.0
TURN_DPS = 3.0


@pytest.mark.timeout(90)
def test_mavsdk_flies_velocity_body_yawspeed(sim_vehicle) -> None:  # type: ignore[no-untyped-def]
    vehicle = sim_vehicle("--sysid", "1")
    host, port = vehicle.address
    drone = Mavsdk(Configuration.create_manual(GCS_SYSID, 190, True))  # always send heartbeats
    try:
        assert drone.add_any_connection(f"udpout://{host}:{port}") is ConnectionResult.SUCCESS
        system = drone.first_autopilot(15.0)
        assert system is not None, "MAVSDK did not discover the autopilot"
        telemetry, offboard = start_offboard(system, SPEED_MPS, TURN_DPS)
        # settle: bank and speed steps take about 2 s
        turn_dps, speeds = flown_turn_dps(telemetry, settle_s=4.0, window_s=3.0)
        assert abs(turn_dps - TURN_DPS) < 0.3, turn_dps
        assert all(abs(v - SPEED_MPS) < 0.3 for v in speeds), speeds

        offboard.stop()
        assert wait_until(lambda: int(telemetry.flight_mode()) != OFFBOARD_MAIN_MODE, 20.0)
        assert vehicle.stop() == 0
    finally:
        drone.destroy()
