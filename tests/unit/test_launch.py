"""Launch descriptions -> argv -> the processes' own parsers -> the same descriptions.

:mod:`sim_vehicle.launch` is the one place that builds a ``sim-vehicle`` or
traffic-source command line; ``sim_vehicle.cli.parse_launch`` and
``sim_vehicle.traffic.parse_launch`` (built on their real ``build_parser``)
must give back exactly what went in, or a flag was misspelt, dropped or
mis-formatted on one side.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import fields
from pathlib import Path

import pytest

from mavform.running import runner
from mavform.scenario.loader import load_scenario
from mavlayer.geodesy import Home
from sim_vehicle import cli, launch, traffic
from sim_vehicle.launch import (
    FaultSpec,
    TrafficLaunch,
    TrafficTrack,
    VehicleLaunch,
    VehicleStart,
    traffic_argv,
    vehicle_argv,
)

SINGLE = VehicleLaunch(
    vehicles=(VehicleStart(7, -120.25, 33.5, -45.0, 12.5),),
    home=Home(-33.9, 151.2, 10.0),
    listen=(("127.0.0.1", 0),),
)
EVERYTHING = VehicleLaunch(
    vehicles=(
        VehicleStart(1, 0.0, 0.0, 0.0, 10.0),
        VehicleStart(2, -100.0, -100.0, 90.0, None, "jsbsim:small-uav"),
        VehicleStart(3, -100.0, 100.0, 90.0, 25.0, "linear"),
    ),
    home=Home(47.5, 8.25, 400.0),
    listen=(("127.0.0.1", 40001), ("127.0.0.1", 40002), ("127.0.0.1", 40003)),
    outs=(("127.0.0.1", 14550), ("127.0.0.1", 14551)),
    allow_remote=True,
    lockstep=True,
    ftc=False,
    signing_key_file=Path("/tmp/some dir/key.hex"),
    faults=(FaultSpec(2, 20.0, 60.0, 1), FaultSpec(0, math.nan, 0.5, 2)),
    lockstep_wait_s=0.2,
    spin_us=2000.0,
    config_file=Path("/tmp/vehicle-config.toml"),
    duration_s=30.0,
    orphan_timeout_s=5.0,
    verbose=2,
    airframe="jsbsim:c172p",
    autopilot="ardupilot",
    channel=True,
    traffic=(
        TrafficTrack(-2070.5, 368.0, -20.0, -5.0, -30.0, 0xABCDEF, 4.5),
        TrafficTrack(1.0, 2.0, 3.0, 4.0),
    ),
)
ONE_WITH_ITS_OWN_AIRFRAME = VehicleLaunch(
    vehicles=(VehicleStart(4, 1.0, 2.0, 3.0, 25.0, "jsbsim:small-uav"),),
)


def _same(a: object, b: object) -> None:
    """Field-by-field equality with NaN equal to NaN (a "current" stuck value)."""
    assert type(a) is type(b)
    for f in fields(a):  # type: ignore[arg-type]
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, tuple) and x and hasattr(x[0], "__dataclass_fields__"):
            assert len(x) == len(y), f.name
            for u, v in zip(x, y, strict=True):
                _same(u, v)
        elif isinstance(x, float) and math.isnan(x):
            assert isinstance(y, float) and math.isnan(y), f.name
        else:
            assert x == y, f.name


@pytest.mark.parametrize(
    "launch",
    [SINGLE, EVERYTHING, ONE_WITH_ITS_OWN_AIRFRAME],
    ids=["single", "everything", "one-with-its-own-airframe"],
)
def test_vehicle_launch_round_trips_through_the_real_parser(launch: VehicleLaunch) -> None:
    argv = vehicle_argv(launch, command=[])
    _same(cli.parse_launch(argv), launch)


def test_every_vehicle_launch_field_reaches_the_command_line() -> None:
    """A field left at its default in EVERYTHING would not be covered by the round trip."""
    defaults = VehicleLaunch(vehicles=EVERYTHING.vehicles)
    unchanged = [f.name for f in fields(VehicleLaunch) if f.name != "vehicles"]
    unchanged = [n for n in unchanged if getattr(EVERYTHING, n) == getattr(defaults, n)]
    assert unchanged == []


def test_vehicle_start_fields_all_reach_the_command_line() -> None:
    """Every VehicleStart field is set (not default) on some vehicle of EVERYTHING."""
    defaults = VehicleStart(1)
    for f in fields(VehicleStart):
        assert any(getattr(v, f.name) != getattr(defaults, f.name) for v in EVERYTHING.vehicles)


def test_a_negative_start_cannot_read_as_an_option() -> None:
    argv = vehicle_argv(SINGLE, command=[])
    assert "--home=-33.9,151.2,10.0" in argv and "--north=-120.25" in argv


def test_the_runner_argv_parses_to_the_scenario(tmp_path: Path) -> None:
    scenario = load_scenario("paper-s1")
    key = tmp_path / "key"
    argv = runner.vehicle_argv(
        scenario, 2, True, [], False, signing_key_file=key, orphan_timeout_s=3.0
    )
    launch = cli.parse_launch(argv)
    s = scenario.start_of(2)
    assert launch.vehicles == (VehicleStart(2, s.north_m, s.east_m, s.heading_deg, 10.0),)
    h = scenario.home
    assert launch.home == Home(h.lat_deg, h.lon_deg, h.alt_m)
    assert launch.lockstep and not launch.ftc
    assert (launch.signing_key_file, launch.orphan_timeout_s) == (key, 3.0)
    hosted = cli.parse_launch(runner.host_argv(scenario, scenario.sysids, False, []))
    assert [v.sysid for v in hosted.vehicles] == list(scenario.sysids)
    assert hosted.spin_us == 0.0  # a host spins only when told (--lockstep-spin)
    spinning = cli.parse_launch(runner.host_argv(scenario, scenario.sysids, True, [], spin_us=2e3))
    assert spinning.spin_us == 2000.0


TRAFFIC = TrafficLaunch(
    tracks=(
        TrafficTrack(2070.0, 368.0, -20.0, -5.0),
        TrafficTrack(-10.5, 1000.0, 0.0, -15.0, -30.0),
        TrafficTrack(0.0, 0.0, 1.0, 1.0, 0.0, 0xABCDEF),
        TrafficTrack(5.0, -5.0, 2.0, 0.0, 0.0, 0xA00002, reported_from_s=40.0),
    ),
    home=Home(-33.9, -70.6, 500.0),
    listen=("127.0.0.1", 45000),
    rate_hz=2.5,
    lockstep=True,
    idle_timeout_s=12.0,
    duration_s=99.0,
    signing_key_file=Path("/tmp/key.hex"),
)


def test_traffic_launch_round_trips_through_the_real_parser() -> None:
    assert traffic.parse_launch(traffic_argv(TRAFFIC, command=[])) == TRAFFIC
    assert traffic.parse_launch(traffic_argv(TrafficLaunch(), command=[])) == TrafficLaunch()
    defaults = TrafficLaunch()
    assert [
        f.name
        for f in fields(TrafficLaunch)
        if getattr(TRAFFIC, f.name) == getattr(defaults, f.name)
    ] == []


def test_the_runner_traffic_argv_parses_to_the_scenario_obstacles() -> None:
    scenario = load_scenario("threat-obstacle")
    launch = traffic.parse_launch(runner.traffic_argv(scenario, True)[3:])
    assert len(launch.tracks) == len(scenario.obstacles) > 0
    for track, ob in zip(launch.tracks, scenario.obstacles, strict=True):
        assert (track.north_m, track.east_m, track.north_mps, track.east_mps) == (
            ob.north_m,
            ob.east_m,
            ob.north_mps,
            ob.east_mps,
        )
        assert track.icao_address == ob.icao_address
    assert launch.lockstep
    assert launch.idle_timeout_s is None  # the source's own default: 30 s in lockstep


def test_the_runner_gives_a_real_time_traffic_source_its_orphan_timeout() -> None:
    scenario = load_scenario("threat-obstacle")
    launch = traffic.parse_launch(runner.traffic_argv(scenario, False, None, 7.5)[3:])
    assert not launch.lockstep and launch.idle_timeout_s == 7.5


@pytest.mark.parametrize(
    "argv",
    [
        ["--obstacle", "1,2"],
        ["--home", "91,0,0"],
        ["--rate-hz", "fast"],
        ["--listen", "nowhere"],
        ["--idle-timeout-s", "0"],
        ["--idle-timeout-s", "nan"],
    ],
)
def test_traffic_main_reports_one_line_and_exit_code_2(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    assert traffic.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("mavform traffic: error: ") and err.count("\n") == 1


def test_the_vehicle_program_is_this_environments_not_the_first_on_path(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Another installation's sim-vehicle first on PATH (as a pyenv shim was) is not used.
    other = tmp_path / "sim-vehicle"
    other.write_text("#!/bin/sh\nexit 3\n")
    other.chmod(0o755)
    monkeypatch.setenv("PATH", f"{tmp_path}{os.pathsep}{os.environ.get('PATH', '')}")
    argv = launch.sim_vehicle_command()
    assert str(tmp_path) not in argv[0]
    assert Path(argv[0]).parent == Path(sys.executable).parent


@pytest.mark.parametrize(
    ("argv", "line"),
    [
        (["--lockstep", "--traffic=1,2,3,4"], "--traffic needs --lockstep --channel"),
        (["--channel", "--traffic=1,2,3,4"], "--traffic needs --lockstep --channel"),
        (
            ["--lockstep", "--channel", "--traffic=1,2,x,4"],
            "--traffic: bad obstacle '1,2,x,4': expected N,E,VN,VE numbers",
        ),
    ],
)
def test_hosted_traffic_without_a_channel_or_with_a_bad_track_is_one_line_and_exit_2(
    argv: list[str], line: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["--sysid", "1", *argv]) == 2
    assert capsys.readouterr().err == f"sim-vehicle: error: {line}\n"
