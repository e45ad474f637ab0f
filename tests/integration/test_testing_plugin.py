"""The pytest plugin as a user gets it: a test file in a fresh folder, run by pytest in a
subprocess, finds the fixtures through the ``pytest11`` entry point alone.

The user's file starts a scenario's fleet (lockstep) and steps every vehicle,
a signed vehicle with a signed client, a real-time vehicle waited for on its
simulation time, flies a run in-process and checks its assertions, and has
one test that fails on purpose after starting a vehicle. Afterwards every
process any of them started must be gone: fixtures stop what they start,
pass or fail.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

USER_TESTS = """
import json
import os

import pytest

from mavform.testing import assert_in_slot, assert_separation_kept


def record(pids):
    with open("pids.json", "a") as f:
        f.write(json.dumps(pids) + "\\n")


def test_a_lockstep_fleet_steps(mavform_fleet, mavform_client):
    fleet = mavform_fleet("paper-s1")
    record(fleet.pids)
    assert sorted(fleet.vehicles) == [1, 2, 3] and fleet.traffic is not None
    assert len(fleet.pids) == 4  # one process per vehicle and the traffic source
    for sysid, address in fleet.vehicles.items():
        gcs = mavform_client(address)
        gcs.heartbeat()
        seen = gcs.step_to(0.5)
        assert {m.get_srcSystem() for m in seen if m.get_type() == "ATTITUDE"} == {sysid}


def test_a_signed_vehicle_answers_a_signed_client(
    mavform_vehicle, mavform_client, mavform_signing_key
):
    vehicle = mavform_vehicle(4, signing_key_file=mavform_signing_key)
    record([vehicle.proc.pid])
    gcs = mavform_client(vehicle.address, signing_key_file=mavform_signing_key)
    gcs.heartbeat()
    assert gcs.wait_for("ATTITUDE", 10.0).get_signed()


def test_a_real_time_vehicle_is_waited_for_on_its_clock(mavform_vehicle, mavform_client):
    vehicle = mavform_vehicle(5, north_m=100.0)
    record([vehicle.proc.pid])
    gcs = mavform_client(vehicle.address)
    gcs.heartbeat()
    msg = gcs.wait_sim_time(1.5, timeout_s=30.0)
    assert msg.time_boot_ms >= 1500


def test_a_run_and_its_assertions(mavform_run):
    run = mavform_run("paper-s1", duration_s=60.0)
    assert assert_separation_kept(run) > 60.0
    assert assert_in_slot(run, 3, within_m=1.0, from_s=40.0) < 1.0
    # the message names the worst tick (the avoidance turn near 56 s under the default law)
    with pytest.raises(AssertionError, match="follower 2 is .* m from its slot at t = .* s"):
        assert_in_slot(run, 2, within_m=1.0, from_s=0.0)
    t, err = run.errors_m(2)
    assert t[0] == 0.0 and err[0] > 9.0


def test_fails_on_purpose_after_starting_a_vehicle(mavform_vehicle):
    vehicle = mavform_vehicle(6)
    record([vehicle.proc.pid])
    assert False, "failing on purpose"
"""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def test_the_plugin_fixtures_work_in_a_users_project_and_stop_everything(tmp_path: Path) -> None:
    (tmp_path / "test_user.py").write_text(USER_TESTS)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.pop("PYTEST_ADDOPTS", None)
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "test_user.py"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=240,
        env=env,
        check=False,
    )
    tail = textwrap.shorten(done.stdout[-1500:], 1500)
    assert "1 failed, 4 passed" in done.stdout, tail
    assert "failing on purpose" in done.stdout
    pids = [
        pid
        for line in (tmp_path / "pids.json").read_text().splitlines()
        for pid in json.loads(line)
    ]
    assert len(pids) == 7
    assert [p for p in pids if _alive(p)] == []
