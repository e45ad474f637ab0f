"""Integration: `mavform run` end to end over loopback (sim-vehicle processes, traffic, manager)."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink import mavutil

from mavform.outputs.files import read_timeseries
from mavform.running.options import RunOptions
from mavform.running.runner import RunError, run_scenario
from mavform.scenario.loader import load_scenario
from mavlayer.clock import wall_s, wall_sleep_s

D_MIN_M = 50.0
DESIGN_KEYS = {
    "scenario",
    "duration_s",
    "wall_s",
    "realtime_factor",
    "min_separation_m",
    "followers",
    "avoidance",
    "faults",
    "vehicles_lost",
}
FOLLOWER_KEYS = {
    "max_abs_e_f_m",
    "max_abs_e_l_m",
    "final_e_f_m",
    "final_e_l_m",
    "rms_e_last_50s_m",
}


@pytest.fixture(scope="module")
def s1_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("s1") / "run"
    metrics = run_scenario(load_scenario("paper-s1"), out)
    return out, metrics


def test_paper_s1_whole_meets_invariants(s1_run: tuple[Path, dict]) -> None:
    out, m = s1_run
    assert m["duration_s"] == pytest.approx(200.0)
    assert m["min_separation_m"]["uav_uav"] >= D_MIN_M
    assert m["min_separation_m"]["uav_obstacle"] >= D_MIN_M
    for f in m["followers"].values():
        assert math.hypot(f["final_e_f_m"], f["final_e_l_m"]) < 2.0
    assert any(a["against"].startswith("traffic-") for a in m["avoidance"]), m["avoidance"]
    assert m["vehicles_lost"] == []
    for name in ("trajectory.png", "distances.png", "speed_bank.png", "timeseries.csv"):
        assert (out / name).stat().st_size > 0


def test_paper_s2_fault_travels_the_mavlink_path(tmp_path: Path) -> None:
    # First 90 s of paper-s2 (the fault is at 60 s); `mavform demo` runs it whole.
    m = run_scenario(
        load_scenario("paper-s2"), tmp_path / "s2", RunOptions(duration_s=90.0, make_plots=False)
    )
    assert m["min_separation_m"]["uav_uav"] >= D_MIN_M
    (fault,) = m["faults"]
    assert fault["at_s"] == pytest.approx(60.0) and fault["actuator"] == "aileron"
    rows = read_timeseries(tmp_path / "s2" / "timeseries.csv")
    faulty = [r for r in rows if r["sysid"] == fault["sysid"]]
    assert all(r["fault"] == "" for r in faulty if r["time_s"] < 60.0)
    assert all(r["fault"] == "aileron" for r in faulty if r["time_s"] >= 60.0)
    # The stuck aileron acts on the vehicle (bank deviates after 60 s) yet stays bounded.
    before = max(abs(r["bank_rad"]) for r in faulty if 40.0 <= r["time_s"] < 60.0)
    after = max(abs(r["bank_rad"]) for r in faulty if r["time_s"] >= 60.0)
    assert after > before
    assert after < math.radians(60.0)
    events = [json.loads(x) for x in (tmp_path / "s2" / "events.jsonl").read_text().splitlines()]
    assert any(e["event"] == "fault_injected" for e in events)


def test_metrics_json_has_exactly_the_design_keys(s1_run: tuple[Path, dict]) -> None:
    out, _ = s1_run
    doc = json.loads((out / "metrics.json").read_text())
    assert set(doc) == DESIGN_KEYS
    assert set(doc["min_separation_m"]) == {"uav_uav", "uav_obstacle"}
    assert set(doc["followers"]) == {"2", "3"}
    for f in doc["followers"].values():
        assert set(f) == FOLLOWER_KEYS


def test_tlog_is_readable_by_pymavlink(s1_run: tuple[Path, dict]) -> None:
    out, _ = s1_run
    conn = mavutil.mavlink_connection(str(out / "vehicle-2.tlog"))
    types: dict[str, int] = {}
    last_t = -1.0
    for _ in range(200_000):
        msg = conn.recv_match()
        if msg is None:
            break
        types[msg.get_type()] = types.get(msg.get_type(), 0) + 1
        assert msg._timestamp >= last_t  # monotonic timestamps
        last_t = msg._timestamp
    assert types.get("GLOBAL_POSITION_INT", 0) > 1000
    assert types.get("SET_POSITION_TARGET_LOCAL_NED", 0) > 1000
    assert types.get("HEARTBEAT", 0) > 100


def test_lockstep_reruns_are_byte_identical(tmp_path: Path) -> None:
    scenario = load_scenario("paper-s1")
    for k in range(2):
        run_scenario(scenario, tmp_path / f"r{k}", RunOptions(duration_s=10.0, make_plots=False))
    a = (tmp_path / "r0" / "timeseries.csv").read_bytes()
    b = (tmp_path / "r1" / "timeseries.csv").read_bytes()
    assert len(a) > 10_000
    assert a == b
    assert (tmp_path / "r0" / "vehicle-1.tlog").read_bytes() == (
        tmp_path / "r1" / "vehicle-1.tlog"
    ).read_bytes()


def _after(rows: list[dict], t0_s: float, sysid: int) -> list[dict]:
    return [r for r in rows if r["sysid"] == sysid and r["time_s"] >= t0_s]


def test_realtime_agrees_with_lockstep(tmp_path: Path) -> None:
    """Real time and lockstep fly the same formation, within the real-time jitter.

    Measured (5 real-time runs of 8 s against lockstep, loaded 2-core machine):
    the vehicles' own clocks start with their processes, up to ~0.3 s apart, and
    the first setpoints land up to a tick late, so the followers settle on a
    slightly different transient: final e_l differed by up to 1.6 m, min
    separation by up to 1.0 m, max |e_l| after bring-up (t >= 4 s) was up to
    3.4 m above lockstep's. Tolerances are about twice that (3 m, i.e. 0.3 s of
    flight at 10 m/s; max |e| within 6 m). What must agree tightly is what the
    setpoints fly: the leader's turn from t = 2 to 8 s (0.05 rad at 0.5 deg/s;
    flown in OFFBOARD in both modes) within 0.01 rad, and OFFBOARD held.
    """
    scenario = load_scenario("paper-s1")
    lock = run_scenario(scenario, tmp_path / "lock", RunOptions(duration_s=8.0, make_plots=False))
    real = run_scenario(
        scenario, tmp_path / "real", RunOptions(lockstep=False, duration_s=8.0, make_plots=False)
    )
    lock_rows = read_timeseries(tmp_path / "lock" / "timeseries.csv")
    real_rows = read_timeseries(tmp_path / "real" / "timeseries.csv")
    assert real["min_separation_m"]["uav_uav"] >= D_MIN_M
    assert real["min_separation_m"]["uav_uav"] == pytest.approx(
        lock["min_separation_m"]["uav_uav"], abs=3.0
    )
    for sysid, f in lock["followers"].items():
        g = real["followers"][sysid]
        assert g["final_e_f_m"] == pytest.approx(f["final_e_f_m"], abs=3.0)
        assert g["final_e_l_m"] == pytest.approx(f["final_e_l_m"], abs=3.0)
        for name in ("e_f_m", "e_l_m"):
            worst = [
                max(abs(r[name]) for r in _after(rows, 4.0, int(sysid)))
                for rows in (lock_rows, real_rows)
            ]
            assert worst[1] <= worst[0] + 6.0, (sysid, name, worst)
    leader = scenario.leader.sysid
    turns = []
    for rows in (lock_rows, real_rows):
        track = _after(rows, 2.0, leader)
        assert all(r["mode"] == "OFFBOARD" for r in track)
        turns.append(track[-1]["heading_rad"] - track[0]["heading_rad"])
    assert turns[0] == pytest.approx(math.radians(0.5) * 6.0, abs=0.01)
    assert turns[1] == pytest.approx(turns[0], abs=0.01)


def test_refuses_non_empty_out_dir(tmp_path: Path) -> None:
    (tmp_path / "old.txt").write_text("earlier run")
    with pytest.raises(RunError, match="not empty"):
        run_scenario(load_scenario("paper-s1"), tmp_path, RunOptions(duration_s=1.0))
    assert (tmp_path / "old.txt").read_text() == "earlier run"


def test_unknown_key_exits_2_naming_the_key(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    text = (
        Path(load_scenario.__code__.co_filename)
        .parent.joinpath("bundled", "paper-s1.toml")
        .read_text()
    )
    bad.write_text(text.replace("seed = 0", "seed = 0\nbogus_key = 1"))
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "mavform.cli",
            "run",
            str(bad),
            "--out",
            str(tmp_path / "o"),
            "--no-bus",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "bogus_key" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    proc = subprocess.run(
        [sys.executable, "-m", "mavform.cli", "run", "paper-s1", "--no-bus", "--bogus-flag"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and "Traceback" not in proc.stderr


def _children(pid: int) -> set[int]:
    out: set[int] = set()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == pid:
            out.add(int(entry.name))
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def test_sigint_leaves_no_process_behind(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "mavform.cli",
            "run",
            "paper-s1",
            "--out",
            str(tmp_path / "o"),
            "--no-bus",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        kids: set[int] = set()
        deadline = wall_s() + 30.0
        while wall_s() < deadline and len(kids) < 4:  # 3 vehicles + traffic
            kids |= _children(proc.pid)
            wall_sleep_s(0.05)
        assert len(kids) >= 4, "children did not start"
        csv_path = tmp_path / "o" / "timeseries.csv"
        deadline = wall_s() + 30.0
        while wall_s() < deadline and (
            not csv_path.exists() or len(csv_path.read_bytes().splitlines()) < 4
        ):
            wall_sleep_s(0.05)  # until the manager loop has flown a little
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=20)
        assert rc == 130
        deadline = wall_s() + 5.0
        while wall_s() < deadline and any(_alive(k) for k in kids):
            wall_sleep_s(0.05)
        assert not any(_alive(k) for k in kids)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=5)
    rows = read_timeseries(tmp_path / "o" / "timeseries.csv")
    assert rows  # what was flown before Ctrl-C is on disk and readable
