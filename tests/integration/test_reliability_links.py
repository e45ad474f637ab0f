"""Integration: the paper scenarios over impaired links, and a total outage of one vehicle.

Real sim-vehicle processes, the traffic source and the manager over loopback
UDP, in lockstep (deterministic from the scenario's seed). Every link is
impaired in both directions by mavform.link.impairment, which passes only the
lockstep clock frames untouched.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

import pytest
from pymavlink import mavutil

from mavform.link.impairment import ImpairmentConfig, Outage, make_filter_factory
from mavform.outputs.files import read_timeseries
from mavform.running.options import RunOptions
from mavform.running.runner import run_scenario
from mavform.scenario.loader import load_scenario
from mavlayer.modes import FlightMode

D_MIN_M = 50.0
LOSSY = ImpairmentConfig(loss=0.2, delay_ms=100.0)
FINAL_ERROR_BOUND_M = 1.5
"""Bound on each follower's final |(e_f, e_l)| with 20 % loss + 100 ms: 3x the largest
measured (deterministic from the seed): paper-s1 0.12 m, paper-s2 0.48 m (follower 3,
its aileron stuck since 60 s)."""


OUTAGE_RECOVERY_BOUND_M = 4.0
"""Stated bound on vehicle 3's |(e_f, e_l)| 55 s after a 15 s outage."""


def _lossy_run(name: str, out: Path) -> dict:
    scenario = load_scenario(name)
    factory = make_filter_factory(LOSSY, seed=scenario.info.seed)
    return run_scenario(scenario, out, RunOptions(make_plots=False), filter_factory=factory)


@pytest.mark.parametrize("name", ["paper-s1", "paper-s2"])
def test_paper_scenarios_keep_formation_with_20pct_loss_and_100ms(
    name: str, tmp_path: Path
) -> None:
    m = _lossy_run(name, tmp_path / "run")
    assert m["duration_s"] == pytest.approx(load_scenario(name).info.duration_s)
    assert m["min_separation_m"]["uav_uav"] >= D_MIN_M
    if m["min_separation_m"].get("uav_obstacle") is not None:
        assert m["min_separation_m"]["uav_obstacle"] >= D_MIN_M
    for sysid, f in m["followers"].items():
        final = math.hypot(f["final_e_f_m"], f["final_e_l_m"])
        assert final < FINAL_ERROR_BOUND_M, (sysid, f)
    # 3 heartbeats lost in a row (p = 0.2^3 a second) may declare a link lost for a
    # moment; every such vehicle must be back (link up, OFFBOARD) at the end.
    rows = read_timeseries(tmp_path / "run" / "timeseries.csv")
    end = max(float(r["time_s"]) for r in rows)
    final = {int(r["sysid"]): r for r in rows if float(r["time_s"]) == end}
    assert sorted(final) == list(load_scenario(name).sysids)
    assert all(r["link_ok"] == 1 and r["mode"] == "OFFBOARD" for r in final.values())


def _modes_from_tlog(path: Path, sysid: int) -> list[tuple[float, str]]:
    """(tlog time, PX4 mode name) of every HEARTBEAT the vehicle sent, in order."""
    log = mavutil.mavlink_connection(str(path))
    out: list[tuple[float, str]] = []
    t0 = None
    try:
        for _ in range(200_000):
            msg = log.recv_match(type="HEARTBEAT")
            if msg is None:
                break
            if msg.get_srcSystem() != sysid or msg.get_srcComponent() != 1:
                continue
            t0 = msg._timestamp if t0 is None else t0
            mode = FlightMode.from_custom_mode(int(msg.custom_mode))
            out.append((msg._timestamp - t0, mode.name if mode else "?"))
    finally:
        log.close()
    return out


