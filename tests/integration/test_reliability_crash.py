"""Integration: kill -9 of a vehicle, of the manager and of `mavform run`, mid-flight.

Every run here is a real `mavform run` process with its sim-vehicle children
over loopback. The test kills processes with SIGKILL and checks what a user
relies on: the run goes on, lost vehicles are reported and rejoin, a restarted
manager picks the fleet up, and what is on disk is whole and readable. Every
process started (including the orphans of a killed runner, found through the
run's processes.json) is killed in a finally block.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink import mavutil
from vehicle_support import MavClient, Message

from mavform.outputs.files import PROTECTED_COLUMNS, read_timeseries
from mavlayer.clock import wall_s, wall_sleep_s
from mavlayer.modes import FlightMode

D_MIN_M = 50.0
MAVFORM = [sys.executable, "-m", "mavform.cli"]
FAILSAFE_DEADLINE_S = 20.0
"""Bounded wait for a vehicle's failsafe LOITER after the manager died (1 s of flight)."""
ATTACH_ERROR_BOUND_M = 1.5
"""Bound on each follower's |(e_f, e_l)| 25 s after a manager re-attached (real time):
3x the largest measured, 0.53 m (follower 3; follower 2: 0.19 m)."""
RESPAWN_ERROR_BOUND_M = 0.5
"""Bound on the respawned follower's final |(e_f, e_l)| at 60 s: measured 0.11 m when
killed at 15 s of simulation time; the kill lands later when the machine is loaded
(the lockstep run flies about 20 s of simulation per wall second), leaving less time
to converge, hence about 5x."""


