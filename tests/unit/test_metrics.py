"""metrics.json keys and definitions on synthetic time series."""

from __future__ import annotations

import math
from typing import Any

import pytest

from mavform.outputs.metrics import bank_reversals, compute_metrics, paper_comparison
from mavform.scenario.loader import scenario_from_dict

SCENARIO = scenario_from_dict(
    {
        "scenario": {"name": "m", "duration_s": 100.0},
        "leader": {"sysid": 1, "start": {"north_m": 0, "east_m": 0}, "speed_mps": 10.0},
        "follower": [
            {
                "sysid": 2,
                "start": {"north_m": -100, "east_m": 0},
                "slot": {"forward_m": -100, "lateral_m": 0},
            }
        ],
        "obstacle": [{"start": {"north_m": 0.0, "east_m": 500.0}}],
        "fault": [{"sysid": 2, "at_s": 40.0, "actuator": "rudder", "stuck_deg": 5.0}],
    }
)


def rows(err_of_t, avoiding_of_t=lambda t: 0, gap_of_t=lambda t: 100.0) -> list[dict[str, Any]]:
    out = []
    for k in range(101):
        t = float(k)
        out.append({"time_s": t, "sysid": 1, "north_m": 10 * t, "east_m": 0.0, "e_f_m": None})
        e = err_of_t(t)
        out.append(
            {
                "time_s": t,
                "sysid": 2,
                "north_m": 10 * t - gap_of_t(t),
                "east_m": 0.0,
                "e_f_m": e,
                "e_l_m": -e / 2,
                "avoiding": avoiding_of_t(t),
            }
        )
    return out


def test_keys_and_separations() -> None:
    m = compute_metrics(
        rows(lambda t: 0.0, gap_of_t=lambda t: 100 - abs(t - 50)), SCENARIO, wall_s=2.0
    )
    assert list(m) == [
        "scenario",
        "duration_s",
        "wall_s",
        "realtime_factor",
        "min_separation_m",
        "followers",
        "avoidance",
        "faults",
        "vehicles_lost",
        "crashed",
    ]
    assert m["crashed"] == []
    assert m["duration_s"] == 100.0 and m["realtime_factor"] == 50.0
    assert m["min_separation_m"]["uav_uav"] == pytest.approx(50.0)
    # The obstacle sits at (0, 500): closest when the follower passes north = 0.
    assert m["min_separation_m"]["uav_obstacle"] == pytest.approx(500.0)
    assert set(m["followers"]) == {"2"}


def test_crashed_vehicles_are_listed_once_sorted() -> None:
    m = compute_metrics(rows(lambda t: 0.0), SCENARIO, wall_s=1.0, crashed=[3, 2, 3])
    assert m["crashed"] == [2, 3]


def test_fault_recovery_definition() -> None:
    # Error 10 m from 40 s, decaying below 2 m at 60 s and staying there.
    def err(t: float) -> float:
        return 0.0 if t < 40 else (10.0 if t < 50 else (3.0 if t < 60 else 1.0))

    m = compute_metrics(rows(err), SCENARIO, wall_s=1.0)
    (f,) = m["faults"]
    assert f["max_deviation_m"] == pytest.approx(math.hypot(10, 5))
    assert f["recovered_at_s"] == 60.0
    never = compute_metrics(rows(lambda t: 0.0 if t < 40 else 5.0), SCENARIO, wall_s=1.0)
    assert never["faults"][0]["recovered_at_s"] is None
    fine = compute_metrics(rows(lambda t: 0.5), SCENARIO, wall_s=1.0)
    assert fine["faults"][0]["recovered_at_s"] == 40.0


def test_follower_errors_and_episodes() -> None:
    def err(t: float) -> float:
        return 20.0 if t < 10 else (8.0 if 50 <= t <= 60 else 0.4)

    def avoid(t: float) -> int:
        return int(45 <= t <= 55)

    r = rows(err, avoid, gap_of_t=lambda t: 100 - 30 * (45 <= t <= 55))
    m = compute_metrics(r, SCENARIO, wall_s=1.0)
    f = m["followers"]["2"]
    assert f["max_abs_e_f_m"] == 8.0 and f["max_abs_e_l_m"] == 4.0  # start transient excluded
    assert f["final_e_f_m"] == 0.4
    # last 50 s = the 51 samples t = 50..100 s: 11 at |e| = 8 sqrt(1.25), 40 at 0.4 sqrt(1.25)
    assert f["rms_e_last_50s_m"] == pytest.approx(math.sqrt((11 * 80.0 + 40 * 0.2) / 51))
    (ep,) = m["avoidance"]
    assert (ep["sysid"], ep["start_s"], ep["end_s"]) == (2, 45.0, 55.0)
    assert ep["closest_m"] == pytest.approx(70.0) and ep["against"] == "uav-1"
    cmp = paper_comparison(r, SCENARIO, sysid=2)
    assert cmp["max_abs_e_f_m"] == 8.0 and cmp["window_s"] == [45.0, 65.0]


def test_bank_reversals_count_sides_beyond_the_threshold() -> None:
    assert bank_reversals([0, 12, 30, 5, -3, 8]) == 0  # one turn: no reversal
    assert bank_reversals([0, 25, -9, 0, -25, 0]) == 1  # away and back
    assert bank_reversals([12, -15, 11, -20]) == 3
    assert bank_reversals([50, -9.9, 9.9, 50]) == 0  # wiggles inside +/-10 do not count
    assert bank_reversals([]) == 0


def test_protected_episodes_name_the_obstacle_and_its_prediction() -> None:
    def with_lookahead(t: float, row: dict[str, Any]) -> dict[str, Any]:
        if row["sysid"] == 2 and 45 <= t <= 55:
            row.update(cpa_m=12.0 + (t - 45), t_cpa_s=30.0, against="traffic-a00001")
        row.setdefault("bank_rad", math.radians(20.0 if 45 <= t <= 50 else -15.0 if t < 60 else 0))
        return row

    r = [with_lookahead(x["time_s"], x) for x in rows(lambda t: 0.0, lambda t: int(45 <= t <= 55))]
    (ep,) = compute_metrics(r, SCENARIO, wall_s=1.0)["avoidance"]
    assert ep["against"] == "traffic-a00001"  # not the leader, though it is closer
    ob = SCENARIO.obstacles[0]
    expected = min(math.hypot(ob.north_m - (10 * t - 100), ob.east_m) for t in range(45, 56))
    assert ep["closest_m"] == pytest.approx(expected)
    assert ep["predicted_closest_m"] == 12.0 and ep["predicted_at_s"] == 75.0
    assert ep["peak_bank_deg"] == pytest.approx(20.0) and ep["bank_reversals"] == 1


def test_empty_and_garbage_rows_do_not_crash() -> None:
    m = compute_metrics([{"time_s": "x"}, {"sysid": 2}], SCENARIO, wall_s=0.0)
    assert m["realtime_factor"] is None and m["min_separation_m"]["uav_uav"] is None
    assert m["followers"]["2"]["final_e_f_m"] is None
