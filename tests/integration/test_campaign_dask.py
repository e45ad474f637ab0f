"""Campaigns on the real engine: an embedded LocalCluster, a separately started scheduler
and worker, a worker killed with ``kill -9``, ``--resume``, and end-to-end runs side by side.

One small in-process campaign (paper-s2 cut to 40 s, 12 runs: the stuck
angle x MRAC on/off x a rate the in-process runner refuses x 2 Monte-Carlo
fault times) is the reference: flown run by run without Dask, its table is
what every cluster must write, byte for byte. The refused rate makes half
the runs crash on purpose (``InProcessError``): they are rows with their
error and the campaign goes on.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path

import pytest
from dask_support import DaskProcesses, wait_for
from process_support import alive, children, kill_alive

from mavform.campaign.engine import RunTask, execute_run, open_client, run_campaign
from mavform.campaign.grid import expand
from mavform.campaign.loader import parse_campaign
from mavform.campaign.spec import CampaignSpec
from mavform.campaign.table import render_table, table_columns, table_row
from mavform.scenario.loader import scenario_from_dict

CAMPAIGN = """
[campaign]
name = "fault-sweep"
scenario = "paper-s2"
seed = 3

[set]
"scenario.duration_s" = 40.0
# The default (protected) law: the 25 deg samples (faults at 5.86 s and 7.37 s) recover
# under it since a faulty follower flies its trim speed for 2 s (measured: 3.1 m and
# 2.7 m; before that the 7.37 s one departed, docs/outer-loop.md).

[[axis]]
key = "fault[0].stuck_deg"
values = [10.0, 25.0, 35.0]

[[axis]]
key = "run.no_ftc"
values = [false, true]

[[axis]]
key = "outer_loop.rate_hz"
values = [20.0, 30.0]

[[random]]
key = "fault[0].at_s"
uniform = [5.0, 15.0]
samples = 2

[criteria]
min_separation_m = 50.0
final_error_m = 2.0
fault_recovered = true
"""

RUNS = 24


def spec_of(text: str = CAMPAIGN) -> CampaignSpec:
    return parse_campaign(textwrap.dedent(text))


def serial_table(spec: CampaignSpec) -> str:
    """The table of the campaign flown run by run in this process, without Dask."""
    runs = expand(spec)
    rows = []
    for r in runs:
        task = RunTask(r.index, r.key, spec.mode, r.scenario_text, r.settings, spec.timeout_s)
        rows.append(table_row(spec, r, execute_run(task)))
    return render_table(table_columns(spec, scenario_from_dict(spec.scenario_data)), rows)


@pytest.fixture(scope="module")
def reference() -> str:
    return serial_table(spec_of())


@pytest.fixture(scope="module")
def embedded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The campaign on an embedded LocalCluster of two workers."""
    out = tmp_path_factory.mktemp("embedded") / "out"
    spec = spec_of()
    run_campaign(spec, expand(spec), out, lambda: open_client(None, 2))
    return out


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaskProcesses]:
    """``dask scheduler`` and one ``dask worker --nthreads 1``, separate processes."""
    procs = DaskProcesses(tmp_path_factory.mktemp("dask"))
    try:
        procs.add_worker("w1")
        yield procs
    finally:
        procs.stop()


def test_embedded_cluster_writes_the_table_of_the_runs_flown_alone(
    embedded: Path, reference: str
) -> None:
    table = (embedded / "runs.csv").read_text()
    assert table == reference
    lines = table.splitlines()
    assert len(lines) == RUNS + 1
    header = lines[0].split(",")
    rows = [dict(zip(header, line.split(","), strict=True)) for line in lines[1:]]
    crashed = [r for r in rows if r["outer_loop.rate_hz"] == "30.0"]
    assert len(crashed) == RUNS // 2
    assert all(r["error"].startswith("InProcessError: outer_loop.rate_hz") for r in crashed)
    flown = [r for r in rows if r["outer_loop.rate_hz"] == "20.0"]
    assert all(r["error"] == "" and r["duration_s"] == "40.0" for r in flown)
    # The MRAC holds the slot up to 25 deg stuck, not at 35 (docs/inner-loop.md); the
    # fixed-gain baseline never does (the paper's point).
    for r in flown:
        held = r["run.no_ftc"] == "false" and float(r["fault[0].stuck_deg"]) <= 25.0
        assert r["pass"] == ("true" if held else "false"), r
    for name in ("summary.json", "figures/heatmap.png", "figures/min_separation.png"):
        assert (embedded / name).stat().st_size > 0
    assert len(list((embedded / "results").glob("*.json"))) == RUNS
    assert (embedded / "scenarios" / "run-00023.toml").is_file()


