"""Unit tests of the supervision glue's pure parts (no sockets, no sleeps)."""

from __future__ import annotations

import json
import math

import pytest

from mavform.laws.controller import FormationController
from mavform.laws.signals import VehicleState
from mavform.scenario.loader import load_scenario
from mavform.supervision.schema import SCHEMA_EVENT, decode_payload, encode_payload
from mavform.supervision.supervisor import (
    LiveMetrics,
    SupervisionError,
    event_payload,
    scenario_json,
    set_follower_slot,
)


def _states(t_s: float, lateral_3_m: float) -> dict[int, VehicleState]:
    def st(sid: int, north: float, east: float) -> VehicleState:
        return VehicleState(sid, t_s, north, east, -100.0, 0.0, 10.0, 0.0, 0.0)

    return {1: st(1, 0.0, 0.0), 2: st(2, -100.0, -100.0), 3: st(3, -100.0, lateral_3_m)}


def test_set_slot_changes_the_error_the_controller_sees() -> None:
    ctl = FormationController(load_scenario("paper-s1"))
    before = ctl.step(0.0, _states(0.0, 100.0)).diagnostics[3]
    set_follower_slot(ctl, 3, -100.0, 200.0)
    after = ctl.step(0.05, _states(0.05, 100.0)).diagnostics[3]
    assert abs(before.e_l_m) < 1.0
    assert abs(after.e_l_m) == pytest.approx(100.0, abs=1.0)  # 100 m off the new slot
    assert ctl.step(0.1, _states(0.1, 100.0)).diagnostics[2].e_l_m == pytest.approx(
        before.e_l_m, abs=1.0
    )  # the other follower is untouched


def test_set_slot_of_a_non_follower_or_non_finite_raises_and_changes_nothing() -> None:
    ctl = FormationController(load_scenario("paper-s1"))
    before = ctl.step(0.0, _states(0.0, 100.0)).diagnostics[3]
    with pytest.raises(SupervisionError, match=r"follower|sysid|unknown"):
        set_follower_slot(ctl, 1, 0.0, 100.0)
    with pytest.raises(SupervisionError, match="finite"):
        set_follower_slot(ctl, 3, math.nan, 200.0)
    after = ctl.step(0.05, _states(0.05, 100.0)).diagnostics[3]
    assert after.e_l_m == pytest.approx(before.e_l_m, abs=1.0)  # slot unchanged


def test_event_payload_is_a_valid_event_and_names_failsafes() -> None:
    ev = {"event": "left_offboard", "time_s": 12.5, "sysid": 2, "mode": "LOITER"}
    p = decode_payload(encode_payload(event_payload(ev)), SCHEMA_EVENT)
    assert p["kind"] == "failsafe" and p["sysid"] == 2 and p["t_s"] == 12.5
    assert p["data"] == {"mode": "LOITER"}
    assert event_payload(ev, held=True)["kind"] == "mode_changed"
    nan = event_payload({"event": "avoidance_start", "time_s": 1.0, "closest_m": math.nan})
    assert json.loads(encode_payload(nan))["data"]["closest_m"] is None


def test_live_metrics_track_minimum_separation_and_errors() -> None:
    live = LiveMetrics(load_scenario("paper-s1"), settle_s=1.0)
    live.update(0.0, {1: (0.0, 0.0), 2: (0.0, 60.0), 3: (0.0, 200.0)}, {2: (50.0, -50.0)})
    live.update(2.0, {1: (0.0, 0.0), 2: (0.0, 80.0)}, {2: (-3.0, 4.0), 3: (math.nan, 0.0)})
    live.update(3.0, {1: (0.0, 0.0), 2: (0.0, 90.0)}, {2: (1.0, -2.0)})
    snap = live.snapshot()
    assert snap["min_separation_m"]["uav_uav"] == pytest.approx(60.0)
    f2 = snap["followers"]["2"]
    assert (f2["max_abs_e_f_m"], f2["max_abs_e_l_m"]) == (3.0, 4.0)  # after settle_s only
    assert (f2["final_e_f_m"], f2["final_e_l_m"]) == (1.0, -2.0)
    assert snap["followers"]["3"]["final_e_l_m"] is None  # NaN samples are skipped
    assert snap["min_separation_m"]["uav_obstacle"] is not None  # paper-s1 has one


def test_scenario_json_round_trips_through_the_bus_encoding() -> None:
    doc = json.loads(encode_payload(scenario_json(load_scenario("paper-s2"))))
    assert doc["name"] == "paper-s2"
    assert doc["faults"][0]["actuator"] == "aileron"
