"""Issue 10 "done means": unmodified MAVSDK-Python flies a JSBSim airframe in offboard.

``sim-vehicle --sysid 1 --airframe jsbsim:small-uav --out 127.0.0.1:<port>``
is the 6-DOF nonlinear Aerosonde at its 25 m/s cruise behind the same
endpoint. MAVSDK discovers it, reads position and attitude, arms, sets a
VelocityBodyYawspeed setpoint and starts offboard; the flown turn rate must
be within 30% and the airspeed within 1.5 m/s of the command.

Measured (jsbsim 1.3.3): commanded 22 m/s and 6 deg/s, flown 6.24 deg/s and
21.6..22.2 m/s airspeed over 4 s, after 8 s of settling.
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

SPEED_MPS = 22.0
TURN_DPS = 6.0


@pytest.mark.timeout(120)
def test_mavsdk_flies_a_jsbsim_small_uav(sim_vehicle) -> None:  # type: ignore[no-untyped-def]
    port = free_udp_port()
    drone = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        assert int(drone.add_any_connection(f"udpin://127.0.0.1:{port}")) in (0, 1)
        vehicle = sim_vehicle(
            "--sysid", "1", "--airframe", "jsbsim:small-uav", "--out", f"127.0.0.1:{port}"
        )
        system = drone.first_autopilot(20.0)
        assert system is not None, "MAVSDK did not discover the autopilot"
        telemetry, offboard = start_offboard(system, SPEED_MPS, TURN_DPS)
        turn_dps, speeds = flown_turn_dps(telemetry, settle_s=8.0, window_s=4.0)
        print(f"flown {turn_dps:.2f} deg/s, airspeeds {min(speeds):.2f}..{max(speeds):.2f} m/s")
        assert abs(turn_dps - TURN_DPS) < 0.3 * TURN_DPS, turn_dps
        assert all(abs(v - SPEED_MPS) < 1.5 for v in speeds), speeds

        offboard.stop()
        assert wait_until(lambda: int(telemetry.flight_mode()) != OFFBOARD_MAIN_MODE, 5.0)
        assert vehicle.stop() == 0
    finally:
        drone.destroy()
