"""A hundred and one UAVs in one host, end to end: the run that crashed with a long file name.

``mavform scenario new`` writes a vee of 100 followers; ``mavform run`` flies
it for 3 simulated seconds in lockstep with every UAV in one ``sim-vehicle``
host (``--vehicles-per-process 0``; the host's log used to be named after all
101 sysids: ``OSError: File name too long``). Every UAV keeps its own UDP
endpoint (101 ports in processes.json), every vehicle has rows, metrics.json
has the timing split, layout and tick figures, the CSV rate option thins the
rows and ``--no-tlogs`` writes none; the fleet figures are drawn. The rows
formatted by a child (``--rows-process``) are the bytes the manager writes, and
``--tlogs`` writes the listed vehicles' tlogs only, the same bytes as a run with all.
"""

from __future__ import annotations

import csv
import itertools
import json
import resource
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path


def _new_vee(tmp_path: Path, followers: int, seconds: float) -> Path:
    """A vee of ``followers`` written by ``mavform scenario new`` (its own process)."""
    scenario = tmp_path / f"vee-{followers + 1}.toml"
    new = [sys.executable, "-m", "mavform.cli", "scenario", "new", "vee", "-n", str(followers)]
    made = subprocess.run(
        [*new, "--duration-s", str(seconds), "--out", str(scenario)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert made.returncode == 0, made.stderr
    return scenario


def test_101_uavs_in_one_host_fly_and_report(tmp_path: Path) -> None:
    scenario = _new_vee(tmp_path, 100, 3)
    out = tmp_path / "run"
    argv = [sys.executable, "-m", "mavform.cli", "run", str(scenario), "--no-bus", "--lockstep"]
    argv += ["--vehicles-per-process", "0", "--out", str(out), "--no-tlogs"]
    argv += ["--timeseries-rate-hz", "5"]
    run = subprocess.run(argv, capture_output=True, text=True, timeout=600, check=False)
    assert run.returncode == 0, run.stderr[-2000:]
    assert "101 UAVs in 1 host process(es)" in run.stderr
    assert "Traceback" not in run.stderr
    assert (out / "vehicles-1-101-n101.stderr.log").exists()
    assert not list(out.glob("*.tlog"))
    processes = json.loads((out / "processes.json").read_text(encoding="utf-8"))["processes"]
    ports = {p["sysid"]: p["port"] for p in processes if "sysid" in p}
    assert sorted(ports) == list(range(1, 102))
    assert len(set(ports.values())) == 101  # every UAV its own UDP endpoint
    with (out / "timeseries.csv").open(encoding="ascii") as f:
        rows = list(csv.DictReader(f))
    assert {int(r["sysid"]) for r in rows} == set(range(1, 102))
    times = sorted({float(r["time_s"]) for r in rows})
    gaps = {round(b - a, 3) for a, b in itertools.pairwise(times)}
    assert gaps == {0.2}, gaps  # 5 Hz rows from a 20 Hz loop (t = 0 has no telemetry yet)
    m = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    assert m["layout"] == {
        "vehicles_per_process": 0,
        "hosts": 1,
        "vehicles": 101,
        "chosen": False,
        "cores": m["layout"]["cores"],
    }
    assert set(m["timing_s"]) == {"setup", "flight", "stop", "metrics", "plots"}
    assert m["timing_s"]["plots"] is not None and m["flight_realtime_factor"] > 0.0
    assert m["ticks"]["what"] == "tick wall duration" and m["ticks"]["count"] == 61
    assert not m["vehicles_lost"]
    assert m["outputs"] == {"rows_process": True}  # from 100 UAVs the rows go to a child
    for name in ("trajectory.png", "distances.png", "speed_bank.png"):
        assert (out / name).stat().st_size > 10_000


def test_the_rows_of_a_child_are_the_managers_bytes(tmp_path: Path) -> None:
    # paper-s1 (3 UAVs: below the threshold) with its rows forced into a child, and not;
    # the first with the tlogs of two vehicles only (--tlogs), the second with every one.
    outs = {}
    for choice, tlogs in (("yes", ["--tlogs", "2-3"]), ("no", [])):
        out = tmp_path / choice
        argv = [sys.executable, "-m", "mavform.cli", "run", "paper-s1", "--no-bus", "--lockstep"]
        argv += ["--duration-s", "20", "--no-plots", "--rows-process", choice, "--out", str(out)]
        argv += tlogs
        run = subprocess.run(argv, capture_output=True, text=True, timeout=300, check=False)
        assert run.returncode == 0, run.stderr[-2000:]
        m = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
        assert m["outputs"] == {"rows_process": choice == "yes"}
        outs[choice] = out
    assert sorted(p.name for p in outs["yes"].glob("*.tlog")) == [
        "vehicle-2.tlog",
        "vehicle-3.tlog",
    ]
    assert len(list(outs["no"].glob("*.tlog"))) == 3
    for name in ("timeseries.csv", "events.jsonl", "vehicle-2.tlog", "vehicle-3.tlog"):
        assert (outs["yes"] / name).read_bytes() == (outs["no"] / name).read_bytes(), name
    assert (outs["yes"] / "timeseries.csv").read_bytes().count(b"\n") == 1 + 3 * 400


def _limit_open_files(soft: int, hard: int | None) -> Callable[[], None]:
    def limit() -> None:
        top = resource.getrlimit(resource.RLIMIT_NOFILE)[1] if hard is None else hard
        resource.setrlimit(resource.RLIMIT_NOFILE, (soft, top))

    return limit


def test_a_low_open_file_limit_is_raised_or_refused_in_one_line(tmp_path: Path) -> None:
    # 60 UAVs need about 186 descriptors in the manager (a socket and a tlog each, and
    # spares). Soft limit 80: the run raises it toward the hard limit and flies, every tlog
    # written; soft and hard 80: one line and exit code 2, before anything starts.
    scenario = _new_vee(tmp_path, 59, 1)
    argv = [sys.executable, "-m", "mavform.cli", "run", str(scenario), "--no-bus", "--lockstep"]
    argv += ["--no-plots"]

    def fly(out: Path, hard: int | None) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [*argv, "--out", str(out)],
            capture_output=True,
            text=True,
            timeout=300,
            check=False,
            preexec_fn=_limit_open_files(80, hard),
        )

    raised = tmp_path / "raised"
    run = fly(raised, None)
    assert run.returncode == 0, run.stderr[-2000:]
    assert len(list(raised.glob("vehicle-*.tlog"))) == 60
    refused = tmp_path / "refused"
    run = fly(refused, 80)
    assert run.returncode == 2
    assert run.stderr.endswith(
        "60 UAVs need about 186 open files (a socket and a tlog each), and the hard limit "
        "allows 80 (ulimit -Hn): raise it, or fly fewer UAVs or fewer tlogs (--tlogs, "
        "--no-tlogs)\n"
    ), run.stderr
    assert "Traceback" not in run.stderr and run.stderr.count("\n") == 1
    assert not refused.exists() or not any(refused.iterdir())
