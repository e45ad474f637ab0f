"""The airframe seam wired end to end, without sockets (issue 10, phase 2).

A name, a JSBSim option or a weather key travels from the scenario file (or
``mavform run --airframe``, or ``sim-vehicle --airframe``/``--config``) to the
fleet the vehicle flies, and its telemetry is built from that airframe:
each hop is checked here, and that a misspelt key or model is refused in one
line (exit code 2 at the command lines) rather than silently ignored.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mavform.cli import main as mavform_main
from mavform.link.messages import statustext_event
from mavform.running import runner
from mavform.running.errors import RunError
from mavform.running.vehicles import check_airframes, fleet_settings, vehicle_config_toml
from mavform.scenario import loader
from mavform.scenario.loader import ScenarioError, load_scenario, parse_scenario
from mavlayer.codec import MavlinkCodec
from mavlayer.profile import CRASHED_TEXT
from sim_vehicle import cli
from sim_vehicle.dynamics import weather as weather_mod
from sim_vehicle.dynamics.airframe import make_fleet
from sim_vehicle.dynamics.fleet import InitialState, VehicleConfig
from sim_vehicle.dynamics.jsbsim_fleet import JsbsimFleet, JsbsimOptions
from sim_vehicle.endpoint.host import VehicleHost
from sim_vehicle.endpoint.param_protocol import params_for_config
from sim_vehicle.endpoint.vehicle_endpoint import VehicleIdentity

UAV = "jsbsim:small-uav"


# -- names of the keys on every side agree ---------------------------------------------------


def test_config_file_keys_are_the_option_fields() -> None:
    options = {f.name for f in dataclasses.fields(JsbsimOptions)}
    assert set(cli._JSBSIM_KEYS) == options
    assert {f.name for f in dataclasses.fields(loader.JsbsimSettings)} == options
    weather = {f.name for f in dataclasses.fields(weather_mod.Weather)}
    assert set(cli._WEATHER_KEYS) == weather
    assert {f.name for f in dataclasses.fields(loader.WeatherConfig)} == weather - {"seed"}
    assert set(loader.TURBULENCE_MODELS) == set(weather_mod.TURBULENCE_MODELS)


# -- the scenario file -----------------------------------------------------------------------

BASE = load_scenario("paper-s2")


def _toml(extra_scenario: str = "", leader: str = "", tail: str = "") -> str:
    return f"""
