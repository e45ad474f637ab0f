"""A scenario's [inner_loop] reaches the sim-vehicle processes as it reaches the in-process run."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from mavform.running.runner import vehicle_argv
from mavform.running.vehicles import vehicle_config, vehicle_config_toml
from mavform.scenario.loader import load_scenario
from sim_vehicle.cli import load_config
from sim_vehicle.dynamics.fleet import VehicleConfig


def test_vehicle_config_file_round_trips_the_scenario(tmp_path: Path) -> None:
    base = load_scenario("paper-s2")
    scenario = dataclasses.replace(
        base,
        inner_loop=dataclasses.replace(
            base.inner_loop, mrac=False, adaptation_gain=7.5, actuator_limit_deg=20.0
        ),
    )
    path = tmp_path / "vehicle-config.toml"
    path.write_text(vehicle_config_toml(scenario), encoding="utf-8")
    loaded = dataclasses.replace(VehicleConfig(), **load_config(str(path)).vehicle)
    assert loaded == vehicle_config(scenario)
    assert loaded != VehicleConfig()  # the non-default values did travel


def test_vehicle_argv_passes_the_config_file(tmp_path: Path) -> None:
    path = tmp_path / "vehicle-config.toml"
    argv = vehicle_argv(load_scenario("paper-s1"), 2, True, ["sim-vehicle"], config_file=path)
    assert f"--config={path}" in argv
