"""One run end to end: start the processes, fly the manager loop, stop everything, report.

:func:`run_scenario` starts one ``sim-vehicle`` process per UAV (``--listen
127.0.0.1:0``; the port is read from the first stdout line, docs/CONTRACTS.md
"Ports and processes"), or with ``vehicles_per_process`` K > 1 (0 = all)
``ceil(n / K)`` processes each hosting K vehicles on one batched fleet
(``sim-vehicle --vehicle ...``, one port line per vehicle), a traffic source
when the scenario has obstacles,
then runs :class:`mavform.running.manager.Manager` and writes metrics.json and the
plots. With a ``bus`` (:class:`mavform.supervision.bus.FleetBus`) the manager publishes
the fleet at ``publish_hz`` and obeys operator commands; ``bus_wait_s`` waits
(bounded) for a subscriber before the vehicles start, so that a recording
subscriber sees the run from t = 0. Every process it started is stopped on
normal exit, on error and on KeyboardInterrupt (SIGINT): terminate, a
bounded wait, then kill.

A run never silently overwrites an earlier one: an existing non-empty
``out_dir`` is refused unless ``force``; :func:`default_out_dir` picks
``runs/<scenario>-<N>`` with a fresh N.

Reliability (issue 5): ``filter_factory`` impairs every link
(:mod:`mavform.link.impairment`); ``signing_key_file`` is handed to every
``sim-vehicle`` (its path only: the key never enters an argv or a log) and
the manager signs everything it sends; ``orphan_timeout_s`` makes the
vehicles exit on their own when this runner dies (``sim-vehicle
--orphan-timeout``); ``respawn_lost`` restarts a vehicle whose process died,
on the same port, at its dead-reckoned state, once the manager has declared
it lost (one process per vehicle only); ``attach`` flies vehicles that are
already running (a manager restarted after a crash picks its fleet up)
instead of starting them. The
endpoints of the processes started are written to ``processes.json`` in the
run directory, so that a new manager can be attached after a crash.
"""

from __future__ import annotations

import logging
import math
import os
import re
import select
import shutil
import subprocess
import sys
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Literal

from mavform.laws.controller import dead_reckon
from mavform.outputs import metrics as metrics_mod
from mavform.outputs import plots
from mavform.outputs.files import read_timeseries, write_json
from mavform.running.manager import FilterFactory, Manager, ManagerConfig, ManagerResult
from mavform.scenario.loader import Scenario
from mavform.supervision.bus import Bus
from mavlayer.clock import wall_s
from mavlayer.errors import MavformError
from mavlayer.keyfile import KeyFileError, SecretKey, load_key_file

log = logging.getLogger(__name__)

_PORT_LINE = re.compile(r"listening on ([0-9.]+):(\d+)")


class RunError(MavformError):
    """A run could not be started or did not finish."""


@dataclass
class Process:
    """A child process the runner started, with its endpoint(s)."""

    name: str
    popen: subprocess.Popen[str]
    host: str
    port: int
    stderr_path: Path
    endpoints: tuple[tuple[str, int], ...] = ()
    """Every endpoint it reported, in order (one per hosted vehicle); host/port = the first."""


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


def child_env() -> dict[str, str]:
    """The children's environment: ours, with single-threaded BLAS unless set otherwise.

    The children's matrices are tiny (a few by a few); OpenBLAS's thread pool
    only costs its start (measured: 0.68 -> 0.45 s CPU per sim-vehicle start).
    """
    env = dict(os.environ)
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    return env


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
                env=child_env(),
                start_new_session=True,  # Ctrl-C reaches us; we stop the children in order
            )
        except OSError as exc:
            raise RunError(f"cannot start {name}: {exc}") from exc
    return popen, stderr_path


