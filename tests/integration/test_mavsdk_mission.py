"""Issue 14 "done means": MAVSDK's mission plugin uploads, downloads and flies a mission.

Unmodified MAVSDK-Python (4.1) against a real ``sim-vehicle`` in real time,
its port bound at 0 and read back (as in test_mavsdk_offboard.py): a plan of
two waypoints is uploaded, downloaded back equal, started (MAVSDK sets PX4's
AUTO.MISSION), flown to its end (``is_mission_finished`` from MISSION_CURRENT's
mission_state), the vehicle then circles the last waypoint; the plan is
cleared. Waits are bounded (wall time only stops a wait that would never end).
"""

from __future__ import annotations

import math

import pytest
from mavsdk import Configuration, ConnectionResult, Mavsdk
from mavsdk_support import GCS_SYSID, HOME_LAT_DEG, wait_until

from mavlayer.geodesy import LocalFrame

HOME = (HOME_LAT_DEG, 8.545594, 488.0)
FRAME = LocalFrame(*HOME)
CORNERS_M = ((120.0, 0.0), (120.0, 120.0))
"""The plan's waypoints (north, east of home); the vehicle starts at home heading north."""
MISSION_MAIN_MODE = 4
"""mavsdk Telemetry.FlightMode.MISSION."""


@pytest.mark.timeout(180)
def test_mavsdk_uploads_downloads_and_flies_a_mission(sim_vehicle) -> None:  # type: ignore[no-untyped-def]
    from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan
    from mavsdk.plugins.telemetry import Telemetry

    vehicle = sim_vehicle("--sysid", "1")
    host, port = vehicle.address
    drone = Mavsdk(Configuration.create_manual(GCS_SYSID, 190, True))
    try:
        assert drone.add_any_connection(f"udpout://{host}:{port}") is ConnectionResult.SUCCESS
        system = drone.first_autopilot(15.0)
        assert system is not None, "MAVSDK did not discover the autopilot"
        telemetry, mission = Telemetry(system), Mission(system)
        assert wait_until(lambda: math.isfinite(telemetry.position().latitude_deg), 15.0)
        points = [FRAME.to_geodetic(n, e, 0.0) for n, e in CORNERS_M]
        items = [
            MissionItem(
                latitude_deg=float(lat),
                longitude_deg=float(lon),
                relative_altitude_m=30.0,
                speed_m_s=10.0,
                is_fly_through=True,
            )
            for lat, lon, _alt in points
        ]
        mission.upload_mission(MissionPlan(items))
        back = mission.download_mission().mission_items
        assert len(back) == len(items)
        for got, sent in zip(back, items, strict=True):
            assert abs(got.latitude_deg - sent.latitude_deg) < 1e-6
            assert abs(got.longitude_deg - sent.longitude_deg) < 1e-6
            assert got.speed_m_s == pytest.approx(10.0)
        mission.start_mission()
        assert wait_until(lambda: int(telemetry.flight_mode()) == MISSION_MAIN_MODE, 10.0)
        # 120 m, a quarter turn and 120 m at 10 m/s: about 30 s of flight.
        assert wait_until(mission.is_mission_finished, 120.0, poll_s=0.5), "mission not finished"
        progress = mission.mission_progress()
        assert progress.total == len(items)

        # Circling the last waypoint at NAV_LOITER_RAD (100 m), in vehicle time.
        def vehicle_s() -> float:
            return float(telemetry.attitude_euler().timestamp_us) / 1e6

        t0 = vehicle_s()
        last_n, last_e = CORNERS_M[-1]
        distances: list[float] = []

        def sample() -> bool:
            pos = telemetry.position_velocity_ned().position
            if vehicle_s() > t0 + 20.0:  # joined the circle by then
                distances.append(math.hypot(pos.north_m - last_n, pos.east_m - last_e))
            return vehicle_s() > t0 + 32.0  # 12 s on the circle: 24 samples

        assert wait_until(sample, 90.0, poll_s=0.5), "vehicle stalled"
        assert distances and all(70.0 < d < 130.0 for d in distances), distances
        mission.clear_mission()
        assert mission.download_mission().mission_items == []
        assert vehicle.stop() == 0
    finally:
        drone.destroy()
