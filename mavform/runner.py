"""One run end to end: start the processes, fly the manager loop, stop everything, report.

:func:`run_scenario` starts one ``sim-vehicle`` process per UAV (``--listen
127.0.0.1:0``; the port is read from the first stdout line, docs/CONTRACTS.md
"Ports and processes"), a traffic source when the scenario has obstacles,
then runs :class:`mavform.manager.Manager` and writes metrics.json and the
plots. With a ``bus`` (:class:`mavform.bus.FleetBus`) the manager publishes
the fleet at ``publish_hz`` and obeys operator commands; ``bus_wait_s`` waits
(bounded) for a subscriber before the vehicles start, so that a recording
subscriber sees the run from t = 0. Every process it started is stopped on
normal exit, on error and on KeyboardInterrupt (SIGINT): terminate, a
bounded wait, then kill.

A run never silently overwrites an earlier one: an existing non-empty
``out_dir`` is refused unless ``force``; :func:`default_out_dir` picks
``runs/<scenario>-<N>`` with a fresh N.
"""

from __future__ import annotations

import logging
import re
import select
import shutil
import subprocess
import sys
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Literal

from mavform import metrics as metrics_mod
from mavform import plots
from mavform.clock import wall_s
from mavform.manager import Bus, FilterFactory, Manager, ManagerConfig, ManagerResult
from mavform.outputs import read_timeseries, write_json
from mavform.scenario import Scenario

log = logging.getLogger(__name__)

_PORT_LINE = re.compile(r"listening on ([0-9.]+):(\d+)")


class RunError(Exception):
    """A run could not be started or did not finish."""


@dataclass
class Process:
    """A child process the runner started, with its endpoint."""

    name: str
    popen: subprocess.Popen[str]
    host: str
    port: int
    stderr_path: Path


@dataclass
class RunHandle:
    """What is running now (for tests and for SIGINT handling)."""

    processes: list[Process] = field(default_factory=list)

    @property
    def pids(self) -> list[int]:
        """PIDs of the processes started so far."""
        return [p.popen.pid for p in self.processes]


def default_out_dir(scenario_name: str, root: Path = Path("runs")) -> Path:
    """``runs/<scenario>-<N>`` with N one more than any existing one."""
    taken = [0]
    if root.is_dir():
        pattern = re.compile(rf"^{re.escape(scenario_name)}-(\d+)$")
        for child in root.iterdir():
            m = pattern.match(child.name)
            if m:
                taken.append(int(m.group(1)))
    return root / f"{scenario_name}-{max(taken) + 1}"


def prepare_out_dir(out_dir: Path, force: bool) -> None:
    """Create ``out_dir``; refuse a non-empty existing one unless ``force``."""
    if out_dir.exists():
        if not out_dir.is_dir():
            raise RunError(f"output path {out_dir} exists and is not a directory")
        if any(out_dir.iterdir()) and not force:
            raise RunError(f"output directory {out_dir} is not empty (use --force to overwrite)")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunError(f"cannot create {out_dir}: {exc}") from exc


def _sim_vehicle_command() -> list[str]:
    exe = shutil.which("sim-vehicle")
    if exe is not None:
        return [exe]
    return [sys.executable, "-m", "sim_vehicle.cli"]


def _drain(stream: IO[str]) -> None:
    # Keep the child's stdout pipe from filling up; its lines are not needed.
    for _line in stream:
        pass


def _spawn(name: str, argv: Sequence[str], log_dir: Path) -> tuple[subprocess.Popen[str], Path]:
    stderr_path = log_dir / f"{name}.stderr.log"
    with stderr_path.open("w", encoding="utf-8") as err:
        try:
            popen = subprocess.Popen(
                list(argv),
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=err,
                text=True,
                start_new_session=True,  # Ctrl-C reaches us; we stop the children in order
            )
        except OSError as exc:
            raise RunError(f"cannot start {name}: {exc}") from exc
    return popen, stderr_path


