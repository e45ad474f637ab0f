"""Running a campaign on Dask: one task per run, results on disk as they come, then the table.

:func:`open_client` gives a ``distributed.Client``: with no scheduler
address, of an embedded ``LocalCluster`` (one worker process per core or
``workers``, one thread each, loopback only, no dashboard); with
``tcp://HOST:PORT``, of an existing cluster (``dask scheduler`` and ``dask
worker`` processes, every worker with the same mavform installed).

:func:`run_campaign` submits :func:`execute_run` once per run not done yet
and writes each result to ``<out>/results/<key>.json`` the moment it comes
back, whatever the order; ``--resume`` then skips every run whose key
already has a result without an error (a run that failed is flown again).
A run that raises or passes its ``timeout_s`` is a result with an ``error``
line, never an exception, and a worker that dies mid-run (``kill -9``) loses
nothing: the scheduler gives its task to another worker, and only a task
that killed ``distributed.scheduler.allowed-failures`` workers becomes an
error row (``KilledWorker``). When every run is in, runs.csv, summary.json
and the figures are written from the results in index order, so they do
not depend on the workers or the finishing order.

End-to-end runs (``mode = "e2e"``) on one machine never collide: each
starts its own ``sim-vehicle`` and traffic processes on ports bound at 0 in
a temporary directory of its worker, and publishes on the bus only when the
campaign names a router (``bus_connect``), as fleet ``<campaign>-<index>``
(``mavform watch --connect ENDPOINT`` shows every run, docs/campaigns.md).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
import socket
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mavform import __version__
from mavform.campaign.figures import write_figures
from mavform.campaign.loader import CampaignError
from mavform.campaign.spec import CampaignSpec, Mode, RunSettings, RunSpec
from mavform.campaign.summary import build_summary
from mavform.campaign.table import table_columns, table_row, write_table
from mavform.running.options import RunOptions
from mavform.scenario.loader import Scenario, parse_scenario, scenario_from_dict
from mavlayer.clock import SYSTEM_CLOCK, MonotonicClock

log = logging.getLogger(__name__)

E2E_ORPHAN_TIMEOUT_S = 10.0
"""End-to-end runs: a run's vehicles exit this long (wall) after their worker died, s."""
WORKER_WAIT_S = 60.0
"""An existing cluster must have a worker within this long, s."""


@dataclass(frozen=True)
class RunTask:
    """What a worker needs to fly one run (pickled to it)."""

    index: int
    """The run's row."""
    key: str
    """The run's key (:func:`mavform.campaign.grid.run_key`)."""
    mode: Mode
    """In-process or end to end."""
    scenario_text: str
    """The run's scenario (TOML)."""
    settings: RunSettings
    """Its ``mavform run`` options."""
    timeout_s: float
    """Wall time before the run is stopped and reported as a timeout, s."""
    fleet: str = ""
    """Bus fleet name (end to end, with ``bus_connect``)."""
    bus_connect: tuple[str, ...] = ()
    """Zenoh endpoints to publish to (none: no bus)."""


def _one_line(text: str) -> str:
    return " ".join(text.split())[:500]


def e2e_options(task: RunTask) -> RunOptions:
    """The :class:`RunOptions` of an end-to-end run of a campaign: lockstep, and only what
    its metrics need. Its directory is deleted once metrics.json is read, so no figures and
    no tlogs are written (the tlogs were 0.2 MiB per vehicle and simulated minute, and
    about 3 % of a paper-s1 process: 5 pairs, 12-17)."""
    return RunOptions(
        lockstep=True,
        force=True,
        make_plots=False,
        tlogs=False,
        orphan_timeout_s=E2E_ORPHAN_TIMEOUT_S,
        **task.settings.run_options(),  # type: ignore[arg-type]
    )


def _e2e(task: RunTask, scenario: Scenario, should_stop: Callable[[], bool]) -> dict[str, Any]:
    """One end-to-end run in a temporary directory of this worker (deleted after)."""
    from mavform.link.impairment import ImpairmentConfig, make_filter_factory
    from mavform.running.runner import run_scenario

    link = task.settings.link_impairment()
    filter_factory = None
    if any(v != 0.0 for v in link.values()):
        filter_factory = make_filter_factory(ImpairmentConfig(**link), seed=scenario.info.seed)
    bus = None
    if task.bus_connect:
        from mavform.supervision.bus import BusConfig, BusError, FleetBus

        try:
            bus = FleetBus(task.fleet, BusConfig(listen=(), connect=task.bus_connect))
        except BusError as exc:
            log.warning("run %d: no bus (%s)", task.index, exc)
    options = e2e_options(task)
    tmp = Path(tempfile.mkdtemp(prefix=f"mavform-run-{task.index}-"))
    try:
        return run_scenario(
            scenario,
            tmp / "run",
            options,
            bus=bus,
            filter_factory=filter_factory,
            should_stop=should_stop,
        )
    finally:
        if bus is not None:
            bus.close()
        shutil.rmtree(tmp, ignore_errors=True)


