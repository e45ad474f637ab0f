"""Integration: `mavform run` end to end over loopback (sim-vehicle processes, traffic, manager)."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from process_support import alive, children, kill_alive
from pymavlink import mavutil

from mavform.laws.formation import OuterLoopConfig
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
    "flight_realtime_factor",  # issue 11: where the time went, the layout, the ticks
    "timing_s",
    "layout",
    "ticks",
    "min_separation_m",
    "followers",
    "avoidance",
    "faults",
    "vehicles_lost",
    "crashed",  # issue 10's key (docs/scenarios.md); this test had not been told
    "host_channel",  # issue 11: the hosts stepped over their host channel (docs/lockstep.md)
    "outputs",  # issue 11: whether the rows were formatted by a child (docs/scale.md)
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
    for f in m["followers"].values():  # measured: 0.055 m and 0.009 m
        assert math.hypot(f["final_e_f_m"], f["final_e_l_m"]) < 0.2
    assert any(a["against"].startswith("traffic-") for a in m["avoidance"]), m["avoidance"]
    # Issue 9 (the default, protected law): Follower-1's encounter is one turn away and
    # one back, at a bank a pilot would fly (the paper's law alone: 4 reversals, 59 deg).
    (ep,) = [a for a in m["avoidance"] if a["sysid"] == 2 and a["against"].startswith("traffic-")]
    assert ep["bank_reversals"] <= 1 and ep["peak_bank_deg"] <= 35.0, ep  # measured 0, 11 deg
    assert ep["closest_m"] >= D_MIN_M
    assert m["vehicles_lost"] == []
    for name in ("trajectory.png", "distances.png", "speed_bank.png", "timeseries.csv"):
        assert (out / name).stat().st_size > 0


S2_DURATION_S = 90.0
"""paper-s2 up to 30 s after its fault at 60 s (`mavform demo` runs it whole)."""


@pytest.fixture(scope="module")
def s2_runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[Path], dict]:
    """Two lockstep runs of paper-s2's first 90 s (the fault at 60 s), and the first metrics."""
    base = tmp_path_factory.mktemp("s2")
    scenario = load_scenario("paper-s2")
    outs = [base / f"r{k}" for k in range(2)]
    metrics = [
        run_scenario(scenario, out, RunOptions(duration_s=S2_DURATION_S, make_plots=False))
        for out in outs
    ]
    return outs, metrics[0]


def test_paper_s2_fault_travels_the_mavlink_path(s2_runs: tuple[list[Path], dict]) -> None:
    (out, _), m = s2_runs
    assert m["min_separation_m"]["uav_uav"] >= D_MIN_M
    (fault,) = m["faults"]
    assert fault["at_s"] == pytest.approx(60.0) and fault["actuator"] == "aileron"
    rows = read_timeseries(out / "timeseries.csv")
    faulty = [r for r in rows if r["sysid"] == fault["sysid"]]
    assert all(r["fault"] == "" for r in faulty if r["time_s"] < 60.0)
    assert all(r["fault"] == "aileron" for r in faulty if r["time_s"] >= 60.0)
    # The stuck aileron acts on the vehicle: the bank deviates after 60 s (measured
    # 0.48 deg before, 3.4 deg after) and stays small because the MRAC holds it.
    before = max(abs(r["bank_rad"]) for r in faulty if 40.0 <= r["time_s"] < 60.0)
    after = max(abs(r["bank_rad"]) for r in faulty if r["time_s"] >= 60.0)
    assert after > 3.0 * before
    assert math.radians(1.2) < after < math.radians(10.0)
    events = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]
    assert any(e["event"] == "fault_injected" for e in events)
    assert not any(e["event"] == "departed" for e in events)


def test_mrac_over_mavlink_recovers_paper_s2(s2_runs: tuple[list[Path], dict]) -> None:
    """The MRAC, over MAVLink, keeps the faulty follower within 2 m of its slot.

    Measured (lockstep, deterministic): max deviation 1.30 m after the fault, at
    64 s (the default law flies the faulty follower at trim speed for 2 s after
    the fault; 1.156 m before that hold; the paper reports about 1.2 m), the
    error norm never above the 2 m
    recovery threshold, so recovered_at_s = at_s = 60 s.
    """
    _, m = s2_runs
    (fault,) = m["faults"]
    assert fault["recovered_at_s"] is not None, fault
    assert fault["recovered_at_s"] == pytest.approx(fault["at_s"])
    assert 0.5 < fault["max_deviation_m"] < 2.0, fault
    f3 = m["followers"][str(fault["sysid"])]  # still closing at 90 s: measured 0.76 m
    assert math.hypot(f3["final_e_f_m"], f3["final_e_l_m"]) < 2.0