def _read_port(
    name: str, popen: subprocess.Popen[str], stderr_path: Path, deadline_s: float
) -> Process:
    assert popen.stdout is not None
    line = ""
    while wall_s() < deadline_s:
        readable, _, _ = select.select([popen.stdout], [], [], max(0.0, deadline_s - wall_s()))
        if readable:
            line = popen.stdout.readline()
            break
    m = _PORT_LINE.search(line)
    if m is None:
        _stop_one(popen)
        detail = stderr_path.read_text(encoding="utf-8", errors="replace").strip().splitlines()
        hint = detail[-1] if detail else (line.strip() or "no output")
        raise RunError(f"{name} did not report its port: {hint}")
    threading.Thread(target=_drain, args=(popen.stdout,), daemon=True).start()
    return Process(name, popen, m.group(1), int(m.group(2)), stderr_path)


def start_processes(
    commands: Sequence[tuple[str, Sequence[str]]],
    log_dir: Path,
    handle: RunHandle,
    timeout_s: float,
) -> list[Process]:
    """Start every command at once (their imports overlap), then read each one's port line.

    Every process started is recorded in ``handle`` before anything can fail,
    so the caller's ``stop_all`` reaches all of them.
    """
    spawned: list[tuple[str, subprocess.Popen[str], Path]] = []
    for name, argv in commands:
        popen, stderr_path = _spawn(name, argv, log_dir)
        handle.processes.append(Process(name, popen, "", 0, stderr_path))
        spawned.append((name, popen, stderr_path))
    deadline = wall_s() + timeout_s
    out: list[Process] = []
    for k, (name, popen, stderr_path) in enumerate(spawned):
        proc = _read_port(name, popen, stderr_path, deadline)
        handle.processes[len(handle.processes) - len(spawned) + k] = proc
        out.append(proc)
    return out


def _stop_one(popen: subprocess.Popen[str], timeout_s: float = 3.0) -> None:
    if popen.poll() is not None:
        return
    popen.terminate()
    try:
        popen.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        popen.kill()
        popen.wait(timeout=timeout_s)


def stop_all(handle: RunHandle, timeout_s: float = 3.0) -> None:
    """Terminate every process of ``handle``, wait (bounded), kill what is left."""
    for p in handle.processes:
        if p.popen.poll() is None:
            p.popen.terminate()
    for p in handle.processes:
        try:
            p.popen.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            p.popen.kill()
            p.popen.wait(timeout=timeout_s)
        if p.popen.stdout is not None:
            p.popen.stdout.close()


def vehicle_argv(
    scenario: Scenario,
    sysid: int,
    lockstep: bool,
    command: Sequence[str] | None = None,
    ftc: bool = True,
) -> list[str]:
    """The ``sim-vehicle`` command line of vehicle ``sysid`` (``command``: the program)."""
    start = scenario.start_of(sysid)
    speed = start.speed_mps if start.speed_mps is not None else scenario.leader.speed_mps
    home = scenario.home
    argv = [
        *(command or _sim_vehicle_command()),
        "--sysid",
        str(sysid),
        "--listen",
        "127.0.0.1:0",
        "--home",
        f"{home.lat_deg!r},{home.lon_deg!r},{home.alt_m!r}",
        "--north",
        repr(start.north_m),
        "--east",
        repr(start.east_m),
        "--heading",
        repr(start.heading_deg),
        "--speed",
        repr(speed),
    ]
    if lockstep:
        argv.append("--lockstep")
    if not ftc:
        argv.append("--no-ftc")
    return argv


def traffic_argv(scenario: Scenario, lockstep: bool) -> list[str]:
    """The traffic source's command line for the scenario's obstacles."""
    home = scenario.home
    argv = [
        sys.executable,
        "-m",
        "mavform.traffic",
        "--listen",
        "127.0.0.1:0",
        "--home",
        f"{home.lat_deg!r},{home.lon_deg!r},{home.alt_m!r}",
    ]
    for ob in scenario.obstacles:
        argv += [
            "--obstacle",
            f"{ob.north_m!r},{ob.east_m!r},{ob.north_mps!r},{ob.east_mps!r},0.0,{ob.icao_address}",
        ]
    if lockstep:
        argv.append("--lockstep")
    return argv


