"""Integration: the bundled encounter scenarios end to end over MAVLink (issue 9).

threat-head-on (a 15 m/s obstacle head-on on Follower-1), threat-leader (the
same on the leader) and threat-crossing (crossing from the right onto
Follower-2) in lockstep: sim-vehicle processes, the traffic source's
ADSB_VEHICLE reports (positions and velocities), the manager. Each is a real
threat: with ``--no-avoidance`` the obstacle comes inside d_min. With the
default (protected) law every UAV keeps d_min, the leader included, in a
single turn, and every follower is back in its slot at the end. The paper's
law alone (``--avoidance-law paper``) does not protect the leader. Under the
issue's degraded links (40 % loss, 250 ms delay, 50 ms jitter on every link)
the threats still keep d_min and the formation recovers.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import pytest

from mavform.link.impairment import ImpairmentConfig, make_filter_factory
from mavform.outputs.files import PROTECTED_COLUMNS
from mavform.running.options import RunOptions
from mavform.running.runner import run_scenario
from mavform.scenario.loader import load_scenario

D_MIN_M = 50.0
ENCOUNTERS = ("threat-head-on", "threat-leader", "threat-crossing")
TARGET = {"threat-head-on": 2, "threat-leader": 1, "threat-crossing": 3}
"""The UAV each obstacle is on a collision course with."""
FINAL_ERROR_M = 2.0
"""The issue's bound on a follower's final |(e_f, e_l)|; measured in lockstep over MAVLink
(deterministic): threat-head-on 0.50 m, threat-leader 0.40 m, threat-crossing 1.24 m."""


def _min_separation_m(metrics: dict[str, Any]) -> float:
    sep = metrics["min_separation_m"]
    return min(v for v in (sep["uav_uav"], sep["uav_obstacle"]) if v is not None)


def _run(name: str, out: Path, **kw: Any) -> dict[str, Any]:
    filters = kw.pop("filters", None)
    options = RunOptions(make_plots=False, **kw)
    return run_scenario(load_scenario(name), out, options, filter_factory=filters)


@pytest.mark.parametrize("name", ENCOUNTERS)
def test_the_default_law_keeps_d_min_in_one_turn(name: str, tmp_path: Path) -> None:
    m = _run(name, tmp_path / "run")
    # measured: 60.0 m (head-on), 60.9 m (leader), 61.8 m (crossing): d_min + margin 60 m
    assert _min_separation_m(m) >= D_MIN_M, m["min_separation_m"]
    episodes = [e for e in m["avoidance"] if e["sysid"] == TARGET[name]]
    assert episodes, m["avoidance"]  # the target itself avoided (the leader too)
    first = episodes[0]
    assert first["against"].startswith("traffic-")
    # One turn away and one back: peak bank within the 30 deg limit, <= 1 reversal.
    assert first["peak_bank_deg"] <= 35.0 and first["bank_reversals"] <= 1, first
    # The look-ahead acted long before d_max (it predicted the encounter).
    assert first["predicted_closest_m"] is not None
    assert first["start_s"] < first["predicted_at_s"] - 15.0
    for sysid, f in m["followers"].items():
        assert math.hypot(f["final_e_f_m"], f["final_e_l_m"]) < FINAL_ERROR_M, (sysid, f)
    assert m["vehicles_lost"] == []
    with (tmp_path / "run" / "timeseries.csv").open() as fh:
        assert tuple(next(csv.reader(fh))) == PROTECTED_COLUMNS  # the look-ahead's columns


@pytest.mark.parametrize("name", ENCOUNTERS)
def test_the_threat_is_real_without_avoidance(name: str, tmp_path: Path) -> None:
    m = _run(name, tmp_path / "run", avoidance=False, duration_s=110.0)  # CPA at 80 s
    assert m["min_separation_m"]["uav_obstacle"] < D_MIN_M  # measured: < 1 m
    assert m["avoidance"] == []


def test_the_paper_law_alone_leaves_the_leader_unprotected(tmp_path: Path) -> None:
    m = _run("threat-leader", tmp_path / "run", avoidance_law="paper", duration_s=110.0)
    assert m["min_separation_m"]["uav_obstacle"] < 0.2 * D_MIN_M  # measured: ~0 m
    assert all(e["sysid"] != 1 for e in m["avoidance"])
    with (tmp_path / "run" / "timeseries.csv").open() as fh:
        assert "cpa_m" not in next(csv.reader(fh))  # the paper law's contract columns


DEGRADED = ImpairmentConfig(loss=0.4, delay_ms=250.0, jitter_ms=50.0)
"""The issue's degraded links, both directions of every vehicle link (`--link-*` flags)."""


@pytest.mark.parametrize("name", ["threat-obstacle", *ENCOUNTERS])
def test_degraded_links_keep_d_min_and_the_formation(name: str, tmp_path: Path) -> None:
    scenario = load_scenario(name)
    m = _run(name, tmp_path / "run", filters=make_filter_factory(DEGRADED, seed=scenario.info.seed))
    assert _min_separation_m(m) >= D_MIN_M, m["min_separation_m"]
    for sysid, f in m["followers"].items():
        assert math.hypot(f["final_e_f_m"], f["final_e_l_m"]) < FINAL_ERROR_M, (sysid, f)
    assert m["vehicles_lost"] == []  # late and thinned telemetry is not a lost vehicle
