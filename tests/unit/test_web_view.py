"""The map page's frames from bus payloads and from run files (mavform.web.view, .replay).

Pure: payloads in, frames out; the replay tests write a small run directory
with the run's own writers.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from mavform.outputs.files import TimeseriesRow, TimeseriesWriter
from mavform.scenario.loader import load_scenario
from mavform.supervision.schema import (
    EventMsg,
    FollowerFormation,
    FormationMsg,
    LinkHealth,
    MracStatus,
    VehicleStateMsg,
)
from mavform.supervision.supervisor import scenario_json
from mavform.web.replay import ReplayError, frame_summary, load_run
from mavform.web.server import WebError, parse_listen
from mavform.web.view import (
    SCHEMA_FRAME,
    FleetMap,
    MapOptions,
    closest_approach,
    closest_approaches,
    config_view,
    slot_point_m,
)


def _state(sysid: int, t_s: float, north_m: float, east_m: float, **kw) -> dict:
    fields = dict(
        sysid=sysid,
        t_s=t_s,
        north_m=north_m,
        east_m=east_m,
        down_m=-100.0,
        lat_deg=47.0,
        lon_deg=8.0,
        alt_m=588.0,
        speed_mps=10.0,
        heading_rad=0.0,
        bank_rad=0.0,
        mode="OFFBOARD",
        armed=True,
        link=LinkHealth(ok=True, last_rx_age_s=0.02, losses=0),
        mrac=MracStatus(enabled=True, gain_norm=0.25),
        role="leader" if sysid == 1 else "follower",
    )
    fields.update(kw)
    return VehicleStateMsg(**fields).to_dict()


def _formation(t_s: float, **kw) -> dict:
    f = dict(
        sysid=2,
        leader=1,
        slot_forward_m=-100.0,
        slot_lateral_m=-100.0,
        e_f_m=1.5,
        e_l_m=-0.5,
        v_star_mps=10.2,
        omega_star_rps=0.0,
        v_v_mps=0.0,
        omega_v_rps=0.0,
    )
    f.update(kw)
    return FormationMsg(t_s, 1, (FollowerFormation(**f),)).to_dict()


def _config() -> dict:
    sc = load_scenario("paper-s1")
    return {"schema": "mavform.config/1", "fleet": "f", "scenario": scenario_json(sc), "leader": 1}


def test_slot_point_is_behind_and_left_of_a_north_flying_leader() -> None:
    # d_f = -100 (behind), d_l = -100 (left): flying north, left is west.
    assert slot_point_m(0.0, 0.0, 0.0, -100.0, -100.0) == pytest.approx((-100.0, -100.0))
    # Flying east, behind is west and left is north.
    assert slot_point_m(0.0, 0.0, math.pi / 2, -100.0, -100.0) == pytest.approx((100.0, -100.0))


def test_closest_approach_of_crossing_and_parting_tracks() -> None:
    # Head-on along north, 100 m apart, closing at 20 m/s: meet at t = 5 s.
    t, d = closest_approach(100.0, 0.0, -20.0, 0.0, 60.0)
    assert t == pytest.approx(5.0) and d == pytest.approx(0.0, abs=1e-9)
    # Offset 30 m east: miss by 30 m.
    t, d = closest_approach(100.0, 30.0, -20.0, 0.0, 60.0)
    assert t == pytest.approx(5.0) and d == pytest.approx(30.0)
    # Parting: the closest is now.
    assert closest_approach(100.0, 0.0, 5.0, 0.0, 60.0) == pytest.approx((0.0, 100.0))
    # Beyond the horizon: the distance at the horizon.
    t, d = closest_approach(1000.0, 0.0, -1.0, 0.0, 60.0)
    assert t == 60.0 and d == pytest.approx(940.0)


def test_vectorised_closest_approach_matches_the_scalar_one() -> None:
    rng = np.random.default_rng(3)
    own = rng.normal(0.0, 200.0, (7, 4))
    others = rng.normal(0.0, 200.0, (5, 4))
    idx, _t, d = closest_approaches(own, others, 60.0, exclude_self=False)
    for i in range(7):
        best = min(
            (closest_approach(*(others[j] - own[i]), 60.0)[1], j) for j in range(others.shape[0])
        )
        assert idx[i] == best[1] and d[i] == pytest.approx(best[0])
    same_idx, _, _ = closest_approaches(own, own, 60.0, exclude_self=True)
    assert all(same_idx[i] != i for i in range(7))


def test_config_view_reads_obstacles_rings_and_current_slots() -> None:
    cfg = _config()
    cfg["slots"] = {"2": {"forward_m": -50.0, "lateral_m": -120.0}}
    view = config_view(cfg)
    assert view.scenario == "paper-s1" and view.leader == 1
    assert (view.d_min_m, view.d_max_m) == (50.0, 100.0)
    assert view.slots[2] == (-50.0, -120.0) and view.slots[3] == (-100.0, 100.0)
    (ob,) = view.obstacles
    assert ob.ident == "traffic-a00001" and ob.position_m(10.0) == (2070.0 - 200.0, 368.0 - 50.0)
    # A garbled answer from the bus gives defaults, not an exception.
    junk = config_view({"scenario": {"obstacles": [1, {"north_m": "x"}], "followers": "no"}})
    assert junk.obstacles == () and junk.d_min_m is None and dict(junk.slots) == {}


def test_frame_from_bus_payloads() -> None:
    m = FleetMap()
    assert not m.ingest("mavform/f/vehicle/1/state", _state(1, 1.0, 0.0, 0.0))
    m.ingest("mavform/f/vehicle/2/state", _state(2, 1.0, -99.0, -101.0, faults=("aileron",)))
    assert m.ingest(
        "mavform/f/formation", _formation(1.0, avoidance_active=True, avoidance_against=("uav-3",))
    )
    m.ingest("mavform/f/events", EventMsg(1.0, "fault_injected", 2, "aileron stuck").to_dict())
    assert m.unconfigured() == ["f"]
    m.set_config("f", _config())
    frame = m.frame(full=True)
    json.dumps(frame, allow_nan=False)  # the page's JSON: no NaN
    assert frame["schema"] == SCHEMA_FRAME and frame["mode"] == "live" and frame["full"]
    (fleet,) = frame["fleets"]
    assert fleet["fleet"] == "f" and fleet["t_s"] == 1.0 and fleet["leader"] == 1
    assert (fleet["d_min_m"], fleet["d_max_m"]) == (50.0, 100.0)
    v1, v2 = fleet["vehicles"]
    assert v1["role"] == "leader" and v1["slot"] is None and v1["mrac_gain_norm"] == 0.25
    assert v2["faults"] == ["aileron"] and v2["avoiding"] and v2["against"] == ["uav-3"]
    # Slot behind-left of the north-flying leader at the origin; the control
    # point D = 10 m (paper-s1) ahead of the follower: error hypot(1+10, 1).
    assert v2["slot"] == {
        "forward_m": -100.0,
        "lateral_m": -100.0,
        "north_m": -100.0,
        "east_m": -100.0,
    }
    assert v2["error_m"] == pytest.approx(math.hypot(11.0, 1.0), abs=0.01)
    assert v2["e_f_m"] == 1.5 and v2["trail"] == [[-99.0, -101.0]]
    (ob,) = fleet["obstacles"]
    assert (ob["north_m"], ob["east_m"]) == (2050.0, 363.0)  # x = 2070 - 20 t, y = 368 - 5 t
    assert [e["kind"] for e in frame["events"]] == ["fault_injected"]
    assert frame["stats"]["received"] == 4


def test_closest_approach_is_shown_only_within_d_max() -> None:
    m = FleetMap()
    m.set_config("f", _config())
    # At t = 1 s the obstacle is at (2050, 363) m, flying (-20, -5) m/s (paper-s1).
    # Vehicle 1 flies north at 10 m/s from (250, -400): it passes 463 m away.
    m.ingest("mavform/f/vehicle/1/state", _state(1, 1.0, 250.0, -400.0))
    assert m.frame(full=False)["fleets"][0]["vehicles"][0]["cpa"] is None
    # Vehicle 2 from (250, 100): within d_max = 100 m, about a minute ahead.
    m.ingest("mavform/f/vehicle/2/state", _state(2, 1.0, 250.0, 100.0))
    v1, v2 = m.frame(full=False)["fleets"][0]["vehicles"]
    assert v1["cpa"] is None
    t, d = closest_approach(1800.0, 263.0, -30.0, -5.0, 60.0)
    assert v2["cpa"]["against"] == "traffic-a00001"
    assert v2["cpa"]["t_s"] == pytest.approx(t, abs=0.01) and v2["cpa"]["d_m"] == pytest.approx(
        d, abs=0.01
    )
    assert d < 100.0 and 55.0 < t < 60.0
    assert v2["cpa"]["north_m"] == pytest.approx(250.0 + 10.0 * t, abs=0.01)


def test_incremental_frames_carry_no_trails_and_only_the_last_events() -> None:
    m = FleetMap(MapOptions(events_per_frame=2, trail_spacing_s=0.5))
    for k in range(10):
        t = 0.1 * k
        m.ingest("mavform/f/vehicle/1/state", _state(1, t, 1.0 * k, 0.0))
        m.ingest("mavform/f/events", EventMsg(t, "info", None, f"e{k}").to_dict())
    frame = m.frame(full=False)
    assert "trail" not in frame["fleets"][0]["vehicles"][0]
    assert [e["detail"] for e in frame["events"]] == ["e8", "e9"]
    assert [e["seq"] for e in frame["events"]] == [9, 10]
    full = m.frame(full=True)
    assert len(full["events"]) == 10
    assert full["fleets"][0]["vehicles"][0]["trail"] == [[0.0, 0.0], [5.0, 0.0]]  # every 0.5 s


def test_stale_vehicles_unknown_keys_and_a_new_run_on_the_same_name() -> None:
    m = FleetMap()
    m.ingest("mavform/f/vehicle/1/state", _state(1, 10.0, 0.0, 0.0))
    m.ingest("mavform/f/vehicle/2/state", _state(2, 5.0, 0.0, 0.0))
    assert not m.ingest("other/f/x", {"schema": "mavform.state/1"})
    assert not m.ingest("mavform/f/vehicle/2/state", {"schema": "mavform.event/1"})
    assert m.ignored == 2
    v1, v2 = m.frame(full=False)["fleets"][0]["vehicles"]
    assert not v1["stale"] and v2["stale"]
    m.ingest("mavform/f/vehicle/1/state", _state(1, 0.0, 5.0, 0.0))  # time went back
    assert m.frame(full=True)["fleets"][0]["vehicles"][0]["trail"] == [[5.0, 0.0]]


def test_vehicle_without_position_yet_is_listed_with_nulls() -> None:
    m = FleetMap()
    m.ingest("mavform/f/vehicle/4/state", _state(4, 0.0, None, None, heading_rad=None))
    (v,) = m.frame(full=False)["fleets"][0]["vehicles"]
    assert v["north_m"] is None and v["cpa"] is None and v["slot"] is None


def _row(t: float, sysid: int, north: float, **kw) -> TimeseriesRow:
    fields = dict(
        time_s=t,
        sysid=sysid,
        role="leader" if sysid == 1 else "follower",
        north_m=north,
        east_m=0.0 if sysid == 1 else -100.0,
        down_m=-100.0,
        heading_rad=0.0,
        speed_mps=10.0,
        bank_rad=0.0,
        turn_rate_rps=0.0,
        e_f_m=None if sysid == 1 else 0.5,
        e_l_m=None if sysid == 1 else -0.25,
        v_star_mps=None if sysid == 1 else 10.0,
        omega_star_rps=None if sysid == 1 else 0.0,
        v_v_mps=None if sysid == 1 else 0.0,
        omega_v_rps=None if sysid == 1 else 0.0,
        v_cmd_mps=10.0,
        omega_cmd_rps=0.0,
        avoiding=0,
        fault="",
        mode="OFFBOARD",
        armed=1,
        link_ok=1,
    )
    fields.update(kw)
    return TimeseriesRow(**fields)


def _run_dir(tmp_path: Path, metrics: dict | None = None) -> Path:
    d = tmp_path / "run"
    d.mkdir()
    w = TimeseriesWriter(d / "timeseries.csv")
    for k in range(1, 101):  # 5 s at 20 Hz
        t = 0.05 * k
        w.write(_row(t, 1, 10.0 * t))
        w.write(
            _row(
                t, 2, 10.0 * t - 100.0, avoiding=int(t >= 2.0), fault="aileron" if t >= 3.0 else ""
            )
        )
    w.close()
    events = [
        {"event": "avoidance_start", "sysid": 2, "time_s": 2.0, "against": "traffic-a00001"},
        {
            "event": "slot_changed",
            "sysid": 2,
            "time_s": 4.0,
            "forward_m": -50.0,
            "lateral_m": -100.0,
            "previous": [-100.0, -100.0],
        },
    ]
    (d / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events))
    (d / "metrics.json").write_text(json.dumps(metrics or {"scenario": "paper-s1"}))
    return d


def test_replay_frames_follow_the_run(tmp_path: Path) -> None:
    r = load_run(_run_dir(tmp_path))
    assert (r.start_s, r.end_s, r.step_s) == (0.05, 5.0, 0.05)
    assert r.warnings == [] and r.fleet == "paper-s1"
    end = r.frame_at(1e9)  # clamped to the end
    assert end["mode"] == "replay" and end["t_s"] == 5.0
    assert frame_summary(end) == {1: (50.0, 0.0), 2: (-50.0, -100.0)}
    mid = r.frame_at(2.5)
    assert frame_summary(mid) == {1: (25.0, 0.0), 2: (-75.0, -100.0)}
    v2 = mid["fleets"][0]["vehicles"][1]
    assert v2["avoiding"] and v2["against"] == ["traffic-a00001"] and v2["faults"] == []
    assert v2["slot"]["forward_m"] == -100.0  # from the scenario
    assert len(v2["trail"]) == 50 and v2["trail"][-1] == [-75.0, -100.0]
    assert [e["kind"] for e in mid["events"]] == ["avoidance_start"]
    late = r.frame_at(4.5)["fleets"][0]["vehicles"][1]
    assert late["slot"]["forward_m"] == -50.0 and late["faults"] == ["aileron"]  # slot_changed
    assert late["alt_m"] == pytest.approx(588.0)  # home 488 m + 100 m
    assert r.frame_at(-5.0)["t_s"] == 0.05


def test_replay_without_a_known_scenario_says_so(tmp_path: Path) -> None:
    r = load_run(_run_dir(tmp_path, {"scenario": "my-own"}))
    assert r.config is None and r.fleet == "my-own"
    assert any("--scenario" in w for w in r.warnings)
    assert r.frame_at(5.0)["fleets"][0]["obstacles"] == []


@pytest.mark.parametrize(
    ("break_it", "message"),
    [
        (lambda d: (d / "timeseries.csv").unlink(), "no timeseries.csv"),
        (lambda d: (d / "timeseries.csv").write_text("a,b\n1,2\n"), "unexpected header"),
        (lambda d: (d / "events.jsonl").write_text("{not json\n"), "events.jsonl:1"),
        (lambda d: (d / "metrics.json").write_text("[1,"), "metrics.json: not valid JSON"),
    ],
)
def test_broken_run_directories_are_one_line_errors(tmp_path: Path, break_it, message) -> None:
    d = _run_dir(tmp_path)
    break_it(d)
    with pytest.raises(ReplayError, match=message) as exc:
        load_run(d)
    assert "\n" not in str(exc.value)


def test_missing_run_directory_and_unknown_scenario(tmp_path: Path) -> None:
    with pytest.raises(ReplayError, match="no such run directory"):
        load_run(tmp_path / "nope")
    with pytest.raises(ReplayError, match="no such scenario"):
        load_run(_run_dir(tmp_path), scenario="no-such-scenario")


def test_listen_addresses() -> None:
    assert parse_listen("127.0.0.1:0").port == 0
    assert parse_listen("localhost:8765").host == "127.0.0.1"
    assert parse_listen("[::1]:80").loopback
    assert not parse_listen("0.0.0.0:80", allow_remote=True).loopback
    for bad, message in (
        ("0.0.0.0:8765", "--allow-remote"),
        ("10.1.2.3:1", "not a loopback"),
        ("127.0.0.1", "HOST:PORT"),
        ("127.0.0.1:99999", "HOST:PORT"),
        ("example.com:80", "not an IP address"),
    ):
        with pytest.raises(WebError, match=message):
            parse_listen(bad)


def test_several_fleets_in_one_frame() -> None:
    m = FleetMap()
    m.ingest("mavform/alpha/vehicle/1/state", _state(1, 2.0, 0.0, 0.0))
    m.ingest("mavform/bravo/vehicle/1/state", _state(1, 7.0, 500.0, 0.0))
    m.ingest("mavform/bravo/events", EventMsg(7.0, "hold", None, "hold").to_dict())
    m.set_config("bravo", _config())
    frame = m.frame(full=False)
    assert [f["fleet"] for f in frame["fleets"]] == ["alpha", "bravo"]
    assert [f["configured"] for f in frame["fleets"]] == [False, True]
    assert frame["t_s"] == 7.0 and frame["events"][0]["fleet"] == "bravo"
    assert m.unconfigured() == ["alpha"]