def _read_port(
    name: str,
    popen: subprocess.Popen[str],
    stderr_path: Path,
    deadline_s: float,
    count: int = 1,
) -> Process:
    """Read ``count`` "listening on HOST:PORT" lines (bounded by ``deadline_s``)."""
    assert popen.stdout is not None
    # Raw reads on the descriptor: several lines may come in one read, and a
    # text wrapper's buffer would hide them from select.
    fd = popen.stdout.fileno()
    endpoints: list[tuple[str, int]] = []
    buffer = b""
    line = ""
    while len(endpoints) < count and wall_s() < deadline_s:
        if b"\n" not in buffer:
            readable, _, _ = select.select([fd], [], [], max(0.0, deadline_s - wall_s()))
            if not readable:
                continue
            chunk = os.read(fd, 4096)
            if not chunk:
                break  # the child closed stdout (it exited)
            buffer += chunk
            continue
        raw, buffer = buffer.split(b"\n", 1)
        line = raw.decode("utf-8", errors="replace")
        m = _PORT_LINE.search(line)
        if m is None:
            break
        endpoints.append((m.group(1), int(m.group(2))))
    if len(endpoints) < count:
        _stop_one(popen)
        detail = stderr_path.read_text(encoding="utf-8", errors="replace").strip().splitlines()
        hint = detail[-1] if detail else (line.strip() or "no output")
        raise RunError(f"{name} did not report its port: {hint}")
    threading.Thread(target=_drain, args=(popen.stdout,), daemon=True).start()
    host, port = endpoints[0]
    return Process(name, popen, host, port, stderr_path, tuple(endpoints))


def start_processes(
    commands: Sequence[tuple[str, Sequence[str]]],
    log_dir: Path,
    handle: RunHandle,
    timeout_s: float,
    counts: Sequence[int] | None = None,
) -> list[Process]:
    """Start every command at once (their imports overlap), then read each one's port lines.

    ``counts[k]``: how many endpoints command k reports (one per hosted
    vehicle; default 1). Every process started is recorded in ``handle``
    before anything can fail, so the caller's ``stop_all`` reaches all of them.
    """
    spawned: list[tuple[str, subprocess.Popen[str], Path]] = []
    for name, argv in commands:
        popen, stderr_path = _spawn(name, argv, log_dir)
        handle.processes.append(Process(name, popen, "", 0, stderr_path))
        spawned.append((name, popen, stderr_path))
    deadline = wall_s() + timeout_s
    out: list[Process] = []
    for k, (name, popen, stderr_path) in enumerate(spawned):
        count = 1 if counts is None else counts[k]
        proc = _read_port(name, popen, stderr_path, deadline, count)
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
    """Terminate every process of ``handle``, wait (bounded), kill what is left.

    All are signalled first and then waited for against one shared deadline
    (``Popen.wait`` returns as soon as the child exits), so the whole stop
    takes as long as the slowest child, at most ``timeout_s`` before kill.
    """
    for p in handle.processes:
        if p.popen.poll() is None:
            p.popen.terminate()
    deadline = wall_s() + timeout_s
    for p in handle.processes:
        try:
            p.popen.wait(timeout=max(0.0, deadline - wall_s()))
        except subprocess.TimeoutExpired:
            p.popen.kill()
            p.popen.wait(timeout=timeout_s)
        if p.popen.stdout is not None:
            p.popen.stdout.close()


@dataclass(frozen=True)
class StartState:
    """Where a (re)started vehicle begins: NED position around home, heading, speed."""

    north_m: float
    east_m: float
    heading_deg: float
    speed_mps: float


VEHICLE_CONFIG_KEYS = (
    "trim_speed_mps",
    "inner_rate_hz",
    "max_bank_rad",
    "surface_limit_rad",
    "adaptive",
    "mrac_gamma",
)
"""The VehicleConfig fields a scenario sets ([inner_loop], the leader's speed, the bank limit)."""