[scenario]
name = "t"
duration_s = 10.0
seed = 7
{extra_scenario}
[leader]
sysid = 1
start = {{ north_m = 0.0, east_m = 0.0 }}
speed_mps = 25.0
{leader}
[[follower]]
sysid = 2
start = {{ north_m = -50.0, east_m = 0.0 }}
slot = {{ forward_m = -50.0, lateral_m = 0.0 }}
airframe = "linear"
{tail}
"""


def test_scenario_airframes_fleet_wide_and_per_vehicle() -> None:
    s = parse_scenario(_toml('airframe = "jsbsim:small-uav"'))
    assert s.airframes == (UAV, "linear")
    assert s.with_airframe("linear").airframes == ("linear", "linear")
    assert parse_scenario(_toml()).airframes == ("linear", "linear")
    assert BASE.airframes == ("linear",) * 3


@pytest.mark.parametrize(
    ("text", "key"),
    [
        (_toml('airframe = "jsbsim"'), "scenario.airframe"),
        (_toml(leader='airframe = "x-plane"'), "leader.airframe"),
        (_toml(tail="[jsbsim]\nsubstep = 2"), "jsbsim.substep"),
        (_toml(tail="[jsbsim]\nspeed_range_mps = [30.0, 20.0]"), "jsbsim.speed_range_mps"),
        (_toml(tail='[weather]\nturbulence = "dryden"'), "weather.turbulence"),
        (_toml(tail="[weather]\nseed = 3"), "weather.seed"),
    ],
)
def test_bad_airframe_keys_name_the_key(text: str, key: str) -> None:
    with pytest.raises(ScenarioError, match=f"^{key}"):
        parse_scenario(text)


def test_an_unknown_model_is_a_run_error_before_anything_starts(tmp_path: Path) -> None:
    scenario = parse_scenario(_toml('airframe = "jsbsim:no-such-plane"'))
    with pytest.raises(RunError, match="vehicle 1: unknown JSBSim model 'no-such-plane'"):
        check_airframes(scenario)
    windy = parse_scenario(_toml(tail="[weather]\nwind_east_mps = 3.0").replace("linear", "linear"))
    with pytest.raises(RunError, match="wind"):
        check_airframes(windy)


def test_mavform_run_airframe_errors_are_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    argv = ["run", "paper-s1", "--no-bus", "--out", str(out), "--airframe"]
    assert mavform_main.main([*argv, "jsbsim:no-such-plane"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown JSBSim model 'no-such-plane'" in err
    assert not out.exists()
    assert mavform_main.main([*argv, "boeing"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("mavform: error: --airframe: airframe:")


# -- scenario -> vehicle-config.toml and command lines -> sim-vehicle -------------------------


def test_vehicle_config_carries_jsbsim_and_the_seeded_weather(tmp_path: Path) -> None:
    scenario = parse_scenario(
        _toml(
            'airframe = "jsbsim:small-uav"',
            tail="[jsbsim]\nsubsteps = 2\nspeed_range_mps = [20, 30]\n"
            '[weather]\nwind_east_mps = -2.5\nturbulence = "milspec"\n'
            "turbulence_wind_20ft_mps = 4.0\nturbulence_severity = 4",
        )
    )
    path = tmp_path / "vehicle-config.toml"
    path.write_text(vehicle_config_toml(scenario), encoding="utf-8")
    file_cfg = cli.load_config(str(path))
    options, weather = fleet_settings(scenario)
    assert file_cfg.jsbsim is not None and file_cfg.weather is not None
    assert (JsbsimOptions(**file_cfg.jsbsim), weather_mod.Weather(**file_cfg.weather)) == (
        options,
        weather,
    )
    assert options == JsbsimOptions(substeps=2, speed_range_mps=(20.0, 30.0))
    assert weather is not None and weather.seed == 7 and weather.wind_east_mps == -2.5
    # The linear airframe's file is what it always was: no [jsbsim], no [weather].
    assert "[jsbsim]" not in vehicle_config_toml(BASE)


def test_runner_command_lines_carry_the_airframes() -> None:
    s1 = load_scenario("jsbsim-s1")
    one = cli.parse_launch(runner.vehicle_argv(s1, 2, True, []))
    assert one.airframe == UAV and one.vehicles[0].airframe is None
    mixed = parse_scenario(_toml('airframe = "jsbsim:small-uav"'))
    hosted = cli.parse_launch(runner.host_argv(mixed, mixed.sysids, True, []))
    assert [v.airframe for v in hosted.vehicles] == [UAV, "linear"]
    assert hosted.airframe is None
    paper = cli.parse_launch(runner.vehicle_argv(BASE, 2, True, []))
    assert paper.airframe is None and paper.vehicles[0].airframe is None


def test_a_respawned_vehicle_starts_within_its_airframes_speed_range() -> None:
    """The respawn's dead-reckoned speed is clamped into what sim-vehicle --speed accepts."""
    from mavform.running.vehicles import speed_range_mps, start_speed_mps

    assert speed_range_mps(BASE, 2) == (5.0, 20.0)
    lo, hi = speed_range_mps(load_scenario("jsbsim-s2"), 3)
    assert 15.0 < lo < 25.0 < hi < 45.0  # small-uav trims from about 15 to 39 m/s
    assert lo <= start_speed_mps(10.0, (lo, hi), 25.0) <= hi
    assert start_speed_mps(math.nan, (lo, hi), 25.0) == 25.0
    assert start_speed_mps(math.nan) == 10.0 and start_speed_mps(30.0) < 20.0