def _start_run(out: Path, *args: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [*MAVFORM, "run", "paper-s1", "--out", str(out), "--no-bus", "--no-plots", *args],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def _csv_last_time(path: Path) -> float:
    try:
        lines = path.read_text(encoding="ascii").splitlines()
    except (OSError, UnicodeDecodeError):
        return -1.0
    for line in reversed(lines[1:]):
        try:
            return float(line.split(",", 1)[0])
        except ValueError:
            continue
    return -1.0


def _wait_csv_time(out: Path, t_s: float, proc: subprocess.Popen[bytes], timeout_s: float) -> None:
    deadline = wall_s() + timeout_s
    while wall_s() < deadline:
        if _csv_last_time(out / "timeseries.csv") >= t_s:
            return
        if proc.poll() is not None:
            raise AssertionError(
                f"run ended early: {proc.stderr.read().decode() if proc.stderr else ''}"
            )
        wall_sleep_s(0.02)
    raise AssertionError(f"timeseries.csv never reached {t_s} s")


def _processes(out: Path) -> list[dict]:
    deadline = wall_s() + 30.0
    while wall_s() < deadline:
        try:
            return json.loads((out / "processes.json").read_text())["processes"]
        except (OSError, ValueError):
            wall_sleep_s(0.05)
    raise AssertionError("no processes.json")


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    return "\nState:\tZ" not in state


def _kill(pid: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.kill(pid, signal.SIGKILL)


@pytest.fixture
def cleanup() -> Iterator[list]:
    """Popen objects and run dirs whose processes must all be dead at teardown."""
    things: list = []
    try:
        yield things
    finally:
        for thing in things:
            if isinstance(thing, subprocess.Popen):
                if thing.poll() is None:
                    thing.kill()
                thing.wait(timeout=10)
                for pipe in (thing.stdout, thing.stderr):
                    if pipe is not None:
                        pipe.close()
            else:
                try:
                    procs = json.loads((Path(thing) / "processes.json").read_text())["processes"]
                except (OSError, ValueError):
                    procs = []
                for p in procs:
                    if _alive(p["pid"]):
                        _kill(p["pid"])


def _events(out: Path) -> list[dict]:
    return [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines() if x]


def test_kill_9_of_a_vehicle_run_goes_on_lost_and_respawned(tmp_path: Path, cleanup: list) -> None:
    out = tmp_path / "run"
    run = _start_run(out, "--respawn-lost", "--duration-s", "60")
    cleanup += [run, out]
    _wait_csv_time(out, 12.0, run, 60.0)
    victim = next(p for p in _processes(out) if p["sysid"] == 3)
    os.kill(victim["pid"], signal.SIGKILL)
    assert run.wait(timeout=90) == 0, run.stderr.read().decode() if run.stderr else ""
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["vehicles_lost"] == [3]
    events = _events(out)
    kinds = [(e["event"], e.get("sysid")) for e in events if e["event"] != "avoidance_start"]
    assert ("process_exited", 3) in kinds and ("link_lost", 3) in kinds
    respawn = next(e for e in events if e["event"] == "vehicle_respawned")
    assert respawn["sysid"] == 3 and respawn["port"] == victim["port"]
    lost_t = next(e["time_s"] for e in events if e["event"] == "link_lost")
    back = [
        e for e in events if e["event"] == "offboard" and e["sysid"] == 3 and e["time_s"] > lost_t
    ]
    assert back, "the respawned vehicle is back in OFFBOARD"
    rows = read_timeseries(out / "timeseries.csv")
    assert max(float(r["time_s"]) for r in rows) == pytest.approx(60.0)
    end = [r for r in rows if float(r["time_s"]) == 60.0]
    assert {r["sysid"]: (r["mode"], r["link_ok"]) for r in end} == {
        1: ("OFFBOARD", 1),
        2: ("OFFBOARD", 1),
        3: ("OFFBOARD", 1),
    }
    # the restarted vehicle started where the dead one was expected to be and rejoined its slot
    f3 = metrics["followers"]["3"]
    assert math.hypot(f3["final_e_f_m"], f3["final_e_l_m"]) < RESPAWN_ERROR_BOUND_M, f3
    assert metrics["min_separation_m"]["uav_uav"] >= D_MIN_M


def _first_modes(tlog: Path, sysid: int, n: int) -> list[str]:
    log = mavutil.mavlink_connection(str(tlog))
    modes: list[str] = []
    try:
        for _ in range(100_000):
            msg = log.recv_match(type="HEARTBEAT")
            if msg is None or len(modes) >= n:
                break
            if msg.get_srcSystem() == sysid and msg.get_srcComponent() == 1:
                mode = FlightMode.from_custom_mode(int(msg.custom_mode))
                modes.append(mode.name if mode else "?")
    finally:
        log.close()
    return modes


def _is_loiter(msg: Message) -> bool:
    return (
        msg.get_type() == "HEARTBEAT"
        and msg.get_srcComponent() == 1
        and FlightMode.from_custom_mode(int(msg.custom_mode)) is FlightMode.LOITER
    )


def test_kill_9_of_the_manager_vehicles_loiter_attached_manager_resumes(
    tmp_path: Path, cleanup: list
) -> None:
    first = tmp_path / "first"
    run = _start_run(first, "--realtime", "--orphan-timeout-s", "30", "--duration-s", "120")
    cleanup += [run, first]
    _wait_csv_time(first, 4.0, run, 60.0)
    procs = _processes(first)
    # A second GCS widens the failsafe loiter (NAV_LOITER_RAD 1000 m, as one would for a
    # formation: 100 m circles would swing the whole formation 30 deg around in 5 s).
    for p in procs:
        if p["sysid"] is None:
            continue
        client = MavClient((p["host"], p["port"]))
        try:
            client.send(client.mav.param_set_encode(p["sysid"], 1, b"NAV_LOITER_RAD", 1000.0, 9))
            pv = client.wait_for("PARAM_VALUE", 5.0, lambda m: m.param_id == "NAV_LOITER_RAD")
        finally:
            client.close()
        assert pv.param_value == pytest.approx(1000.0)
    run.kill()  # SIGKILL: no cleanup, the vehicles (own sessions) keep flying
    run.wait(timeout=10)
    vehicles = [p for p in procs if p["sysid"] is not None]
    assert len(vehicles) == 3 and all(_alive(p["pid"]) for p in vehicles)
    for p in vehicles:  # every vehicle fails safe (COM_OF_LOSS_T = 1 s): watch its HEARTBEATs
        client = MavClient((p["host"], p["port"]))
        try:
            client.heartbeat()
            modes = [
                FlightMode.from_custom_mode(int(hb.custom_mode))
                for hb in client.collect_until(
                    lambda ms: any(_is_loiter(m) for m in ms), FAILSAFE_DEADLINE_S
                )
                if hb.get_type() == "HEARTBEAT" and hb.get_srcComponent() == 1
            ]
        finally:
            client.close()
        assert modes[-1] is FlightMode.LOITER, modes
    second = tmp_path / "second"
    attach = [f"--attach={p['sysid']}={p['host']}:{p['port']}" for p in vehicles]
    cleanup.append(second)
    res = subprocess.run(
        [
            *MAVFORM,
            "run",
            "paper-s1",
            "--realtime",
            "--out",
            str(second),
            "--no-bus",
            "--no-plots",
            "--duration-s",
            "25",
            *attach,
        ],
        capture_output=True,
        timeout=90,
    )
    assert res.returncode == 0, res.stderr.decode()
    for p in vehicles:
        assert _alive(p["pid"]), "an attached run does not stop vehicles it did not start"
        # the attached manager brought each vehicle back into OFFBOARD
        modes = _first_modes(second / f"vehicle-{p['sysid']}.tlog", p["sysid"], 40)
        assert "OFFBOARD" in modes, modes
    rows = read_timeseries(second / "timeseries.csv")
    end_t = max(float(r["time_s"]) for r in rows)
    end = {r["sysid"]: r for r in rows if float(r["time_s"]) == end_t}
    assert all(r["mode"] == "OFFBOARD" for r in end.values())
    metrics = json.loads((second / "metrics.json").read_text())
    assert metrics["min_separation_m"]["uav_uav"] >= D_MIN_M
    for sysid in ("2", "3"):
        f = metrics["followers"][sysid]
        assert math.hypot(f["final_e_f_m"], f["final_e_l_m"]) < ATTACH_ERROR_BOUND_M, (sysid, f)


def test_kill_9_of_mavform_run_leaves_whole_files_and_orphans_exit(
    tmp_path: Path, cleanup: list
) -> None:
    out = tmp_path / "run"
    run = _start_run(out, "--orphan-timeout-s", "3")
    cleanup += [run, out]
    _wait_csv_time(out, 30.0, run, 60.0)
    procs = _processes(out)
    run.kill()
    run.wait(timeout=10)
    # the simulation time reached: ask each orphaned lockstep vehicle (SYSTEM_TIME(0, 0)
    # is answered with "done at" its own time, without stepping it)
    reached_ms = 0
    for p in procs:
        if p["sysid"] is None:
            continue
        client = MavClient((p["host"], p["port"]))
        try:
            msgs = client.lockstep_to(0, timeout_s=5.0)
        finally:
            client.close()
        done = [m for m in msgs if m.get_type() == "SYSTEM_TIME" and m.time_unix_usec == 0]
        reached_ms = max(reached_ms, int(done[-1].time_boot_ms))
    assert reached_ms >= 30_000
    text = (out / "timeseries.csv").read_text(encoding="ascii")
    assert text.endswith("\n"), "only whole lines on disk"
    lines = text.splitlines()
    # the default (protected) law's header: the contract's columns, then the look-ahead's
    assert lines[0].split(",") == list(PROTECTED_COLUMNS)
    assert all(len(line.split(",")) == len(PROTECTED_COLUMNS) for line in lines[1:])
    last_s = float(lines[-1].split(",")[0])
    assert last_s >= reached_ms / 1000.0 - 1.0 - 0.05, (last_s, reached_ms)
    for tlog in sorted(out.glob("vehicle-*.tlog")):
        log = mavutil.mavlink_connection(str(tlog))
        try:
            n = 0
            for _ in range(1_000_000):
                if log.recv_msg() is None:
                    break
                n += 1
        finally:
            log.close()
        assert n > 100
        dump = subprocess.run(
            # pymavlink's script beside this interpreter (the venv need not be on PATH)
            [
                str(Path(sys.executable).with_name("mavlogdump.py")),
                "--types",
                "HEARTBEAT",
                str(tlog),
            ],
            capture_output=True,
            timeout=60,
        )
        assert dump.returncode == 0 and b"HEARTBEAT" in dump.stdout
    # orphans exit by themselves (--orphan-timeout 3 s of silence), the traffic's host too
    _assert_orphans_exit(procs, 15.0)


def _assert_orphans_exit(procs: list[dict], deadline_s: float) -> None:
    """Every process of processes.json (vehicles and traffic) ends within ``deadline_s``."""
    deadline = wall_s() + deadline_s
    while wall_s() < deadline and any(_alive(p["pid"]) for p in procs):
        wall_sleep_s(0.1)
    assert not [(p["name"], p["pid"]) for p in procs if _alive(p["pid"])]


def test_kill_9_of_a_real_time_run_leaves_no_process_behind(tmp_path: Path, cleanup: list) -> None:
    # Real time: the obstacles fly in a traffic source of their own, which ends after the
    # run's orphan timeout without its manager's heartbeats, as the vehicles do.
    out = tmp_path / "run"
    run = _start_run(out, "--realtime", "--orphan-timeout-s", "2", "--duration-s", "60")
    cleanup += [run, out]
    _wait_csv_time(out, 2.0, run, 60.0)
    procs = _processes(out)
    traffic = [p for p in procs if p["name"] == "traffic"]
    assert traffic and all(p["pid"] not in (q["pid"] for q in procs if q["sysid"]) for p in traffic)
    # 4 s of flight more than the 2 s orphan timeout: the manager's heartbeats keep them
    _wait_csv_time(out, 6.0, run, 60.0)
    assert all(_alive(p["pid"]) for p in procs), "a source with its manager must not end"
    run.kill()
    run.wait(timeout=10)
    _assert_orphans_exit(procs, 15.0)