def test_total_outage_of_one_vehicle_loiter_lost_rejoin(tmp_path: Path) -> None:
    """Vehicle 3 dark for 20..35 s: LOITER, lost within 3 s, avoided, back in its slot."""
    scenario = load_scenario("paper-s1")
    start_s, end_s = 20.0, 35.0
    factory = make_filter_factory(
        ImpairmentConfig(), seed=scenario.info.seed, outages=[Outage(3, start_s, end_s)]
    )
    out = tmp_path / "run"
    m = run_scenario(
        scenario, out, RunOptions(duration_s=90.0, make_plots=False), filter_factory=factory
    )
    assert m["vehicles_lost"] == [3]
    events = _events(out)
    lost = [e for e in events if e["event"] == "link_lost"]
    regained = [e for e in events if e["event"] == "link_regained"]
    assert [e["sysid"] for e in lost] == [3]
    # lost within 3 s of simulation time without HEARTBEAT (heartbeats are 1 Hz)
    assert start_s < lost[0]["time_s"] <= start_s + 3.0 + 0.1
    assert regained and regained[0]["sysid"] == 3 and regained[0]["time_s"] >= end_s

    # the vehicle's own HEARTBEATs (tlog): OFFBOARD -> LOITER (before the link returns)
    # -> OFFBOARD again. The tlog holds only what reached the manager, so the first
    # heartbeat after the outage already reports the failsafe mode.
    modes = _modes_from_tlog(out / "vehicle-3.tlog", 3)
    names = [n for _, n in modes]
    first_loiter = names.index("LOITER")
    assert "OFFBOARD" in names[:first_loiter]
    assert "OFFBOARD" in names[first_loiter:]
    stamp_loiter = modes[first_loiter][0]
    assert stamp_loiter >= end_s - 0.5  # first heard after the link returned

    rows = read_timeseries(out / "timeseries.csv")
    by_t: dict[float, dict[int, dict]] = {}
    for r in rows:
        by_t.setdefault(float(r["time_s"]), {})[int(r["sysid"])] = r
    # the others keep >= d_min from the loiter circle vehicle 3 really flew: a
    # right-hand circle of NAV_LOITER_RAD (100 m) entered COM_OF_LOSS_T (1 s) after the
    # last setpoint, from where it was then (+ 25 m for the roll-in transient), and
    # from where the manager dead-reckoned it (the CSV keeps its last state).
    last = max(t for t in by_t if t <= start_s and 3 in by_t[t])
    s3 = by_t[last][3]
    psi, v = float(s3["heading_rad"]), float(s3["speed_mps"])
    fs_n = s3["north_m"] + v * 1.0 * math.cos(psi)
    fs_e = s3["east_m"] + v * 1.0 * math.sin(psi)
    centre = (fs_n - 100.0 * math.sin(psi), fs_e + 100.0 * math.cos(psi))
    closest = math.inf
    for t, vs in by_t.items():
        if start_s <= t <= end_s:
            for sid in (1, 2):
                if sid in vs:
                    d = math.hypot(vs[sid]["north_m"] - centre[0], vs[sid]["east_m"] - centre[1])
                    closest = min(closest, d - 100.0 - 25.0)
    assert closest >= D_MIN_M, closest
    assert m["min_separation_m"]["uav_uav"] >= D_MIN_M
    # back in OFFBOARD and in its slot after the outage
    end = max(by_t)
    assert by_t[end][3]["mode"] == "OFFBOARD" and by_t[end][3]["link_ok"] == 1
    f3 = m["followers"]["3"]
    # PI law (eq 8): the lateral error decays with a ~35 s time constant after the
    # rejoin (46 m at 40 s, 3.2 m at 90 s measured); stated bound 55 s after: 4 m.
    assert math.hypot(f3["final_e_f_m"], f3["final_e_l_m"]) < OUTAGE_RECOVERY_BOUND_M
    # and it really left the slot while dark (the test can fail)
    dark = [abs(by_t[t][3]["e_l_m"] or 0.0) for t in by_t if end_s - 1 < t < end_s + 1]
    assert max(dark) > 10.0


def _events(out: Path) -> list[dict]:
    import json

    return [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]


def test_tlog_record_framing_is_whole(tmp_path: Path) -> None:
    """Sanity of the outage run's inputs: a lossy short run leaves whole tlog records."""
    scenario = load_scenario("paper-s1")
    factory = make_filter_factory(LOSSY, seed=1)
    out = tmp_path / "run"
    run_scenario(
        scenario, out, RunOptions(duration_s=5.0, make_plots=False), filter_factory=factory
    )
    data = (out / "vehicle-2.tlog").read_bytes()
    pos = 0
    records = 0
    while pos < len(data):
        (_stamp,) = struct.unpack_from(">Q", data, pos)
        pos += 8
        length = 12 + data[pos + 1] + (13 if data[pos + 2] & 1 else 0)
        assert data[pos] == 0xFD
        pos += length
        records += 1
    assert pos == len(data) and records > 100