def execute_run(task: RunTask, clock: MonotonicClock = SYSTEM_CLOCK) -> dict[str, Any]:
    """Fly one run (a Dask task); its failures are returned as an ``error``, never raised."""
    start = clock.monotonic_s()
    result: dict[str, Any] = {
        "index": task.index,
        "key": task.key,
        "metrics": None,
        "error": "",
        "wall_s": None,
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "version": __version__,
    }
    timed_out = False

    def should_stop() -> bool:
        nonlocal timed_out
        if clock.monotonic_s() - start > task.timeout_s:
            timed_out = True
        return timed_out

    try:
        scenario = parse_scenario(task.scenario_text, f"run {task.index}")
        if task.mode == "inprocess":
            from mavform.running.inprocess import run_inprocess

            options = task.settings.run_options()
            metrics = run_inprocess(
                scenario,
                avoidance=bool(options["avoidance"]),
                mrac=bool(options["ftc"]),
                pipeline=bool(options["pipeline"]),
                should_stop=should_stop,
                clock=clock,
            ).metrics
        else:
            metrics = _e2e(task, scenario, should_stop)
        if timed_out:
            result["error"] = f"timeout: stopped after {task.timeout_s:g} s of wall time"
        else:
            result["metrics"] = metrics
    except Exception as exc:  # a run that fails is a row with its error; the campaign goes on
        result["error"] = _one_line(f"{type(exc).__name__}: {exc}")
    result["wall_s"] = clock.monotonic_s() - start
    return result


@contextlib.contextmanager
def open_client(scheduler: str | None = None, workers: int | None = None) -> Iterator[Any]:
    """A ``distributed.Client``: an embedded LocalCluster, or the cluster at ``scheduler``."""
    import distributed

    if scheduler is None:
        n = workers if workers is not None else (os.cpu_count() or 1)
        if n < 1:
            raise CampaignError("--workers must be at least 1")
        try:
            cluster = distributed.LocalCluster(
                n_workers=n,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                # No dashboard; the scheduler's HTTP routes (health, metrics) on a
                # free loopback port instead of 8787, so campaigns side by side coexist.
                scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"},
                silence_logs=logging.ERROR,
            )
        except Exception as exc:  # distributed raises plain exceptions on start-up failures
            raise CampaignError(f"cannot start a local Dask cluster: {exc}") from exc
        try:
            with distributed.Client(cluster) as client:
                yield client
        finally:
            cluster.close()
        return
    try:
        client = distributed.Client(scheduler, timeout="20s")
    except (OSError, TimeoutError) as exc:
        raise CampaignError(f"--scheduler {scheduler}: cannot connect: {exc}") from exc
    try:
        try:
            client.wait_for_workers(1, timeout=WORKER_WAIT_S)
        except TimeoutError as exc:
            raise CampaignError(
                f"--scheduler {scheduler}: no worker joined within {WORKER_WAIT_S:g} s"
            ) from exc
        yield client
    finally:
        client.close()


@dataclass(frozen=True)
class CampaignProgress:
    """How far a campaign is (handed to the progress callback after every result)."""

    done: int
    """Runs with a result (skipped ones included)."""
    failed: int
    """Runs that did not pass (an error or a criterion)."""
    errors: int
    """Runs that failed to run (crash, timeout, killed worker)."""
    skipped: int
    """Runs already done before (``--resume``)."""
    total: int
    """Runs in the campaign."""


@dataclass
class CampaignOutcome:
    """What a finished campaign wrote."""

    out_dir: Path
    table: Path
    summary: dict[str, Any]
    figures: list[Path] = field(default_factory=list)
    ran: int = 0
    """Runs flown by this invocation."""
    skipped: int = 0
    """Runs whose results were already in ``out_dir``."""


_OUTPUTS = ("results", "scenarios", "figures", "runs.csv", "summary.json")


def prepare_out_dir(out_dir: Path, *, resume: bool, force: bool) -> None:
    """Create ``out_dir``; a non-empty one needs ``resume`` (continue) or ``force`` (start over)."""
    if out_dir.exists() and not out_dir.is_dir():
        raise CampaignError(f"output path {out_dir} exists and is not a directory")
    if out_dir.is_dir() and any(out_dir.iterdir()):
        if force:
            for name in _OUTPUTS:
                target = out_dir / name
                if target.is_dir():
                    shutil.rmtree(target)
                elif target.exists():
                    target.unlink()
        elif not resume:
            raise CampaignError(
                f"output directory {out_dir} is not empty "
                "(--resume continues that campaign, --force starts it over)"
            )
    try:
        (out_dir / "results").mkdir(parents=True, exist_ok=True)
        (out_dir / "scenarios").mkdir(exist_ok=True)
    except OSError as exc:
        raise CampaignError(f"cannot create {out_dir}: {exc}") from exc


def _write_json(path: Path, data: Mapping[str, Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, allow_nan=False, default=str) + "\n", "utf-8")
    tmp.replace(path)


def _finite_json(value: Any) -> Any:
    if isinstance(value, float) and not (value == value and abs(value) != float("inf")):
        return None
    if isinstance(value, dict):
        return {k: _finite_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite_json(v) for v in value]
    return value