def vehicle_config_toml(scenario: Scenario) -> str:
    """``sim-vehicle --config`` text that gives the vehicles the scenario's inner loop.

    The same mapping as the in-process runner (:func:`mavform.running.inprocess.vehicle_config`),
    so a scenario's ``[inner_loop]`` means the same on both paths.
    """
    from mavform.running.inprocess import vehicle_config

    cfg = vehicle_config(scenario)
    lines = ["# written by mavform run from the scenario's [inner_loop]", "[vehicle]"]
    for key in VEHICLE_CONFIG_KEYS:
        value = getattr(cfg, key)
        text = ("true" if value else "false") if isinstance(value, bool) else repr(float(value))
        lines.append(f"{key} = {text}")
    return "\n".join(lines) + "\n"


def _vehicle_flags(
    lockstep: bool,
    ftc: bool,
    signing_key_file: Path | None,
    orphan_timeout_s: float | None,
    config_file: Path | None,
) -> list[str]:
    """The flags every ``sim-vehicle`` of a run gets, hosted or not."""
    flags: list[str] = []
    if lockstep:
        flags.append("--lockstep")
    if not ftc:
        flags.append("--no-ftc")
    if signing_key_file is not None:
        flags += ["--signing-key-file", str(signing_key_file)]
    if orphan_timeout_s is not None:
        flags += ["--orphan-timeout", repr(float(orphan_timeout_s))]
    if config_file is not None:
        flags.append(f"--config={config_file}")
    return flags


def vehicle_argv(
    scenario: Scenario,
    sysid: int,
    lockstep: bool,
    command: Sequence[str] | None = None,
    ftc: bool = True,
    *,
    port: int = 0,
    start: StartState | None = None,
    signing_key_file: Path | None = None,
    orphan_timeout_s: float | None = None,
    config_file: Path | None = None,
) -> list[str]:
    """The ``sim-vehicle`` command line of vehicle ``sysid`` (``command``: the program).

    ``start`` overrides the scenario's start (a respawn), ``port`` fixes the
    listening port (0 = a free one). Only the key file's *path* goes on the
    command line (visible in ``ps``), never the key.
    """
    if start is None:
        s = scenario.start_of(sysid)
        speed = s.speed_mps if s.speed_mps is not None else scenario.leader.speed_mps
        start = StartState(s.north_m, s.east_m, s.heading_deg, speed)
    home = scenario.home
    argv = [
        *(command or _sim_vehicle_command()),
        "--sysid",
        str(sysid),
        "--listen",
        f"127.0.0.1:{int(port)}",
        f"--home={home.lat_deg!r},{home.lon_deg!r},{home.alt_m!r}",
        f"--north={start.north_m!r}",
        f"--east={start.east_m!r}",
        f"--heading={start.heading_deg!r}",
        f"--speed={start.speed_mps!r}",
    ]
    return argv + _vehicle_flags(lockstep, ftc, signing_key_file, orphan_timeout_s, config_file)


def host_argv(
    scenario: Scenario,
    sysids: Sequence[int],
    lockstep: bool,
    command: Sequence[str] | None = None,
    ftc: bool = True,
    *,
    signing_key_file: Path | None = None,
    orphan_timeout_s: float | None = None,
    config_file: Path | None = None,
) -> list[str]:
    """One ``sim-vehicle`` hosting ``sysids`` (``--vehicle SYSID:N,E,HDG,SPEED`` each).

    Each vehicle gets its own free port on 127.0.0.1 and reports it on its
    own stdout line, in ``sysids`` order.
    """
    home = scenario.home
    argv = [
        *(command or _sim_vehicle_command()),
        "--listen",
        "127.0.0.1:0",
        f"--home={home.lat_deg!r},{home.lon_deg!r},{home.alt_m!r}",
    ]
    for sysid in sysids:
        s = scenario.start_of(sysid)
        speed = s.speed_mps if s.speed_mps is not None else scenario.leader.speed_mps
        argv.append(f"--vehicle={sysid}:{s.north_m!r},{s.east_m!r},{s.heading_deg!r},{speed!r}")
    return argv + _vehicle_flags(lockstep, ftc, signing_key_file, orphan_timeout_s, config_file)