def test_separate_scheduler_and_worker_give_the_identical_table(
    cluster: DaskProcesses, reference: str, tmp_path: Path
) -> None:
    campaign = tmp_path / "campaign.toml"
    campaign.write_text(textwrap.dedent(CAMPAIGN))
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "mavform", "campaign", str(campaign), "--out", str(out)]
    argv += ["--scheduler", cluster.address, "--no-progress"]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=240, check=False)
    assert done.returncode == 0, done.stderr
    assert (out / "runs.csv").read_text() == reference
    assert done.stdout.startswith(f"fault-sweep: {RUNS} runs, ")
    again = subprocess.run([*argv, "--resume"], capture_output=True, text=True, timeout=240)
    assert again.returncode == 0, again.stderr
    assert f"{RUNS // 2} already done" in again.stdout  # the crashed half is flown again
    assert (out / "runs.csv").read_text() == reference


def test_resume_flies_only_what_is_missing(
    embedded: Path, cluster: DaskProcesses, reference: str, tmp_path: Path
) -> None:
    out = tmp_path / "out"
    shutil.copytree(embedded, out)
    spec = spec_of()
    runs = expand(spec)
    good = [r for r in runs if dict(r.values)["outer_loop.rate_hz"] == 20.0]
    for r in good[:3]:
        (out / "results" / f"{r.key}.json").unlink()
    outcome = run_campaign(spec, runs, out, lambda: open_client(cluster.address), resume=True)
    assert (outcome.ran, outcome.skipped) == (3 + RUNS // 2, RUNS // 2 - 3)
    assert (out / "runs.csv").read_text() == reference
    # Nothing left to fly: no cluster is even asked for.
    spec_ok = spec_of(CAMPAIGN.replace("values = [20.0, 30.0]", "values = [20.0]"))
    runs_ok = expand(spec_ok)

    @contextlib.contextmanager
    def no_cluster() -> Iterator[object]:
        raise AssertionError("a cluster was asked for with nothing to fly")
        yield None

    ok_out = tmp_path / "ok"
    run_campaign(spec_ok, runs_ok, ok_out, lambda: open_client(cluster.address))
    outcome = run_campaign(spec_ok, runs_ok, ok_out, no_cluster, resume=True)
    assert (outcome.ran, outcome.skipped) == (0, RUNS // 2)


def test_non_empty_out_needs_resume_or_force(embedded: Path, tmp_path: Path) -> None:
    campaign = tmp_path / "campaign.toml"
    campaign.write_text(textwrap.dedent(CAMPAIGN))
    argv = [sys.executable, "-m", "mavform", "campaign", str(campaign), "--out", str(embedded)]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        f"mavform: error: output directory {embedded} is not empty "
        "(--resume continues that campaign, --force starts it over)"
    ]
    bad = tmp_path / "bad.toml"
    bad.write_text(textwrap.dedent(CAMPAIGN).replace("[10.0, 25.0, 35.0]", "[10.0, 46.0]"))
    done = subprocess.run([*argv[:4], str(bad)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "mavform: error: axis[0].values[1]: fault[0].stuck_deg: must be at most 45.0, got 46.0"
    ]


def test_a_worker_killed_mid_campaign_loses_no_run(reference: str, tmp_path: Path) -> None:
    from distributed import Client

    procs = DaskProcesses(tmp_path)
    try:
        procs.add_worker("a", nanny=False)
        procs.add_worker("b", nanny=False)
        with Client(procs.address, timeout="30s") as watcher:
            watcher.wait_for_workers(2, timeout=60)
            names = {
                addr: info["name"] for addr, info in watcher.scheduler_info()["workers"].items()
            }
            campaign = tmp_path / "campaign.toml"
            campaign.write_text(textwrap.dedent(CAMPAIGN))
            out = tmp_path / "out"
            argv = [sys.executable, "-m", "mavform", "campaign", str(campaign), "--out", str(out)]
            argv += ["--scheduler", procs.address, "--no-progress"]
            runner = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
            try:
                long_runs = {
                    r.index
                    for r in expand(spec_of())
                    if dict(r.values)["outer_loop.rate_hz"] == 20.0
                }
                victim: list[tuple[str, int]] = []

                def busy() -> bool:
                    # After the first result, a worker in the middle of a run that flies
                    # (the 30 Hz ones crash at once); or the campaign ended (asserted below).
                    if runner.poll() is not None:
                        return True
                    if not any((out / "results").glob("*.json")):
                        return False
                    for addr, keys in watcher.processing().items():
                        for key in keys:
                            index = int(str(key).split("-")[-2])
                            if index in long_runs:
                                victim.append((names[addr], index))
                                return True
                    return False

                wait_for(busy, 120.0, "a worker busy with a run after the first result")
                assert victim, "the campaign ended before a worker could be killed"
                name, index = victim[0]
                procs.kill_worker(name)
                stdout, stderr = runner.communicate(timeout=240)
            finally:
                if runner.poll() is None:
                    runner.kill()
                    runner.communicate(timeout=10)
            assert runner.returncode == 0, stderr.decode()
            assert len(watcher.scheduler_info()["workers"]) == 1
        assert (out / "runs.csv").read_text() == reference
        assert b"24 runs" in stdout
        row = next(line for line in reference.splitlines() if line.startswith(f"{index},"))
        assert row.endswith(",")  # the run the killed worker had is there, without an error
    finally:
        procs.stop()


E2E = """
[campaign]
name = "side-by-side"
scenario = "paper-s1"
mode = "e2e"
bus_connect = ["{router}"]

[set]
"scenario.duration_s" = 8.0

[[axis]]
key = "obstacle[0].velocity.east_mps"
values = [-5.0, 5.0]

[criteria]
min_separation_m = 50.0
"""


def test_end_to_end_runs_side_by_side_do_not_collide_and_can_be_watched(tmp_path: Path) -> None:
    import contextlib
    import json
    import queue

    from bus_support import unix_endpoint

    from mavform.running.options import RunOptions
    from mavform.running.runner import run_scenario
    from mavform.scenario.loader import parse_scenario
    from mavform.supervision.bus import connecting, open_session

    # The router listens on a Unix socket in a fresh directory: no port picked free and
    # handed on (a port the router printed would do as well, but it prints none).
    socket_dir = contextlib.ExitStack()
    router_ep = socket_dir.enter_context(unix_endpoint())
    router = subprocess.Popen(
        [sys.executable, "-m", "mavform", "router", "--listen", router_ep],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )
    seen: queue.Queue[str] = queue.Queue()
    session = None
    try:
        session = open_session(connecting([router_ep], connect_wait_s=30.0))
        sub = session.declare_subscriber(
            "mavform/*/formation", lambda s: seen.put(str(s.key_expr).split("/")[1])
        )
        spec = spec_of(E2E.replace("{router}", router_ep))
        runs = expand(spec)
        out = tmp_path / "out"
        run_campaign(spec, runs, out, lambda: open_client(None, 2))
        sub.undeclare()
        fleets = set()
        while not seen.empty():
            fleets.add(seen.get())
        assert fleets == {"side-by-side-0", "side-by-side-1"}
        header, *lines = (out / "runs.csv").read_text().splitlines()
        cols = header.split(",")
        rows = [dict(zip(cols, line.split(","), strict=True)) for line in lines]
        assert [r["error"] for r in rows] == ["", ""]
        # Lockstep runs are deterministic: each equals the same run flown alone.
        alone = run_scenario(
            parse_scenario(runs[1].scenario_text),
            tmp_path / "alone",
            RunOptions(make_plots=False),
        )
        result = json.loads((out / "results" / f"{runs[1].key}.json").read_text())
        assert result["metrics"]["min_separation_m"] == alone["min_separation_m"]
        assert result["metrics"]["followers"] == alone["followers"]
    finally:
        if session is not None:
            session.close()
        router.terminate()
        try:
            router.wait(timeout=10)
        except subprocess.TimeoutExpired:
            router.kill()
            router.wait(timeout=10)
        socket_dir.close()


LOSSY = """
[campaign]
name = "link-sweep"
scenario = "paper-s1"
mode = "e2e"
seed = 5

[set]
"scenario.duration_s" = 10.0

[run]
link_delay_ms = 100.0
link_jitter_ms = 20.0

[[axis]]
key = "run.link_loss"
values = [0.1, 0.3]

[criteria]
min_separation_m = 50.0
"""


def test_impaired_end_to_end_campaign_gives_the_same_table_with_one_and_two_workers(
    tmp_path: Path,
) -> None:
    """A ``run.link_loss`` axis over real processes: byte-identical runs.csv on 1 and 2 workers.

    Impaired lockstep runs are reproducible (keyed impairment draws, one
    datagram per tick each way: docs/reliability.md), so the table does not
    depend on how many runs fly side by side or in which order they finish.
    """
    spec = spec_of(LOSSY)
    runs = expand(spec)
    assert len(runs) == 2  # two e2e runs per table: the suite stays short
    tables = []
    for workers in (1, 2):
        out = tmp_path / f"out-{workers}"
        run_campaign(spec, runs, out, lambda workers=workers: open_client(None, workers))
        tables.append((out / "runs.csv").read_text())
    assert tables[0] == tables[1]
    header, *lines = tables[0].splitlines()
    cols = header.split(",")
    rows = [dict(zip(cols, line.split(","), strict=True)) for line in lines]
    assert [r["error"] for r in rows] == [""] * 2
    assert sorted({r["run.link_loss"] for r in rows}) == ["0.1", "0.3"]
    # two different links give two different flights (the impairment is on)
    assert len({r["followers.2.final_e_l_m"] for r in rows}) == 2


def test_sigterm_cancels_the_runs_keeps_the_results_and_resume_finishes(
    reference: str, tmp_path: Path
) -> None:
    # As a supervisor or a CI timeout stops it, with SIGINT ignored (a background job):
    # the embedded cluster's workers stopped, the results so far kept for --resume.
    campaign = tmp_path / "campaign.toml"
    campaign.write_text(textwrap.dedent(CAMPAIGN))
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "mavform", "campaign", str(campaign), "--out", str(out)]
    argv += ["--workers", "2", "--no-progress"]
    inherited = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        runner = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    finally:
        signal.signal(signal.SIGINT, inherited)
    kids: set[int] = set()
    try:

        def started() -> bool:
            kids.update(children(runner.pid))
            return runner.poll() is not None or any((out / "results").glob("*.json"))

        wait_for(started, 120.0, "a first result")
        assert runner.poll() is None, "the campaign ended before the signal"
        runner.send_signal(signal.SIGTERM)
        _, err = runner.communicate(timeout=60)
        assert runner.returncode == 143, err
        assert err.strip().splitlines()[-1] == (
            "mavform: terminated; runs cancelled, results so far kept (--resume)"
        )
        assert "Traceback" not in err
        wait_for(lambda: not any(alive(k) for k in kids), 15.0, "the workers stopped")
    finally:
        if runner.poll() is None:
            runner.kill()
            runner.communicate(timeout=10)
        kill_alive(kids)
    results = sorted((out / "results").glob("*.json"))
    kept = len(results)
    assert kept < RUNS, "the signal did not cut the campaign short"
    for path in results:  # what was written before the signal is whole
        assert isinstance(json.loads(path.read_text()), dict), path
    again = subprocess.run([*argv, "--resume"], capture_output=True, text=True, timeout=240)
    assert again.returncode == 0, again.stderr
    # what was kept is not flown again (the crashed runs' rows are: they are retried)
    done = int(again.stdout.split(" already done")[0].rsplit(" ", 1)[1])
    assert done <= kept
    assert (out / "runs.csv").read_text() == reference