def run_scenario(
    scenario: Scenario,
    out_dir: Path,
    lockstep: bool = True,
    avoidance: bool = True,
    ftc: bool = True,
    *,
    profile: Literal["velocity", "attitude"] = "velocity",
    force: bool = False,
    duration_s: float | None = None,
    bus: Bus | None = None,
    publish_hz: float = 10.0,
    bus_wait_s: float = 0.0,
    filter_factory: FilterFactory | None = None,
    handle: RunHandle | None = None,
    should_stop: Callable[[], bool] = lambda: False,
    make_plots: bool = True,
    startup_timeout_s: float = 20.0,
    vehicle_command: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Fly ``scenario`` end to end over MAVLink/UDP and return its metrics (metrics.json)."""
    prepare_out_dir(out_dir, force)
    handle = handle if handle is not None else RunHandle()
    scenario = scenario.with_avoidance(avoidance).with_mrac(ftc)
    if bus is not None and bus_wait_s > 0.0:
        wait = getattr(bus, "wait_subscribers", None)
        if wait is not None and not wait(bus_wait_s):
            log.warning("no bus subscriber after %.1f s; starting anyway", bus_wait_s)
    start_wall = wall_s()
    try:
        commands: list[tuple[str, Sequence[str]]] = [
            (f"vehicle-{sysid}", vehicle_argv(scenario, sysid, lockstep, vehicle_command, ftc))
            for sysid in scenario.sysids
        ]
        if scenario.obstacles:
            commands.append(("traffic", traffic_argv(scenario, lockstep)))
        procs = start_processes(commands, out_dir, handle, startup_timeout_s)
        vehicles = {
            sysid: (p.host, p.port) for sysid, p in zip(scenario.sysids, procs, strict=False)
        }
        traffic = (procs[-1].host, procs[-1].port) if scenario.obstacles else None
        manager = Manager(
            scenario,
            vehicles,
            out_dir,
            traffic=traffic,
            config=ManagerConfig(
                lockstep=lockstep,
                profile=profile,
                avoidance=avoidance,
                ftc=ftc,
                duration_s=duration_s,
                tick_hz=scenario.outer_loop.rate_hz,
                publish_hz=min(publish_hz, scenario.outer_loop.rate_hz),
            ),
            bus=bus,
            filter_factory=filter_factory,
        )
        loop_start = wall_s()
        result = manager.run(should_stop)
        log.info("manager loop: %.3f s wall for %d ticks", wall_s() - loop_start, result.ticks)
    finally:
        stop_all(handle)
    wall = wall_s() - start_wall
    return finish_run(scenario, out_dir, result, wall, make_plots=make_plots)


def finish_run(
    scenario: Scenario,
    out_dir: Path,
    result: ManagerResult,
    wall: float,
    *,
    make_plots: bool = True,
) -> dict[str, Any]:
    """metrics.json and plots from the time series on disk."""
    rows = read_timeseries(out_dir / "timeseries.csv")
    if not rows:
        raise RunError("the run produced no telemetry (did the vehicles answer?)")
    metrics = metrics_mod.compute_metrics(
        rows, scenario, wall_s=wall, vehicles_lost=result.vehicles_lost
    )
    write_json(out_dir / "metrics.json", metrics)
    if make_plots:
        slots = {f.sysid: (f.slot.forward_m, f.slot.lateral_m) for f in scenario.followers}
        end = float(metrics.get("duration_s") or 0.0)
        tracks = [[ob.position_m(t * end / 50.0) for t in range(51)] for ob in scenario.obstacles]
        plots.write_plots(rows, out_dir, slots=slots, obstacle_tracks=tracks, title=scenario.name)
    return metrics