def vehicle_groups(sysids: Sequence[int], vehicles_per_process: int) -> list[list[int]]:
    """``sysids`` cut into processes of ``vehicles_per_process`` (0 = all in one)."""
    if vehicles_per_process < 0:
        raise RunError("--vehicles-per-process must be >= 0 (0 = all in one process)")
    k = len(sysids) if vehicles_per_process == 0 else vehicles_per_process
    k = max(k, 1)
    return [list(sysids[i : i + k]) for i in range(0, len(sysids), k)]


def traffic_argv(
    scenario: Scenario, lockstep: bool, signing_key_file: Path | None = None
) -> list[str]:
    """The traffic source's command line for the scenario's obstacles."""
    home = scenario.home
    argv = [
        sys.executable,
        "-m",
        "sim_vehicle.traffic",
        "--listen",
        "127.0.0.1:0",
        # "--flag=value": a value starting with "-" (a south-west obstacle,
        # a southern home) must not read as an option.
        f"--home={home.lat_deg!r},{home.lon_deg!r},{home.alt_m!r}",
    ]
    for ob in scenario.obstacles:
        argv.append(
            f"--obstacle={ob.north_m!r},{ob.east_m!r},{ob.north_mps!r},{ob.east_mps!r},0.0,"
            f"{ob.icao_address}"
        )
    if lockstep:
        argv.append("--lockstep")
    if signing_key_file is not None:
        argv.append(f"--signing-key-file={signing_key_file}")
    return argv


def load_signing_key(path: Path | None) -> SecretKey | None:
    """The run's MAVLink signing key (checked: 64 hex characters, owner-only file), or None."""
    if path is None:
        return None
    try:
        return load_key_file(path)
    except KeyFileError as exc:
        raise RunError(str(exc)) from exc


def write_processes(out_dir: Path, entries: Sequence[Mapping[str, object]]) -> None:
    """``processes.json``: name, sysid, pid, host, port of every process the run started."""
    write_json(out_dir / "processes.json", {"processes": [dict(e) for e in entries]})


def _respawn_speed(speed_mps: float) -> float:
    """A dead-reckoned speed clamped into the airframe's start range (sim-vehicle --speed)."""
    from sim_vehicle.dynamics.fleet import VehicleConfig

    cfg = VehicleConfig()
    lo, hi = cfg.min_speed_factor * cfg.trim_speed_mps, cfg.max_speed_factor * cfg.trim_speed_mps
    if not math.isfinite(speed_mps):
        return cfg.trim_speed_mps
    return min(max(speed_mps, lo * 1.001), hi * 0.999)


