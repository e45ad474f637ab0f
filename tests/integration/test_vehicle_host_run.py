"""``mavform run --vehicles-per-process``: all UAVs in one host process fly the same run.

paper-s1 (200 s, three UAVs and the traffic source) is flown once with one
``sim-vehicle`` per UAV and once with all three hosted in one process. The
batched fleet steps each vehicle with the same IEEE operations as a fleet of
one (sim_vehicle.dynamics.mrac: stacked matrix-vector products, no gemm), and the
host steps only once every vehicle's setpoints are in, so the time series
and every vehicle's tlog are byte-identical; the hosted run meets the same
invariants as tests/integration/test_run.py.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from mavform.outputs.files import read_timeseries
from mavform.running.options import RunOptions
from mavform.running.runner import RunError, run_scenario
from mavform.scenario.loader import load_scenario
from mavform.testing.tlog import is_lockstep_frame, radio_records, tlog_records

D_MIN_M = 50.0


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[int, tuple[Path, dict]]:
    scenario = load_scenario("paper-s1")
    out: dict[int, tuple[Path, dict]] = {}
    for k in (1, 0):
        run_dir = tmp_path_factory.mktemp(f"k{k}") / "run"
        metrics = run_scenario(
            scenario, run_dir, RunOptions(make_plots=False, vehicles_per_process=k)
        )
        out[k] = (run_dir, metrics)
    return out


def test_hosted_run_meets_the_invariants(runs: dict[int, tuple[Path, dict]]) -> None:
    out, m = runs[0]
    assert m["duration_s"] == pytest.approx(200.0)
    assert m["min_separation_m"]["uav_uav"] >= D_MIN_M
    assert m["min_separation_m"]["uav_obstacle"] >= D_MIN_M
    for f in m["followers"].values():  # measured: 0.055 m and 0.009 m (as test_run.py)
        assert math.hypot(f["final_e_f_m"], f["final_e_l_m"]) < 0.2
    assert any(a["against"].startswith("traffic-") for a in m["avoidance"]), m["avoidance"]
    assert m["vehicles_lost"] == []
    rows = read_timeseries(out / "timeseries.csv")
    late = [r for r in rows if r["time_s"] >= 10.0]
    assert late and all(r["mode"] == "OFFBOARD" and r["link_ok"] for r in late)


def test_hosted_run_gives_the_same_bytes_as_one_process_per_vehicle(
    runs: dict[int, tuple[Path, dict]],
) -> None:
    (one, _), (hosted, _) = runs[1], runs[0]
    a = (one / "timeseries.csv").read_bytes()
    assert len(a) > 100_000
    assert a == (hosted / "timeseries.csv").read_bytes()
    assert (one / "events.jsonl").read_bytes() == (hosted / "events.jsonl").read_bytes()
    # The same radio traffic; only the lockstep pair of every tick is gone from the tlogs
    # of the vehicles on the host channel (its own block steps the host: docs/lockstep.md).
    for sysid in (1, 2, 3):
        name = f"vehicle-{sysid}.tlog"
        radio = radio_records(one / name)
        assert len(radio) > 8000
        assert radio == radio_records(hosted / name), name
        pairs = [f for _t, f in tlog_records(one / name) if is_lockstep_frame(f)]
        assert len(pairs) >= 2 * 4000, len(pairs)
        assert not any(is_lockstep_frame(f) for _t, f in tlog_records(hosted / name)), name


def test_processes_json_maps_every_vehicle_to_the_host(runs: dict[int, tuple[Path, dict]]) -> None:
    for k, (out, _) in runs.items():
        procs = json.loads((out / "processes.json").read_text())["processes"]
        vehicles = {p["sysid"]: p for p in procs if p["sysid"] is not None}
        assert sorted(vehicles) == [1, 2, 3]
        assert len({p["port"] for p in vehicles.values()}) == 3
        pids = {p["pid"] for p in vehicles.values()}
        assert len(pids) == (1 if k == 0 else 3)
        assert any(p["name"] == "traffic" for p in procs)
        for pid in pids:  # every process was stopped
            assert not Path(f"/proc/{pid}").exists() or "State:\tZ" in Path(
                f"/proc/{pid}/status"
            ).read_text(errors="replace")


def test_respawn_lost_is_refused_with_hosted_vehicles(tmp_path: Path) -> None:
    with pytest.raises(RunError, match="--respawn-lost needs --vehicles-per-process 1"):
        run_scenario(
            load_scenario("paper-s1"),
            tmp_path / "r",
            RunOptions(respawn_lost=True, vehicles_per_process=0),
        )
    assert not (tmp_path / "r").exists()
    argv = ["run", "paper-s1", "--no-bus", "--out", str(tmp_path / "c")]
    cli = subprocess.run(
        [sys.executable, "-m", "mavform.cli", *argv, "--vehicles-per-process=2", "--respawn-lost"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert cli.returncode == 2
    assert cli.stderr.count("\n") == 1 and "--vehicles-per-process 1" in cli.stderr