def load_result(out_dir: Path, run: RunSpec) -> dict[str, Any] | None:
    """The stored result of ``run`` (by its key), or None when absent or unreadable."""
    path = out_dir / "results" / f"{run.key}.json"
    try:
        data = json.loads(path.read_text("utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("key") != run.key:
        return None
    return data


def _error_result(task: RunTask, message: str) -> dict[str, Any]:
    return {
        "index": task.index,
        "key": task.key,
        "metrics": None,
        "error": _one_line(message),
        "wall_s": None,
        "host": None,
        "pid": None,
        "version": None,
    }


class _Results:
    """The results so far: stored on disk as they come, their rows, the counts."""

    def __init__(
        self,
        spec: CampaignSpec,
        runs: Sequence[RunSpec],
        out_dir: Path,
        on_progress: Callable[[CampaignProgress], None] | None,
    ) -> None:
        self.spec = spec
        self.by_index = {r.index: r for r in runs}
        self.out_dir = out_dir
        self.on_progress = on_progress
        self.rows: dict[int, dict[str, Any]] = {}
        self.failed = 0
        self.errors = 0
        self.skipped = 0

    def add(self, index: int, result: Mapping[str, Any], *, store: bool = True) -> None:
        """Take one run's result (``store``: write it to results/ first)."""
        if store:
            _write_json(self.out_dir / "results" / f"{result['key']}.json", result)
        row = table_row(self.spec, self.by_index[index], result)
        self.rows[index] = row
        self.failed += 0 if row["pass"] else 1
        self.errors += 1 if row["error"] else 0

    def report(self) -> None:
        """Hand the progress to the callback."""
        if self.on_progress is not None:
            self.on_progress(
                CampaignProgress(
                    done=len(self.rows),
                    failed=self.failed,
                    errors=self.errors,
                    skipped=self.skipped,
                    total=len(self.by_index),
                )
            )


def _task(spec: CampaignSpec, run: RunSpec) -> RunTask:
    return RunTask(
        index=run.index,
        key=run.key,
        mode=spec.mode,
        scenario_text=run.scenario_text,
        settings=run.settings,
        timeout_s=spec.timeout_s,
        fleet=f"{_fleet(spec.name)}-{run.index}",
        bus_connect=spec.bus_connect,
    )


def run_campaign(
    spec: CampaignSpec,
    runs: Sequence[RunSpec],
    out_dir: Path,
    connect: Callable[[], contextlib.AbstractContextManager[Any]],
    *,
    resume: bool = False,
    force: bool = False,
    on_progress: Callable[[CampaignProgress], None] | None = None,
) -> CampaignOutcome:
    """Fly every run not done yet; write the table, summary and figures.

    ``connect()`` gives a context manager of the ``distributed.Client`` to use
    (:func:`open_client`, or ``contextlib.nullcontext(client)``); it is only
    entered when some run is left to fly.
    """
    prepare_out_dir(out_dir, resume=resume, force=force)
    for run in runs:
        (out_dir / "scenarios" / f"run-{run.index:05d}.toml").write_text(
            run.scenario_text, encoding="utf-8"
        )
    results = _Results(spec, runs, out_dir, on_progress)
    todo: list[RunSpec] = []
    for run in runs:
        old = load_result(out_dir, run) if resume else None
        if old is not None and not old.get("error"):
            results.add(run.index, old, store=False)
        else:
            todo.append(run)
    results.skipped = len(results.rows)
    results.report()
    tasks = {
        f"mavform-run-{_fleet(spec.name)}-{r.index:05d}-{r.key[:12]}": _task(spec, r) for r in todo
    }
    if tasks:
        with connect() as client:
            _fly(client, tasks, results)
    scenario = scenario_from_dict(spec.scenario_data)
    table = out_dir / "runs.csv"
    ordered = [results.rows[i] for i in sorted(results.rows)]
    write_table(table, table_columns(spec, scenario), ordered)
    summary = build_summary(spec, ordered)
    _write_json(out_dir / "summary.json", _finite_json(summary))
    figures = write_figures(spec, ordered, out_dir / "figures")
    return CampaignOutcome(
        out_dir, table, summary, figures, ran=len(tasks), skipped=results.skipped
    )


def _fly(client: Any, tasks: Mapping[str, RunTask], results: _Results) -> None:
    """Submit the tasks and take each result as it comes back (any order)."""
    from distributed import as_completed

    futures = client.map(execute_run, list(tasks.values()), key=list(tasks), pure=False)
    try:
        for future in as_completed(futures):
            task = tasks[future.key]
            try:
                result = future.result()
            except Exception as exc:  # KilledWorker, a worker without mavform, ...
                result = _error_result(task, f"{type(exc).__name__}: {exc}")
            if result.get("version") not in (None, __version__):
                result["error"] = (
                    f"worker {result.get('host')} runs mavform {result['version']}, "
                    f"the campaign {__version__}"
                )
                result["metrics"] = None
            results.add(task.index, _finite_json(result))
            results.report()
    except BaseException:
        client.cancel(futures)
        raise


def _fleet(name: str) -> str:
    from mavform.supervision.schema import fleet_from_scenario_name

    return fleet_from_scenario_name(name)[:48]