class Respawner:
    """Restarts a vehicle whose process died, once the manager has declared it lost.

    Called once per manager tick (through ``should_stop``). The new process
    listens on the dead one's port (the manager's link keeps its socket) and
    starts at the vehicle's last state dead-reckoned to the manager's time
    (eq 1 arc, :func:`mavform.laws.controller.dead_reckon`); in lockstep it adopts
    the manager's next step time as its start. At most ``max_respawns`` per
    vehicle (a vehicle that keeps crashing stays lost).
    """

    def __init__(
        self,
        scenario: Scenario,
        procs: Mapping[int, Process],
        handle: RunHandle,
        out_dir: Path,
        argv_for: Callable[[int, int, StartState | None], list[str]],
        *,
        enabled: bool,
        max_respawns: int = 3,
        startup_timeout_s: float = 20.0,
    ) -> None:
        self.scenario = scenario
        self.procs = dict(procs)
        self.handle = handle
        self.out_dir = out_dir
        self.argv_for = argv_for
        self.enabled = enabled
        self.max_respawns = max_respawns
        self.startup_timeout_s = startup_timeout_s
        self.manager: Manager | None = None
        self.respawns: dict[int, int] = {}
        self._reported_dead: set[int] = set()

    def check(self) -> None:
        """Report dead vehicle processes; restart the lost ones (if enabled)."""
        manager = self.manager
        if manager is None:
            return
        for sysid, proc in list(self.procs.items()):
            code = proc.popen.poll()
            if code is None:
                continue
            if sysid not in self._reported_dead:
                self._reported_dead.add(sysid)
                manager.record_event(
                    {"event": "process_exited", "sysid": sysid, "returncode": code}
                )
            link = manager.sessions.get(sysid)
            if (
                not self.enabled
                or link is None
                or link.link_ok
                or sysid not in manager.vehicles_lost
                or self.respawns.get(sysid, 0) >= self.max_respawns
            ):
                continue
            self._respawn(manager, sysid, proc, link.state)

    def _respawn(self, manager: Manager, sysid: int, proc: Process, state: Any) -> None:
        start = None  # no state ever heard: the scenario's start
        if state is not None:
            s = dead_reckon(state, manager.now_s())
            start = StartState(
                s.north_m, s.east_m, math.degrees(s.heading_rad), _respawn_speed(s.speed_mps)
            )
        n = self.respawns.get(sysid, 0) + 1
        self.respawns[sysid] = n
        name = f"vehicle-{sysid}-respawn{n}"
        try:
            (new,) = start_processes(
                [(name, self.argv_for(sysid, proc.port, start))],
                self.out_dir,
                self.handle,
                self.startup_timeout_s,
            )
        except RunError as exc:
            manager.record_event({"event": "respawn_failed", "sysid": sysid, "error": str(exc)})
            return
        self.procs[sysid] = new
        self._reported_dead.discard(sysid)
        event: dict[str, object] = {
            "event": "vehicle_respawned",
            "sysid": sysid,
            "pid": new.popen.pid,
            "port": new.port,
        }
        if start is not None:
            event.update(
                north_m=round(start.north_m, 3),
                east_m=round(start.east_m, 3),
                heading_deg=round(start.heading_deg, 3),
            )
        manager.record_event(event)