def test_fixed_gain_baseline_fails_paper_s2(tmp_path: Path) -> None:
    """``--no-ftc`` (FTC_MRAC_EN = 0): the same fault throws the follower out.

    Measured (lockstep, deterministic): the vehicle reports it departed the
    linear model's envelope 0.35 s after the fault, the formation error grows
    to 272 m by 90 s (1,200 m by 200 s) and never comes back: no recovery.
    """
    scenario = load_scenario("paper-s2")
    out = tmp_path / "noftc"
    m = run_scenario(
        scenario, out, RunOptions(duration_s=S2_DURATION_S, ftc=False, make_plots=False)
    )
    (fault,) = m["faults"]
    assert fault["recovered_at_s"] is None, fault
    assert fault["max_deviation_m"] > 100.0, fault
    events = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]
    departed = [e for e in events if e["event"] == "departed"]
    assert [e["sysid"] for e in departed] == [fault["sysid"]]
    assert 60.0 < departed[0]["time_s"] < 61.0
    # the healthy follower is untouched by its neighbour's failure (measured 0.105 m)
    f2 = m["followers"]["2"]
    assert math.hypot(f2["final_e_f_m"], f2["final_e_l_m"]) < 0.3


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


def test_lockstep_reruns_are_byte_identical(s2_runs: tuple[list[Path], dict]) -> None:
    """Two lockstep runs of paper-s2 through its fault: every output byte for byte."""
    (a, b), _ = s2_runs
    names = sorted(p.name for p in a.iterdir() if p.suffix in (".tlog", ".csv", ".jsonl"))
    assert names == [
        "events.jsonl",
        "timeseries.csv",
        "vehicle-1.tlog",
        "vehicle-2.tlog",
        "vehicle-3.tlog",
    ]
    assert names == sorted(p.name for p in b.iterdir() if p.suffix in (".tlog", ".csv", ".jsonl"))
    for name in names:
        data = (a / name).read_bytes()
        assert data == (b / name).read_bytes(), name
    assert b"fault_injected" in (a / "events.jsonl").read_bytes()
    assert len((a / "timeseries.csv").read_bytes()) > 100_000
    assert all((a / n).stat().st_size > 100_000 for n in names if n.endswith(".tlog"))


def _by_tick(rows: list[dict]) -> dict[tuple[float, int], dict]:
    return {(round(r["time_s"], 3), r["sysid"]): r for r in rows}


def _pi_decay(gains: OuterLoopConfig, t_s: float) -> float:
    """e(t) / e(0) of eq 8's closed-loop error e' = -kP e - kI int e, from int e = 0.

    With Table I's gains the loop is overdamped (zeta = kP / (2 sqrt kI) = 1.41):
    a difference in initial error decays monotonically and never grows.
    """
    k_p, k_i = gains.k1p, gains.k1i
    root = math.sqrt(k_p * k_p / 4.0 - k_i)  # real: overdamped
    s1, s2 = -k_p / 2.0 + root, -k_p / 2.0 - root
    return (s1 * math.exp(s1 * t_s) - s2 * math.exp(s2 * t_s)) / (s1 - s2)