def test_config_file_airframe_by_sysid(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text('[airframe]\ndefault = "linear"\n3 = "jsbsim:small-uav"\n', encoding="utf-8")
    cfg = cli.load_config(str(path))
    launch = cli.parse_launch(["--vehicle", "2:0,0,0", "--vehicle", "3:0,50,0"])
    assert cli._airframes(launch, cfg) == ["linear", UAV]
    forced = cli.parse_launch(["--vehicle", "2:0,0,0", "--vehicle", "3:0,50,0", "--airframe", UAV])
    assert cli._airframes(forced, cfg) == [UAV, UAV]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--sysid", "1", "--airframe", "jsbsim:nope"], "unknown JSBSim model 'nope'"),
        (["--sysid", "1", "--airframe", "yak"], "unknown airframe 'yak'"),
        (["--vehicle", "1:0,0,0@jsbsim:nope"], "unknown JSBSim model 'nope'"),
        (["--sysid", "1", "--airframe", UAV, "--speed", "12"], "cannot trim small-uav at 12"),
        (["--sysid", "1", "--airframe", UAV, "--speed", "45"], "cannot trim small-uav at 45"),
    ],
)
def test_sim_vehicle_airframe_errors_are_one_line_and_exit_2(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("sim-vehicle: error: ") and message in err


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[jsbsim]\nsubsteps = 2.5\n", "jsbsim.substeps has the wrong type"),
        ("[jsbsim]\nhome_height = 50\n", "unknown key home_height"),
        ("[weather]\nwind_north = 1\n", "unknown key wind_north"),
        ('airframe = "jsbsim:nope"\n', "unknown JSBSim model"),
        ("[airframe]\nleader = 'linear'\n", "keys are sysids or 'default'"),
    ],
)
def test_config_file_airframe_errors(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "c.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(cli.UsageError, match=message):
        cli.load_config(str(path))


# -- the endpoint builds a JSBSim vehicle's telemetry from its airframe ----------------------


def _jsbsim_host(wind_east_mps: float = 0.0) -> VehicleHost:
    cfg = VehicleConfig(trim_speed_mps=25.0)
    weather = weather_mod.Weather(wind_east_mps=wind_east_mps) if wind_east_mps else None
    fleet = make_fleet(cfg, [InitialState()], UAV, weather=weather)
    assert isinstance(fleet, JsbsimFleet)
    # The parameters sim-vehicle gives it: trim 25 m/s, the airframe's speed range and gain.
    params = params_for_config(fleet.config, cli._airframe_params(fleet))
    assert params.get("FW_AIRSPD_MIN") == fleet.speed_range_mps[0] > 15.0
    assert params.get("FTC_ADAPT_GAIN") == 5.0
    return VehicleHost(
        fleet,
        [VehicleIdentity(1, 47.0, 8.0, 400.0)],
        params=[params],
        speed_bounds_mps=fleet.speed_range_mps,
    )


def _decoded(host: VehicleHost, msg_id: int) -> object:
    ep = host.endpoints[0]
    fields = host.streams.build_fields(ep, msg_id)
    assert fields is not None
    codec = MavlinkCodec(255, 190)
    (msg,) = codec.decode(ep.codec.encode_fields(*fields))
    return msg


def test_telemetry_in_a_crosswind_is_the_airframes() -> None:
    """Heading north at 25 m/s airspeed in 5 m/s of wind toward east: the ground velocity,
    the course and the body yaw all differ from the linear airframe's eq 1 picture."""
    host = _jsbsim_host(wind_east_mps=5.0)
    host.step_to_ms(1000)
    f = host.fleet
    hud = _decoded(host, mavlink2.MAVLINK_MSG_ID_VFR_HUD)
    assert hud.airspeed == pytest.approx(25.0, abs=0.5)  # type: ignore[attr-defined]
    assert hud.groundspeed == pytest.approx(math.hypot(25.0, 5.0), abs=0.6)  # type: ignore[attr-defined]
    assert 0 < hud.throttle < 100  # type: ignore[attr-defined]
    ned = _decoded(host, mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    assert ned.vy == pytest.approx(float(f.velocity_east_mps[0]), abs=1e-4)  # type: ignore[attr-defined]
    assert ned.vy == pytest.approx(5.0, abs=0.6)  # type: ignore[attr-defined]
    att = _decoded(host, mavlink2.MAVLINK_MSG_ID_ATTITUDE)
    assert att.yaw == pytest.approx(float(f.yaw_rad[0]), abs=1e-6)  # type: ignore[attr-defined]
    assert abs(att.yaw) < math.radians(2.0)  # type: ignore[attr-defined]  # nose north
    assert att.pitch == pytest.approx(float(f.pitch_rad[0]), abs=1e-6)  # type: ignore[attr-defined]
    assert att.pitch > math.radians(2.0)  # type: ignore[attr-defined]  # absolute: trim alpha
    gpi = _decoded(host, mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
    course_deg = math.degrees(math.atan2(5.0, 25.0))
    assert gpi.hdg / 100.0 == pytest.approx(course_deg, abs=1.5)  # type: ignore[attr-defined]


def test_a_crash_is_announced_once() -> None:
    host = _jsbsim_host()
    host.fleet.inject_fault(0, 0, math.radians(15.0))  # elevator: nose down
    ep = host.endpoints[0]
    texts: list[str] = []
    codec = MavlinkCodec(255, 190)
    for t_ms in range(500, 10_001, 500):
        host.step_to_ms(t_ms)
        for frame, _ in ep.outbox:
            for msg in codec.decode(frame):
                if msg.get_type() == "STATUSTEXT":
                    texts.append(msg.text)
        ep.outbox.clear()
    assert bool(host.fleet.crashed[0])
    assert texts.count(CRASHED_TEXT) == 1, texts
    assert statustext_event(CRASHED_TEXT) == "crashed"
    north = float(host.fleet.north_m[0])
    host.step_to_ms(12_000)
    assert float(host.fleet.north_m[0]) == north and float(host.fleet.airspeed_mps[0]) == 0.0


def test_linear_telemetry_has_no_airframe_fields() -> None:
    """The paper's airframe keeps eq 1's telemetry (its lockstep bytes are golden)."""
    from sim_vehicle.dynamics.fleet import Fleet

    host = VehicleHost(Fleet(VehicleConfig(), [InitialState()]), [VehicleIdentity(1, 47, 8, 400)])
    host.step_to_ms(200)
    snap = host.snapshot(0)
    assert snap.ground_velocity_mps is None and snap.yaw_rad is None
    assert np.isclose(snap.north_mps, 10.0)