def parse_attach(spec: str) -> tuple[int, tuple[str, int]]:
    """Parse ``SYSID=HOST:PORT`` (``--attach``)."""
    sysid_text, sep, where = spec.partition("=")
    host, colon, port_text = where.rpartition(":")
    try:
        sysid = int(sysid_text)
        port = int(port_text)
    except ValueError:
        raise RunError(f"--attach {spec!r}: expected SYSID=HOST:PORT") from None
    if not sep or not colon or not host or not 1 <= sysid <= 250 or not 0 < port < 65536:
        raise RunError(f"--attach {spec!r}: expected SYSID=HOST:PORT")
    return sysid, (host, port)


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
    signing_key_file: Path | None = None,
    orphan_timeout_s: float | None = None,
    respawn_lost: bool = False,
    attach: Mapping[int, tuple[str, int]] | None = None,
    vehicles_per_process: int = 1,
) -> dict[str, Any]:
    """Fly ``scenario`` end to end over MAVLink/UDP and return its metrics (metrics.json).

    ``attach`` (sysid -> (host, port) of every vehicle) flies vehicles that
    are already running, in real time only; nothing is started for them and
    nothing of theirs is stopped at the end. ``vehicles_per_process`` K
    hosts K vehicles per ``sim-vehicle`` (0 = all in one); ``respawn_lost``
    needs K = 1 (a respawn restarts one vehicle's process, not its hosts').
    """
    groups = vehicle_groups(scenario.sysids, vehicles_per_process)
    if respawn_lost and any(len(g) > 1 for g in groups):
        raise RunError(
            "--respawn-lost needs --vehicles-per-process 1 (a respawn restarts one vehicle's "
            "process; a host process carries several)"
        )
    if attach is not None:
        if lockstep:
            raise RunError("--attach needs --realtime (running vehicles keep their own clock)")
        missing = set(scenario.sysids) - set(attach)
        if missing:
            raise RunError(f"--attach: no endpoint for vehicles {sorted(missing)}")
    key = load_signing_key(signing_key_file)
    prepare_out_dir(out_dir, force)
    handle = handle if handle is not None else RunHandle()
    scenario = scenario.with_avoidance(avoidance).with_mrac(ftc)
    if bus is not None and bus_wait_s > 0.0 and not bus.wait_subscribers(bus_wait_s):
        log.warning("no bus subscriber after %.1f s; starting anyway", bus_wait_s)
    start_wall = wall_s()
    config_file = out_dir / "vehicle-config.toml"
    config_file.write_text(vehicle_config_toml(scenario), encoding="utf-8")

    def argv_for(sysid: int, port: int = 0, start: StartState | None = None) -> list[str]:
        return vehicle_argv(
            scenario,
            sysid,
            lockstep,
            vehicle_command,
            ftc,
            port=port,
            start=start,
            signing_key_file=signing_key_file,
            orphan_timeout_s=orphan_timeout_s,
            config_file=config_file,
        )

    try:
        commands: list[tuple[str, Sequence[str]]] = []
        counts: list[int] = []
        if attach is None:
            for group in groups:
                if len(group) == 1:
                    commands.append((f"vehicle-{group[0]}", argv_for(group[0])))
                else:
                    name = "vehicles-" + "-".join(str(s) for s in group)
                    argv = host_argv(
                        scenario,
                        group,
                        lockstep,
                        vehicle_command,
                        ftc,
                        signing_key_file=signing_key_file,
                        orphan_timeout_s=orphan_timeout_s,
                        config_file=config_file,
                    )
                    commands.append((name, argv))
                counts.append(len(group))
        if scenario.obstacles:
            commands.append(("traffic", traffic_argv(scenario, lockstep, signing_key_file)))
            counts.append(1)
        spawn_start = wall_s()
        procs = start_processes(commands, out_dir, handle, startup_timeout_s, counts)
        log.info("processes started: %.3f s wall for %d", wall_s() - spawn_start, len(procs))
        vehicle_procs: dict[int, Process] = {}
        vehicles: dict[int, tuple[str, int]] = {}
        if attach is None:
            for group, proc in zip(groups, procs, strict=False):
                for sysid, endpoint in zip(group, proc.endpoints, strict=True):
                    vehicle_procs[sysid] = proc
                    vehicles[sysid] = endpoint
        else:
            vehicles = {sysid: attach[sysid] for sysid in scenario.sysids}
        entries: list[dict[str, object]] = [
            {"name": p.name, "sysid": sysid, "pid": p.popen.pid, "host": h, "port": port}
            for sysid, p in vehicle_procs.items()
            for h, port in [vehicles[sysid]]
        ]
        if scenario.obstacles:
            t = procs[-1]
            entries.append(
                {"name": t.name, "sysid": None, "pid": t.popen.pid, "host": t.host, "port": t.port}
            )
        write_processes(out_dir, entries)
        traffic = (procs[-1].host, procs[-1].port) if scenario.obstacles else None
        respawner = Respawner(
            scenario,
            vehicle_procs,
            handle,
            out_dir,
            argv_for,
            enabled=respawn_lost,
            startup_timeout_s=startup_timeout_s,
        )
        manager_kwargs: dict[str, Any] = {}
        if key is not None:
            manager_kwargs["signing_key"] = key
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
            **manager_kwargs,
        )
        respawner.manager = manager

        def tick_hook() -> bool:
            if should_stop():
                return True
            respawner.check()
            return False

        loop_start = wall_s()
        result = manager.run(tick_hook)
        log.info("manager loop: %.3f s wall for %d ticks", wall_s() - loop_start, result.ticks)
    finally:
        stop_start = wall_s()
        stop_all(handle)
        log.info("processes stopped: %.3f s wall", wall_s() - stop_start)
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