def test_realtime_agrees_with_lockstep(tmp_path: Path) -> None:
    """Real time flies what lockstep flies, up to what the clocks' offsets explain.

    In real time each vehicle's clock starts with its process, so at the
    manager's first tick the vehicles have flown different times: follower i
    starts with a formation error that differs from lockstep's by de0_i,
    measured here at the first tick both runs share (up to 2.8 m measured, a
    0.28 s start offset, under two CPU hogs). The outer loop (eq 8) is linear
    in the errors and overdamped with Table I's gains, so that difference then
    decays monotonically (``_pi_decay``); each tick may add the flight of one
    tick at trim speed, JITTER_M = V T = 0.5 m (a setpoint one tick late, a
    state one tick old). Hence, derived and not fitted:

    - every tick: |de_f(t)|, |de_l(t)| <= |de0| + JITTER_M
      (measured: at most |de0| + 0.13 m, in 7 runs, 4 of them under two CPU hogs);
    - at the end: |de(8 s)| <= decay(8 s) |de0| + JITTER_M (decay 0.14;
      measured <= 0.29 m for de0 = 2.8 m);
    - min UAV-UAV separation: |d sep| <= max |de0| + 2 JITTER_M (two vehicles; measured
      <= 2.1 m for de0 = 2.8 m);
    - the leader's turn from t = 2 to 8 s (0.0524 rad at 0.5 deg/s) within
      3 mrad: the window's ends are sampled up to a tick apart (w_L 2T = 0.9
      mrad) and the course comes from GLOBAL_POSITION_INT velocities in cm/s
      (one count at 10 m/s is 1 mrad, at either end); measured <= 1.0 mrad.
    """
    scenario = load_scenario("paper-s1")
    tick_s = 1.0 / scenario.outer_loop.rate_hz
    jitter_m = scenario.leader.speed_mps * tick_s
    lock = run_scenario(scenario, tmp_path / "lock", RunOptions(duration_s=8.0, make_plots=False))
    real = run_scenario(
        scenario, tmp_path / "real", RunOptions(lockstep=False, duration_s=8.0, make_plots=False)
    )
    lock_rows = _by_tick(read_timeseries(tmp_path / "lock" / "timeseries.csv"))
    real_rows = _by_tick(read_timeseries(tmp_path / "real" / "timeseries.csv"))
    common = sorted(set(lock_rows) & set(real_rows))
    assert real["min_separation_m"]["uav_uav"] >= D_MIN_M
    assert real["avoidance"] == [] == lock["avoidance"]  # nothing within d_max in 8 s
    # Every tick of the 8 s (0..160) was flown or counted as skipped, none twice.
    ticks = real["ticks"]
    assert ticks["count"] + ticks["skipped_ticks"] == round(8.0 / tick_s) + 1, ticks
    de0_max = 0.0
    for sysid in (f.sysid for f in scenario.followers):
        ticks = [k for k in common if k[1] == sysid and real_rows[k]["e_f_m"] is not None]
        assert ticks and ticks[0][0] <= 0.5, "the follower's errors from the first ticks"
        diffs = [
            (
                real_rows[k]["e_f_m"] - lock_rows[k]["e_f_m"],
                real_rows[k]["e_l_m"] - lock_rows[k]["e_l_m"],
            )
            for k in ticks
        ]
        de0_f, de0_l = diffs[0]
        de0_max = max(de0_max, abs(de0_f), abs(de0_l))
        for (df, dl), k in zip(diffs, ticks, strict=True):
            assert abs(df) <= abs(de0_f) + jitter_m, (k, df, de0_f)
            assert abs(dl) <= abs(de0_l) + jitter_m, (k, dl, de0_l)
        decay = _pi_decay(scenario.outer_loop, ticks[-1][0] - ticks[0][0])
        f, g = lock["followers"][str(sysid)], real["followers"][str(sysid)]
        assert abs(g["final_e_f_m"] - f["final_e_f_m"]) <= decay * abs(de0_f) + jitter_m
        assert abs(g["final_e_l_m"] - f["final_e_l_m"]) <= decay * abs(de0_l) + jitter_m
    d_sep = real["min_separation_m"]["uav_uav"] - lock["min_separation_m"]["uav_uav"]
    assert abs(d_sep) <= de0_max + 2.0 * jitter_m, (d_sep, de0_max)
    leader = scenario.leader.sysid
    turns = []
    for rows in (lock_rows, real_rows):
        track = [rows[k] for k in sorted(rows) if k[1] == leader and k[0] >= 2.0]
        assert all(r["mode"] == "OFFBOARD" for r in track)
        turns.append(track[-1]["heading_rad"] - track[0]["heading_rad"])
    # lockstep: 0.052035 rad measured against 0.052360 nominal (the roll-in); 3x margin
    assert turns[0] == pytest.approx(math.radians(0.5) * 6.0, abs=0.001)
    assert turns[1] == pytest.approx(turns[0], abs=0.003)


