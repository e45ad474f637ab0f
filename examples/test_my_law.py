"""A user's loopback SITL tests with mavform's pytest plugin (run by ``python -m pytest``).

The fixtures come from the plugin installed with mavform (no conftest
needed): ``mavform_run`` flies a scenario with the paper's law or our own
(examples/proportional_law.py), ``mavform_vehicle`` and ``mavform_client``
start a simulated UAV and talk MAVLink 2 to it. Every process is stopped at
the end of its test; waits are on simulation time, bounded.
"""

from __future__ import annotations

import pytest
from proportional_law import ProportionalLaw

from mavform.testing import assert_fault_recovered, assert_in_slot, assert_separation_kept, fault

P_LAW = {"law": ProportionalLaw, "params": {"k_p": 0.2}}


def test_the_paper_law_gives_way_to_the_obstacle_ours_does_not(mavform_run) -> None:
    paper = mavform_run("threat-obstacle")
    ours = mavform_run("threat-obstacle", **P_LAW)
    closest = assert_separation_kept(paper)  # d_min = 50 m: the paper keeps 62.9 m
    assert closest > 55.0
    with pytest.raises(AssertionError, match="came within"):
        assert_separation_kept(ours)  # no eq 9-13: the obstacle passes within a metre


def test_both_laws_recover_from_the_stuck_aileron_only_the_paper_law_without_a_bias(
    mavform_run,
) -> None:
    paper = mavform_run("paper-s2")
    ours = mavform_run("paper-s2", **P_LAW)
    for run in (paper, ours):
        assert_fault_recovered(run, sysid=3, within_s=5.0)  # the MRAC absorbs the fault
        assert_in_slot(run, 3, within_m=2.0, from_s=100.0)
    # The integral terms of eq 8 remove the bank bias of the stuck aileron (0.03 m left);
    # a proportional law keeps about 1.4 m of it.
    assert_in_slot(paper, 3, within_m=0.3, from_s=150.0)
    with pytest.raises(AssertionError, match="from its slot"):
        assert_in_slot(ours, 3, within_m=0.3, from_s=150.0)


def test_our_law_flies_the_formation_end_to_end_over_mavlink(mavform_run) -> None:
    run = mavform_run("paper-s1", mode="e2e", duration_s=40.0, **P_LAW)
    assert run.metrics["duration_s"] == pytest.approx(40.0)
    assert_in_slot(run, 2, within_m=2.0, from_s=30.0)
    assert_in_slot(run, 3, within_m=2.0, from_s=30.0)
    assert (run.out_dir / "vehicle-2.tlog").stat().st_size > 0


def test_a_lockstep_vehicle_reports_its_timed_fault(mavform_vehicle, mavform_client) -> None:
    vehicle = mavform_vehicle(3, lockstep=True, faults=[fault("aileron", 20.0, at_s=1.0)])
    gcs = mavform_client(vehicle.address)
    gcs.heartbeat()
    messages = gcs.step_to(2.0)  # 40 lockstep steps of 50 ms, each one waited for
    texts = [m.text for m in messages if m.get_type() == "STATUSTEXT"]
    assert "Fault: aileron stuck 20 deg" in texts
    stamps = [m.time_boot_ms for m in messages if m.get_type() == "ATTITUDE"]  # 10 Hz
    assert gcs.lockstep_ms == 2000 and 1900 <= max(stamps) <= 2000
