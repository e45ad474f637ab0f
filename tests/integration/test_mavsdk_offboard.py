"""Issue 2 "done means": unmodified MAVSDK-Python flies a real sim-vehicle in offboard.

``sim-vehicle --sysid 1 --out 127.0.0.1:<port>`` streams to MAVSDK listening
on ``udpin://``, as PX4 SITL does to 14540. MAVSDK discovers the autopilot,
reads position and attitude, arms, sets a VelocityBodyYawspeed setpoint,
starts offboard; the flown speed and turn rate must match the command.
"""

from __future__ import annotations

import pytest

mavsdk = pytest.importorskip("mavsdk")
from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk_support import (  # noqa: E402
    OFFBOARD_MAIN_MODE,
    flown_turn_dps,
    free_udp_port,
    start_offboard,
    wait_until,
)

SPEED_MPS = 12.0
TURN_DPS = 3.0


@pytest.mark.timeout(90)
def test_mavsdk_flies_velocity_body_yawspeed(sim_vehicle) -> None:  # type: ignore[no-untyped-def]
    port = free_udp_port()
    drone = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        assert int(drone.add_any_connection(f"udpin://127.0.0.1:{port}")) in (0, 1)
        vehicle = sim_vehicle("--sysid", "1", "--out", f"127.0.0.1:{port}")
        system = drone.first_autopilot(15.0)
        assert system is not None, "MAVSDK did not discover the autopilot"
        telemetry, offboard = start_offboard(system, SPEED_MPS, TURN_DPS)
        # settle: bank and speed steps take about 2 s
        turn_dps, speeds = flown_turn_dps(telemetry, settle_s=4.0, window_s=3.0)
        assert abs(turn_dps - TURN_DPS) < 0.3, turn_dps
        assert all(abs(v - SPEED_MPS) < 0.3 for v in speeds), speeds

        offboard.stop()
        assert wait_until(lambda: int(telemetry.flight_mode()) != OFFBOARD_MAIN_MODE, 5.0)
        assert vehicle.stop() == 0
    finally:
        drone.destroy()