def test_a_late_tick_leaves_the_vehicle_clocks_where_they_were(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """After a tick that ran late, states are not stamped early for the rest of the run.

    Real time maps each vehicle's clock to the manager's by the smallest receive
    time minus vehicle time seen. The law stalls once for 0.4 s at t = 2 s (a
    manager descheduled); the next ticks run late and read the telemetry that came
    meanwhile. Until 12-18 those reads were stamped with the tick's due time,
    earlier than the arrival, and the offset fell by about the stall: every later
    state was 0.25-0.35 s "old" at its tick (state_age p50 250 ms after a 0.3 s
    stall, measured) and dead-reckoned that far. Now it is 0.4 ms (p50) and at most
    50.4 ms, one telemetry period, as without a stall.
    """
    from mavform.laws import controller as controller_mod

    step = controller_mod.FormationController.step
    stalled: list[float] = []

    def stalling_step(self: Any, t_s: float, *args: Any, **kwargs: Any) -> Any:
        if t_s >= 2.0 and not stalled:
            stalled.append(t_s)
            wall_sleep_s(0.4)
        return step(self, t_s, *args, **kwargs)

    monkeypatch.setattr(controller_mod.FormationController, "step", stalling_step)
    metrics = run_scenario(
        load_scenario("paper-s1"),
        tmp_path / "rt",
        RunOptions(lockstep=False, duration_s=6.0, make_plots=False),
    )
    ticks = metrics["ticks"]
    assert stalled and ticks["late_ticks"] >= 1, ticks  # the stall made ticks late
    assert ticks["skipped_ticks"] == 0, ticks  # 0.4 s is within max_lag_s: none skipped
    age = ticks["state_age_ms"]
    assert age["p50"] < 60.0, age  # two thirds of the run come after the stall
    assert metrics["vehicles_lost"] == []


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


def _signal_mid_flight(tmp_path: Path, sigint: Any, signum: int) -> tuple[int, str, set[int]]:
    """Start paper-s1 (a process per vehicle and the traffic's own) with SIGINT set to
    ``sigint`` in the child, send ``signum`` once it has flown a little; returns its exit
    code, its stderr and its children, each waited for (bounded) to be gone."""
    inherited = signal.signal(signal.SIGINT, sigint)
    try:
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
                "--vehicles-per-process",
                "1",  # a process per vehicle: every one of them must be stopped
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
    finally:
        signal.signal(signal.SIGINT, inherited)
    kids: set[int] = set()
    try:
        deadline = wall_s() + 30.0
        while wall_s() < deadline and len(kids) < 4:  # 3 vehicles + traffic
            kids |= children(proc.pid)
            wall_sleep_s(0.05)
        assert len(kids) >= 4, "children did not start"
        csv_path = tmp_path / "o" / "timeseries.csv"
        deadline = wall_s() + 30.0
        while wall_s() < deadline and (
            not csv_path.exists() or len(csv_path.read_bytes().splitlines()) < 4
        ):
            wall_sleep_s(0.05)  # until the manager loop has flown a little
        proc.send_signal(signum)
        rc = proc.wait(timeout=20)
        assert proc.stderr is not None
        err = proc.stderr.read()
        deadline = wall_s() + 5.0  # stopped by the run (SIGTERM, 3 s, SIGKILL), not orphaned
        while wall_s() < deadline and any(alive(k) for k in kids):
            wall_sleep_s(0.05)
        return rc, err, kids
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=5)
        if proc.stderr is not None:
            proc.stderr.close()
        kill_alive(kids)


def test_sigint_leaves_no_process_behind(tmp_path: Path) -> None:
    # A child inherits an ignored SIGINT (this suite started as a background job of a
    # script ignores it, and so would its `mavform run`), not a handler: with the
    # default one here, the run gets Python's KeyboardInterrupt, as at a terminal.
    rc, _err, kids = _signal_mid_flight(tmp_path, signal.default_int_handler, signal.SIGINT)
    assert rc == 130
    assert not any(alive(k) for k in kids)
    rows = read_timeseries(tmp_path / "o" / "timeseries.csv")
    assert rows  # what was flown before Ctrl-C is on disk and readable


def test_sigterm_stops_every_process_even_with_sigint_ignored(tmp_path: Path) -> None:
    # As a supervisor, a CI job's timeout or a test's terminate() stops it; started with
    # SIGINT ignored, as a background job of a script is (Ctrl-C cannot reach it).
    rc, err, kids = _signal_mid_flight(tmp_path, signal.SIG_IGN, signal.SIGTERM)
    assert rc == 143, err
    assert err.strip().splitlines()[-1] == "mavform: terminated; every process stopped"
    assert "Traceback" not in err
    assert not any(alive(k) for k in kids)
    rows = read_timeseries(tmp_path / "o" / "timeseries.csv")
    assert rows  # what was flown before SIGTERM is on disk and readable
