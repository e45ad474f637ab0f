"""The JSBSim airframe behind the inner loop (airframe.py, jsbsim_model.py, jsbsim_fleet.py).

Figures quoted in the docstrings were measured with jsbsim 1.3.3 on small-uav at
25 m/s, 100 m above the ground; bounds are about 3x looser.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavlayer.errors import MavformError
from sim_vehicle.dynamics import jsbsim_model as jm
from sim_vehicle.dynamics.aircraft import (
    IDX_ALPHA,
    IDX_BETA,
    IDX_P,
    IDX_PHI,
    IDX_Q,
    IDX_R,
    IDX_THETA,
    IDX_U,
)
from sim_vehicle.dynamics.airframe import AirframeError, check_airframe, make_fleet, parse_airframe
from sim_vehicle.dynamics.fleet import Fleet, InitialState, VehicleConfig
from sim_vehicle.dynamics.jsbsim_fleet import JsbsimFleet, JsbsimOptions
from sim_vehicle.dynamics.mixed_fleet import MixedFleet
from sim_vehicle.dynamics.weather import Weather

CRUISE_MPS = 25.0
UAV = "jsbsim:small-uav"


def _fleet(n: int = 1, **config: object) -> JsbsimFleet:
    cfg = VehicleConfig(trim_speed_mps=CRUISE_MPS, **config)  # type: ignore[arg-type]
    fleet = make_fleet(cfg, [InitialState(east_m=60.0 * i) for i in range(n)], UAV)
    assert isinstance(fleet, JsbsimFleet)
    return fleet


def test_trim_at_cruise_is_level_flight_within_the_envelope() -> None:
    """Measured: alpha 5.1 deg, throttle 0.28, elevator -6.6 deg, residual 4e-9, 3 steps."""
    tp = jm.trim("small-uav", CRUISE_MPS, 100.0)
    assert tp.residual < 1e-6
    assert 0.0 < math.degrees(tp.alpha_rad) < 10.0
    assert tp.theta_rad == tp.alpha_rad
    assert 0.1 < tp.throttle < 0.6
    assert abs(math.degrees(tp.elevator_rad)) < 15.0
    assert abs(math.degrees(tp.beta_rad)) < 0.5  # propeller torque only
    assert abs(math.degrees(tp.aileron_rad)) < 2.0


def test_trim_does_not_depend_on_what_came_before() -> None:
    """Each trim starts a fresh JSBSim (engine from rest): bit-identical in any order."""
    first = jm.trim("small-uav", CRUISE_MPS, 100.0)
    jm.trim.cache_clear()
    jm.trim("small-uav", 20.0, 100.0)
    again = jm.trim("small-uav", CRUISE_MPS, 100.0)
    assert again == first and again is not first


@pytest.mark.parametrize("speed_mps", [10.0, 60.0])
def test_trim_outside_the_envelope_is_refused(speed_mps: float) -> None:
    """small-uav trims from about 15 to 39 m/s at 100 m: 10 m/s is below, 60 m/s above."""
    with pytest.raises(AirframeError, match="cannot trim small-uav"):
        jm.trim("small-uav", speed_mps, 100.0)


def test_linearisation_has_the_papers_structure() -> None:
    lin = jm.linearise("small-uav", CRUISE_MPS, 100.0)
    a, b = lin.a, lin.b
    assert a.shape == (8, 8) and b.shape == (8, 4)
    # Block diagonal: longitudinal (u, alpha, q, theta) and lateral (beta, p, r, phi).
    assert not a[:4, 4:].any() and not a[4:, :4].any()
    assert not b[:4, 2:].any() and not b[4:, :2].any()
    # Kinematic rows: theta' = q; phi' = p + tan(theta0) r.
    np.testing.assert_allclose(a[IDX_THETA], [0, 0, 1, 0, 0, 0, 0, 0], atol=1e-6)
    tan0 = math.tan(lin.trim.theta_rad)
    np.testing.assert_allclose(a[IDX_PHI], [0, 0, 0, 0, 0, 1, tan0, 0], atol=1e-6)
    assert not b[IDX_THETA].any() and not b[IDX_PHI].any()
    # Signs of a conventional aircraft, as in the paper's model.
    assert a[IDX_Q, IDX_ALPHA] < 0.0  # static stability
    assert a[IDX_Q, IDX_Q] < 0.0 and a[IDX_P, IDX_P] < 0.0 and a[IDX_R, IDX_R] < 0.0  # damping
    assert a[IDX_R, IDX_BETA] > 0.0  # weathercock stability
    assert a[IDX_U, IDX_THETA] == pytest.approx(-9.8, abs=0.2)  # -g
    assert b[IDX_Q, 0] < 0.0 and b[IDX_U, 1] > 0.0 and b[IDX_P, 2] > 0.0
    # What the reduction dropped is small (propeller torque and gyroscopic couple: 5 %).
    assert lin.dropped_coupling < 0.15
    # The full linearisation's open-loop modes are stable or slow (the spiral mode).
    assert np.max(np.linalg.eigvals(a).real) < 0.05


def test_design_on_the_linearisation_is_stable() -> None:
    fleet = _fleet()
    assert np.max(np.abs(np.linalg.eigvals(fleet._design.am))) < 1.0
    assert fleet.airframe == UAV
    assert fleet.config.mrac_gamma == JsbsimOptions().mrac_gamma
    low, high = fleet.speed_range_mps  # the trimmable 15..39 m/s, 1.2 x the lowest
    assert 16.0 < low < 20.0 and 36.0 < high < 41.0
    fleet.command_velocity(0, 12.5, 0.0)  # 0.5 x trim, below the stall
    assert fleet.reference[0, 0] == 0.0  # (the prefilter moves it at the next step)
    fleet.step()
    assert fleet._r_cmd[0, 0] == pytest.approx(low - CRUISE_MPS)


def test_straight_flight_stays_trimmed_and_does_not_adapt() -> None:
    fleet = _fleet()
    for _ in range(500):
        fleet.step()
    assert fleet.airspeed_mps[0] == pytest.approx(CRUISE_MPS, abs=0.01)
    assert abs(fleet.down_m[0]) < 0.05
    assert fleet.north_m[0] == pytest.approx(CRUISE_MPS * 5.0, rel=1e-3)
    assert fleet.mrac_gain_norm[0] == 0.0
    assert fleet.pitch_rad[0] == pytest.approx(fleet.linearisation.trim.theta_rad, abs=1e-3)


def test_bank_step_tracks_with_altitude_and_turn_coordination() -> None:
    """Measured: 2 % of 30 deg in 0.57 s, no overshoot, turn rate 1.8 % under g tan(phi) / v
    (sideslip 0.02 deg), altitude within 0.9 m."""
    fleet = _fleet()
    fleet.command_attitude(0, math.radians(30.0), CRUISE_MPS)
    bank = []
    max_dev_m = 0.0
    for _ in range(600):
        fleet.step()
        bank.append(fleet.bank_rad[0])
        max_dev_m = max(max_dev_m, abs(fleet.down_m[0]))
    bank_deg = np.degrees(bank)
    assert abs(bank_deg[200] - 30.0) < 1.0  # at 2 s
    assert np.all(np.abs(bank_deg[200:] - 30.0) < 1.0)
    assert bank_deg.max() < 31.0
    coordinated = 9.80665 * math.tan(fleet.bank_rad[0]) / fleet.airspeed_mps[0]
    assert fleet.turn_rate_rps[0] == pytest.approx(coordinated, rel=0.05)
    assert abs(math.degrees(fleet.state[0, IDX_BETA])) < 1.0
    assert max_dev_m < 2.7


def test_speed_step_settles() -> None:
    """Measured: 25 -> 27 m/s within 0.014 m/s after 15 s, altitude within 2.4 m."""
    fleet = _fleet()
    fleet.command_velocity(0, 27.0, 0.0)
    max_dev_m = 0.0
    for _ in range(1500):
        fleet.step()
        max_dev_m = max(max_dev_m, abs(fleet.down_m[0]))
    assert fleet.airspeed_mps[0] == pytest.approx(27.0, abs=0.05)
    assert max_dev_m < 7.0


def _stuck_aileron(adaptive: bool, seconds: float = 40.0) -> tuple[float, float, bool]:
    """(RMS bank over the last 20 s in deg, largest |x|, departed) after a 20 deg aileron at 1 s."""
    fleet = _fleet(adaptive=adaptive)
    bank = []
    largest = 0.0
    for k in range(int(seconds / fleet.dt_s)):
        if k == 100:
            fleet.inject_fault(0, 2, math.radians(20.0))
        fleet.step()
        bank.append(fleet.bank_rad[0])
        largest = max(largest, float(np.abs(fleet.state[0]).max()))
    tail = np.array(bank[-2000:])
    return math.degrees(float(np.sqrt(np.mean(tail**2)))), largest, bool(fleet.departed[0])


def test_stuck_aileron_mrac_bounded_and_better_than_fixed_gain() -> None:
    """Measured (20 deg aileron at 1 s): MRAC 0.80 deg RMS bank, fixed gain 9.09 deg."""
    mrac_rms, mrac_largest, mrac_departed = _stuck_aileron(True)
    base_rms, _, base_departed = _stuck_aileron(False)
    assert not mrac_departed and not base_departed
    assert mrac_largest < 1.0
    assert mrac_rms < 2.5
    assert base_rms > 3.0 * mrac_rms


def test_stuck_surface_angles_are_absolute() -> None:
    fleet = _fleet()
    fleet.inject_fault(0, 0, None)  # where it is: the trim elevator
    assert fleet.actuator_rad[0, 0] == pytest.approx(fleet.linearisation.trim.elevator_rad)
    fleet.inject_fault(0, 2, math.radians(20.0))
    fleet.step()
    assert fleet.actuator_rad[0, 2] == pytest.approx(math.radians(20.0))
    assert fleet.fault_mask[0].tolist() == [True, False, True, False]
    with pytest.raises(ValueError, match="beyond"):
        fleet.inject_fault(0, 3, math.radians(50.0))
    fleet.clear_fault(0, 2)
    assert fleet.fault_mask[0].tolist() == [True, False, False, False]


def test_crash_is_latched_and_stops_the_vehicle() -> None:
    """A stuck nose-down elevator: measured departed at 5.1 s, on the ground at 5.6 s."""
    fleet = _fleet(2)
    fleet.inject_fault(0, 0, math.radians(2.0))  # 8.6 deg nose down of trim
    for _ in range(1200):
        fleet.step()
        if fleet.crashed[0]:
            break
    assert fleet.crashed[0] and fleet.departed[0]
    assert fleet.time_s < 12.0
    assert fleet.down_m[0] == pytest.approx(100.0, abs=2.0)  # home is 100 m above the ground
    where = (float(fleet.north_m[0]), float(fleet.east_m[0]), float(fleet.down_m[0]))
    for _ in range(100):
        fleet.step()
    assert (float(fleet.north_m[0]), float(fleet.east_m[0]), float(fleet.down_m[0])) == where
    assert fleet.airspeed_mps[0] == 0.0 and fleet.turn_rate_rps[0] == 0.0
    assert not fleet.adaptive[0]
    # The other vehicle flies on.
    assert not fleet.crashed[1] and fleet.airspeed_mps[1] == pytest.approx(CRUISE_MPS, abs=0.05)


def test_reruns_are_identical_and_the_seed_matters() -> None:
    weather = Weather(
        wind_north_mps=3.0, turbulence="milspec", turbulence_wind_20ft_mps=5.0, seed=7
    )

    def run(w: Weather) -> bytes:
        cfg = VehicleConfig(trim_speed_mps=CRUISE_MPS)
        fleet = make_fleet(cfg, [InitialState(), InitialState(east_m=80.0)], UAV, weather=w)
        fleet.inject_fault(1, 2, math.radians(10.0))
        out = b""
        for _ in range(300):
            fleet.step()
            out += fleet.state.tobytes() + fleet.north_m.tobytes() + fleet.east_m.tobytes()
        return out

    first = run(weather)
    assert run(weather) == first
    assert (
        run(Weather(wind_north_mps=3.0, turbulence="milspec", turbulence_wind_20ft_mps=5.0, seed=8))
        != first
    )


def test_steady_wind_moves_the_track_not_the_airspeed() -> None:
    cfg = VehicleConfig(trim_speed_mps=CRUISE_MPS)
    fleet = make_fleet(cfg, [InitialState()], UAV, weather=Weather(wind_east_mps=5.0))
    assert fleet.airspeed_mps[0] == pytest.approx(CRUISE_MPS, abs=1e-6)
    for _ in range(500):
        fleet.step()
    assert fleet.airspeed_mps[0] == pytest.approx(CRUISE_MPS, abs=0.3)
    assert fleet.velocity_east_mps[0] == pytest.approx(5.0, abs=0.3)
    assert fleet.east_m[0] == pytest.approx(25.0, abs=2.0)
    assert abs(fleet.yaw_rad[0]) < math.radians(2.0)  # it crabs: course != yaw
    assert fleet.heading_rad[0] == pytest.approx(math.atan2(5.0, 25.0), abs=0.02)


@pytest.mark.parametrize(
    "name", ["jsbsim:no-such-aircraft", "jsbsim:../c172p", "jsbsim:", "Linear", "c172p", ""]
)
def test_unknown_or_malformed_airframes_are_refused(name: str) -> None:
    with pytest.raises(AirframeError) as info:
        check_airframe(name)
    assert isinstance(info.value, MavformError)
    assert "\n" not in str(info.value)


def test_airframe_names() -> None:
    assert parse_airframe("linear").name == "linear"
    assert parse_airframe(" jsbsim:small-uav ").model == "small-uav"
    assert check_airframe("jsbsim:c172p").model == "c172p"  # shipped with the jsbsim wheel
    assert "small-uav" in jm.available_models()


def test_linear_airframe_is_the_papers_fleet_unchanged() -> None:
    initial = [InitialState(east_m=100.0), InitialState(north_m=-100.0)]
    a = make_fleet(VehicleConfig(), initial, "linear")
    b = Fleet(VehicleConfig(), initial)
    assert type(a) is Fleet and a.airframe == "linear"
    for f in (a, b):
        f.inject_fault(1, 2, math.radians(20.0))
        for _ in range(300):
            f.step()
    assert a.state.tobytes() == b.state.tobytes()
    assert a.north_m.tobytes() == b.north_m.tobytes()
    assert not a.crashed.any()
    with pytest.raises(AirframeError, match="JSBSim"):
        make_fleet(VehicleConfig(), initial, "linear", weather=Weather(wind_east_mps=1.0))


def test_a_shipped_model_flies_by_name() -> None:
    """c172p at 50 m/s, 1000 m: straight flight holds (the design is made on its own trim)."""
    cfg = VehicleConfig(trim_speed_mps=50.0)
    opts = JsbsimOptions(home_height_m=1000.0, speed_range_mps=(35.0, 65.0))
    fleet = make_fleet(cfg, [InitialState()], "jsbsim:c172p", jsbsim=opts)
    for _ in range(300):
        fleet.step()
    assert fleet.airspeed_mps[0] == pytest.approx(50.0, abs=0.5)
    assert not fleet.departed[0]
    assert abs(fleet.down_m[0]) < 2.0


def test_starting_under_the_ground_is_refused() -> None:
    with pytest.raises(AirframeError, match="ground"):
        make_fleet(VehicleConfig(trim_speed_mps=CRUISE_MPS), [InitialState(down_m=150.0)], UAV)


def test_per_vehicle_airframes_make_a_mixed_fleet_in_the_callers_order() -> None:
    cfg = VehicleConfig(trim_speed_mps=CRUISE_MPS)
    initial = [InitialState(), InitialState(east_m=100.0), InitialState(east_m=200.0)]
    mixed = make_fleet(cfg, initial, [UAV, "linear", UAV])
    alone_linear = make_fleet(cfg, [initial[1]], "linear")
    alone_uav = make_fleet(cfg, [initial[0], initial[2]], UAV)
    assert isinstance(mixed, MixedFleet)
    assert [mixed.airframe_of(i) for i in range(3)] == [UAV, "linear", UAV]
    for f in (mixed, alone_uav):
        f.command_velocity(1 if f is alone_uav else 2, CRUISE_MPS, 0.1)
    mixed.command_velocity(1, 27.0, 0.0)
    alone_linear.command_velocity(0, 27.0, 0.0)
    mixed.inject_fault(0, 2, math.radians(10.0))
    alone_uav.inject_fault(0, 2, math.radians(10.0))
    for _ in range(200):
        for f in (mixed, alone_linear, alone_uav):
            f.step()
    assert mixed.time_s == pytest.approx(2.0)
    assert mixed.state[1].tobytes() == alone_linear.state[0].tobytes()
    assert mixed.state[[0, 2]].tobytes() == alone_uav.state.tobytes()
    assert mixed.north_m[[0, 2]].tobytes() == alone_uav.north_m.tobytes()
    assert mixed.fault_mask[0, 2] and not mixed.fault_mask[1:].any()
    assert mixed.crashed.shape == (3,)
    with pytest.raises(AirframeError, match="airframes for"):
        make_fleet(cfg, initial, [UAV, "linear"])
