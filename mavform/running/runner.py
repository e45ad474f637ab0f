"""One run end to end: start the processes, fly the manager loop, stop everything, report.

:func:`run_scenario` starts one ``sim-vehicle`` process per UAV, or with
``vehicles_per_process`` K > 1 (0 = all) ``ceil(n / K)`` processes each
hosting K vehicles on one batched fleet (``sim-vehicle --vehicle ...``, one
port line per vehicle), a traffic source when the scenario has obstacles
(:mod:`mavform.running.processes`), then runs
:class:`mavform.running.manager.Manager` and writes metrics.json and the plots.
A host of several UAVs is started with ``--channel`` and talked to over its
host channel (:mod:`mavform.link.host_channel`; in lockstep one datagram a tick
each way, in real time one a tick to it and one a step from it;
``host_channel`` False, ``respawn_lost`` or ``attach``: over each UAV's own
socket), docs/lockstep.md.
How it runs is one :class:`mavform.running.options.RunOptions`. With a ``bus``
(:class:`mavform.supervision.bus.Bus`) the manager publishes the fleet at
``publish_hz`` and obeys operator commands; ``bus_wait_s`` waits (bounded)
for a subscriber before the vehicles start, so that a recording subscriber
sees the run from t = 0. Every process it started is stopped on normal exit,
on error and on KeyboardInterrupt (SIGINT): terminate, a bounded wait, then
kill.

A run never silently overwrites an earlier one: an existing non-empty
``out_dir`` is refused unless ``force``; :func:`default_out_dir` picks
``runs/<scenario>-<N>`` with a fresh N.

Airframes: ``options.airframe`` flies every vehicle on one airframe instead
of the scenario's (``mavform run --airframe``); the airframes reach the
vehicles on their command lines (``--airframe``, ``--vehicle ...@AIRFRAME``),
``[jsbsim]`` and ``[weather]`` in ``vehicle-config.toml``; an unknown model
is a RunError before anything starts.

Reliability: ``filter_factory`` impairs every link
(:mod:`mavform.link.impairment`); ``signing_key_file`` is handed to every
``sim-vehicle`` (its path only: the key never enters an argv or a log) and
the manager signs everything it sends; ``orphan_timeout_s`` makes the
vehicles exit on their own when this runner dies (``sim-vehicle
--orphan-timeout``); ``respawn_lost`` restarts a vehicle whose process died
(:mod:`mavform.running.respawn`); ``attach`` flies vehicles that are already
running (a manager restarted after a crash picks its fleet up) instead of
starting them. The endpoints of the processes started are written to
``processes.json`` in the run directory, so that a new manager can be
attached after a crash. docs/architecture.md.

The ``sim-vehicle`` and traffic-source command lines are built here too
(:func:`vehicle_argv`, :func:`host_argv`, :func:`traffic_argv`).
"""

from __future__ import annotations

import dataclasses
import gc
import logging
import re
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mavform.link.endpoints import EndpointError, LinkEndpoint, parse_endpoint
from mavform.link.host_channel import HostChannel
from mavform.link.transport import DatagramTransport
from mavform.outputs import metrics as metrics_mod
from mavform.outputs.columns import read_timeseries_columns
from mavform.outputs.files import write_json
from mavform.outputs.rows_process import wants_rows_process
from mavform.running.errors import RunError
from mavform.running.gcs_router import GcsRouter, RouterError
from mavform.running.options import RunOptions, wants_tlog
from mavform.running.processes import Process, RunHandle, host_name, start_processes, stop_all
from mavform.running.vehicles import StartState, check_airframes, vehicle_config_toml
from mavform.scenario.loader import LINEAR_AIRFRAME, Scenario
from mavform.supervision.bus import Bus
from mavlayer.clock import SYSTEM_CLOCK, HostClock
from mavlayer.geodesy import Home
from mavlayer.keyfile import KeyFileError, SecretKey, load_key_file
from mavlayer.open_files import SPARE_FILES, open_files_limit, raise_open_files
from mavlayer.profile import MAX_VEHICLE_SYSID, TRAFFIC_SYSID
from mavlayer.spin import SPIN_BUDGET_S
from mavlayer.spin import usable_cores as cpu_cores
from sim_vehicle import launch

if TYPE_CHECKING:
    from mavform.running.manager import FilterFactory, ManagerResult

log = logging.getLogger(__name__)


def _import_ground_side(plots: bool, scenario: Scenario, lockstep: bool = True) -> None:
    """Import the manager and what its construction needs, while the vehicles start.

    ``mavform run`` starts the vehicle processes before it imports the manager
    (the laws, the link, pyproj): both sides then import at once instead of one
    after the other (``start_processes(while_starting=...)``). The avoidance's
    ZOH design (:func:`mavform.laws.avoidance.impedance_zoh`) is made here too:
    read from the precomputed table for the bundled impedances at the scenario's
    tick, else scipy.linalg is imported for it now rather than at the first
    tick; and from :data:`~mavform.laws.neighbours.MEMBER_INDEX_MIN` UAVs
    scipy.spatial, for the k-d tree. In real time (not ``lockstep``) a tick
    skipped when the loop fell behind gives the laws a longer step, which no
    table holds, so scipy.linalg is imported here rather than in a late tick.
    With ``plots`` matplotlib's Agg canvas is imported here too, for the plots
    after the flight.
    """
    from mavform.laws import neighbours
    from mavform.laws.avoidance import impedance_zoh

    av = scenario.avoidance
    dt_s = round(1.0 / scenario.outer_loop.rate_hz, 9)
    for impedance in (av.impedance, av.protected_impedance):
        impedance_zoh(impedance, dt_s)
    if not lockstep:
        import scipy.linalg
    if len(scenario.sysids) >= neighbours.MEMBER_INDEX_MIN:
        # The k-d tree of the laws' neighbourhoods and the metrics: imported now, not
        # at the first tick of the flight.
        import scipy.spatial  # noqa: F401

    import mavform.running.manager
    import mavform.running.respawn

    if plots:
        import mavform.outputs.plots  # noqa: F401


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
    return launch.sim_vehicle_command()


def _vehicle_flags(
    lockstep: bool,
    ftc: bool,
    signing_key_file: Path | None,
    orphan_timeout_s: float | None,
    config_file: Path | None,
    autopilot: str = "px4",
    spin_us: float = 0.0,
) -> launch.VehicleLaunch:
    """The launch settings every ``sim-vehicle`` of a run gets, hosted or not.

    Its vehicles, home and port are filled in by :func:`vehicle_argv` and :func:`host_argv`.
    """
    return launch.VehicleLaunch(
        vehicles=(),
        lockstep=lockstep,
        ftc=ftc,
        signing_key_file=signing_key_file,
        orphan_timeout_s=None if orphan_timeout_s is None else float(orphan_timeout_s),
        config_file=config_file,
        autopilot=autopilot,
        spin_us=spin_us,
    )


def _home(scenario: Scenario) -> Home:
    home = scenario.home
    return Home(home.lat_deg, home.lon_deg, home.alt_m)


def _start(scenario: Scenario, sysid: int) -> launch.VehicleStart:
    s = scenario.start_of(sysid)
    speed = s.speed_mps if s.speed_mps is not None else scenario.leader.speed_mps
    return launch.VehicleStart(sysid, s.north_m, s.east_m, s.heading_deg, speed)


def _with_airframes(description: launch.VehicleLaunch, scenario: Scenario) -> launch.VehicleLaunch:
    """The scenario's airframes on a launch: one ``--airframe`` when its vehicles share one
    (none for the paper's linear airframe, the default), else ``@AIRFRAME`` on each."""
    names = {scenario.airframe_of(v.sysid) for v in description.vehicles}
    if names == {LINEAR_AIRFRAME}:
        return description
    if len(names) == 1:
        return dataclasses.replace(description, airframe=names.pop())
    vehicles = tuple(
        dataclasses.replace(v, airframe=scenario.airframe_of(v.sysid)) for v in description.vehicles
    )
    return dataclasses.replace(description, vehicles=vehicles)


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
    autopilot: str = "px4",
    spin_us: float = 0.0,
) -> list[str]:
    """The ``sim-vehicle`` command line of vehicle ``sysid`` (``command``: the program).

    ``start`` overrides the scenario's start (a respawn), ``port`` fixes the
    listening port (0 = a free one). Only the key file's *path* goes on the
    command line (visible in ``ps``), never the key. Built by
    :func:`sim_vehicle.launch.vehicle_argv` from a :class:`sim_vehicle.launch.VehicleLaunch`.
    """
    vehicle = (
        _start(scenario, sysid)
        if start is None
        else launch.VehicleStart(
            sysid, start.north_m, start.east_m, start.heading_deg, start.speed_mps
        )
    )
    description = dataclasses.replace(
        _vehicle_flags(
            lockstep, ftc, signing_key_file, orphan_timeout_s, config_file, autopilot, spin_us
        ),
        vehicles=(vehicle,),
        home=_home(scenario),
        listen=(("127.0.0.1", int(port)),),
    )
    return launch.vehicle_argv(_with_airframes(description, scenario), command)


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
    autopilot: str = "px4",
    channel: bool = False,
    traffic: bool = False,
    spin_us: float = 0.0,
) -> list[str]:
    """One ``sim-vehicle`` hosting ``sysids`` (``--vehicle SYSID:N,E,HDG,SPEED`` each).

    Each vehicle gets its own free port on 127.0.0.1 and reports it on its
    own stdout line, in ``sysids`` order; ``channel`` (lockstep) adds the host
    channel (``--channel``) and its line after them. ``traffic`` (with the
    channel): the host also flies the scenario's obstacles (``--traffic``),
    its traffic line before the channel's.
    """
    description = dataclasses.replace(
        _vehicle_flags(
            lockstep, ftc, signing_key_file, orphan_timeout_s, config_file, autopilot, spin_us
        ),
        vehicles=tuple(_start(scenario, sysid) for sysid in sysids),
        home=_home(scenario),
        listen=(("127.0.0.1", 0),),
        channel=channel,
        traffic=traffic_tracks(scenario) if traffic else (),
    )
    return launch.vehicle_argv(_with_airframes(description, scenario), command)


AUTO_ONE_HOST_MAX = MAX_VEHICLE_SYSID
"""Fleets up to this many UAVs share one host process by default in real time and with
``--pipeline``: every fleet MAVLink's sysids allow. Measured on the 2-core machine (12-18,
whole processes, 3 interleaved pairs each, docs/scale-history.md "The layout re-measured"): in
real time a second host buys nothing and costs CPU (101 UAVs 29.1-30.0 % of two cores in one
host, 32.5-34.5 % in two; over the host channel 250 UAVs 28.6-30.5 CPU seconds in a 34 s run
in one host against 30.3-32.1 s in two, no tick late in either); pipelined, the host steps
beside the law and a second host takes the law's core (101 UAVs 5.5-6.0x in one host against
4.6x in two; 250 UAVs 2.89x against 2.33x). Until 12-18 afternoon the bound was 128."""

AUTO_ONE_HOST_MAX_EXACT = 64
"""The same bound in the exact lockstep loop (the default run), where the hosts' step is
in series with the manager's tick. Measured on the 2-core machine (12-18, whole processes,
default options, 4 interleaved pairs each; docs/scale-history.md "The layout re-measured"): two
hosts against one gave 0.96-1.04x the flight loop's speed at 11 and 31 UAVs (and 12-15 %
more CPU), 1.06x at 51, 1.08x at 75 and 1.28x at 101; at 250, three hosts against two
1.03x."""


@dataclasses.dataclass(frozen=True)
class Layout:
    """How the vehicles a run starts are spread over ``sim-vehicle`` processes."""

    vehicles_per_process: int
    """UAVs per host process (0: all in one)."""
    hosts: int
    """Host processes started."""
    vehicles: int
    """UAVs started."""
    chosen: bool
    """True when picked from the fleet size and the cores (no ``--vehicles-per-process``)."""
    cores: int
    """Cores counted when choosing."""

    def describe(self) -> str:
        """One line: what the run starts, and why."""
        per = "all" if self.vehicles_per_process == 0 else str(self.vehicles_per_process)
        why = (
            f"chosen for {self.vehicles} UAVs on {self.cores} cores"
            if self.chosen
            else "--vehicles-per-process"
        )
        return (
            f"layout: {self.vehicles} UAVs in {self.hosts} host process(es), {per} per host ({why})"
        )


def choose_vehicles_per_process(n_vehicles: int, cores: int, *, exact_loop: bool = True) -> int:
    """The default vehicles per host for ``n_vehicles`` UAVs on ``cores`` cores.

    Up to :data:`AUTO_ONE_HOST_MAX_EXACT` UAVs in the exact lockstep loop
    (``exact_loop``), :data:`AUTO_ONE_HOST_MAX` in real time or pipelined: one
    host (0), the cheapest per tick (batched physics, one process to wake).
    More: one host per core, each hosting ``ceil(n / cores)`` UAVs, so the
    hosts step in parallel and the manager reads the first host's telemetry
    while the other still steps (docs/scale.md).
    """
    one_host_max = AUTO_ONE_HOST_MAX_EXACT if exact_loop else AUTO_ONE_HOST_MAX
    if n_vehicles <= one_host_max or cores <= 1:
        return 0
    return -(-n_vehicles // cores)


@dataclasses.dataclass(frozen=True)
class SpinChoice:
    """How a lockstep run's manager and hosts wait for each other (:mod:`mavlayer.spin`)."""

    spin: bool
    """Spin before blocking (each side's guard still blocks while the machine is busy)."""
    mode: str
    """``--lockstep-spin``: auto, on or off."""
    processes: int
    """The run's own busy processes: the manager, the hosts, a traffic source, a rows child."""
    cores: int
    """Cores the run may use."""

    @property
    def budget_s(self) -> float:
        """How long a wait spins before it blocks (0: it blocks at once)."""
        return SPIN_BUDGET_S if self.spin else 0.0

    def describe(self) -> str:
        """One line: how the waits go, and why."""
        how = "spin, then block, while a core is free" if self.spin else "block"
        why = (
            f"{self.processes} process(es) on {self.cores} cores"
            if self.mode == "auto"
            else f"--lockstep-spin {self.mode}"
        )
        return f"lockstep waits: {how} ({why})"

    def as_metrics(self, counters: dict[str, int] | None) -> dict[str, Any]:
        """metrics.json ``ticks.spin``: the choice, and the manager's counters when it spun."""
        return {
            "spin": self.spin,
            "mode": self.mode,
            "processes": self.processes,
            "cores": self.cores,
            "budget_us": round(self.budget_s * 1e6, 1),
            **(counters or {}),
        }


def run_processes(
    scenario: Scenario, opt: RunOptions, groups: Sequence[Sequence[int]], traffic_host: int | None
) -> int:
    """The busy processes of a run: the manager, one per vehicle group, the traffic source
    unless a host flies it, and the rows child
    (:func:`~mavform.outputs.rows_process.wants_rows_process`)."""
    rows = wants_rows_process(opt.rows_process, len(scenario.sysids))
    traffic = bool(scenario.obstacles) and traffic_host is None
    return 1 + len(groups) + int(traffic) + int(rows)


def choose_spin(opt: RunOptions, processes: int, cores: int) -> SpinChoice:
    """Whether the run's lockstep waits spin before blocking (``opt.lockstep_spin``).

    ``auto`` (the default) spins when the run's busy processes fit the cores: then
    each side, while it waits, holds a core nobody of the run needs. Beyond (two
    hosts and the manager on two cores, 65 UAVs and more by default) a spinner
    would hold the core a host steps on, so the waits block. Real time never
    spins (it waits on its own clock).
    """
    mode = opt.lockstep_spin
    if not opt.lockstep or mode == "off":
        spin = False
    elif mode == "on":
        spin = True
    else:
        spin = processes <= cores
    return SpinChoice(spin, mode, processes, cores)


def vehicle_groups(
    sysids: Sequence[int],
    vehicles_per_process: int,
    dialects: Mapping[int, str] | None = None,
) -> list[list[int]]:
    """``sysids`` cut into processes of ``vehicles_per_process`` (0 = all in one).

    A process hosts one dialect: with ``dialects`` (sysid -> dialect) the
    vehicles of each dialect are cut apart, each dialect in order of its first vehicle.
    """
    if vehicles_per_process < 0:
        raise RunError("--vehicles-per-process must be >= 0 (0 = all in one process)")
    by_dialect: dict[str, list[int]] = {}
    for sysid in sysids:
        by_dialect.setdefault((dialects or {}).get(sysid, "px4"), []).append(sysid)
    groups: list[list[int]] = []
    for members in by_dialect.values():
        k = len(members) if vehicles_per_process == 0 else vehicles_per_process
        k = max(k, 1)
        groups += [list(members[i : i + k]) for i in range(0, len(members), k)]
    return groups


def open_files_needed(scenario: Scenario, opt: RunOptions, groups: Sequence[Sequence[int]]) -> int:
    """Descriptors the run's processes need at most: the manager's (a socket and a tlog per
    UAV) or its largest host's (a socket per UAV), with :data:`SPARE_FILES` beside."""
    n = len(scenario.sysids)
    tlogs = sum(1 for s in scenario.sysids if wants_tlog(opt.tlogs, s))
    manager = n + tlogs + 2 * len(groups)  # a pipe and a log file per host process
    host = max((len(g) for g in groups), default=0)
    return max(manager, host) + SPARE_FILES


def check_open_files(scenario: Scenario, opt: RunOptions, groups: Sequence[Sequence[int]]) -> None:
    """Raise the open-file limit to what the run needs (its processes inherit it), or refuse
    in one line before anything starts (:mod:`mavlayer.open_files`)."""
    wanted = open_files_needed(scenario, opt, groups)
    got = raise_open_files(wanted)
    if got < wanted:
        hard = open_files_limit()[1]
        raise RunError(
            f"{len(scenario.sysids)} UAVs need about {wanted} open files (a socket and a tlog "
            f"each), and the hard limit allows {hard} (ulimit -Hn): raise it, or fly fewer "
            "UAVs or fewer tlogs (--tlogs, --no-tlogs)"
        )


def plan_layout(scenario: Scenario, opt: RunOptions) -> Layout:
    """The run's :class:`Layout`: ``opt.vehicles_per_process``, or chosen when None.

    ``respawn_lost`` needs one vehicle per process, so that is what is chosen then.
    Vehicles reached by ``connect`` or ``attach`` are not started, nor counted.
    """
    if opt.attach is not None:
        return Layout(1, 0, 0, False, cpu_cores())
    connected = vehicle_endpoints(scenario, opt.connect, opt.allow_remote)
    started = [s for s in scenario.sysids if s not in connected]
    layout = run_layout(len(started), opt)
    groups = vehicle_groups(
        started, layout.vehicles_per_process, vehicle_dialects(scenario, opt.autopilot)
    )
    return dataclasses.replace(layout, hosts=len(groups))


def run_layout(n_vehicles: int, opt: RunOptions) -> Layout:
    """The :class:`Layout` of ``n_vehicles`` started UAVs before dialects cut it further."""
    cores = cpu_cores()
    if opt.vehicles_per_process is not None:
        k, chosen = opt.vehicles_per_process, False
    elif opt.respawn_lost:
        k, chosen = 1, True
    else:
        exact = opt.lockstep and not opt.pipeline
        k, chosen = choose_vehicles_per_process(n_vehicles, cores, exact_loop=exact), True
    per = n_vehicles if k == 0 else max(k, 1)
    hosts = -(-n_vehicles // per) if n_vehicles else 0
    return Layout(k, hosts, n_vehicles, chosen, cores)


def vehicle_dialects(scenario: Scenario, autopilot: str | None) -> dict[int, str]:
    """The dialect of every vehicle the run starts: ``--autopilot``, the scenario's, or px4."""
    return {s: autopilot or scenario.autopilot_of(s) or "px4" for s in scenario.sysids}


def traffic_tracks(scenario: Scenario) -> tuple[launch.TrafficTrack, ...]:
    """The scenario's obstacles as the traffic source's tracks."""
    return tuple(
        launch.TrafficTrack(
            ob.north_m,
            ob.east_m,
            ob.north_mps,
            ob.east_mps,
            0.0,
            ob.icao_address,
            ob.reported_from_s,
        )
        for ob in scenario.obstacles
    )


def traffic_argv(
    scenario: Scenario,
    lockstep: bool,
    signing_key_file: Path | None = None,
    idle_timeout_s: float | None = None,
) -> list[str]:
    """The traffic source's command line for the scenario's obstacles.

    ``idle_timeout_s``: the run's orphan timeout, so that a source whose manager
    died ends as its vehicles do (None: the source's default, 30 s in lockstep and
    never in real time).
    """
    description = launch.TrafficLaunch(
        tracks=traffic_tracks(scenario),
        home=_home(scenario),
        listen=("127.0.0.1", 0),
        lockstep=lockstep,
        idle_timeout_s=idle_timeout_s,
        signing_key_file=signing_key_file,
    )
    return launch.traffic_argv(description)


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


def parse_connect(spec: str) -> tuple[int, str]:
    """Parse ``SYSID=URL`` (``--connect``; the URL is checked by :func:`vehicle_endpoints`)."""
    sysid_text, sep, url = spec.partition("=")
    try:
        sysid = int(sysid_text)
    except ValueError:
        raise RunError(f"--connect {spec!r}: expected SYSID=URL") from None
    if not sep or not url or not 1 <= sysid <= 250:
        raise RunError(f"--connect {spec!r}: expected SYSID=URL")
    return sysid, url


def parse_gcs_out(spec: str) -> tuple[str, int]:
    """Parse ``HOST:PORT`` (``--gcs-out``)."""
    host, colon, port_text = spec.rpartition(":")
    try:
        port = int(port_text)
    except ValueError:
        raise RunError(f"--gcs-out {spec!r}: expected HOST:PORT") from None
    if not colon or not host or not 0 < port < 65536:
        raise RunError(f"--gcs-out {spec!r}: expected HOST:PORT")
    return host, port


def vehicle_endpoints(
    scenario: Scenario, connect: Sequence[tuple[int, str]], allow_remote: bool = False
) -> dict[int, LinkEndpoint]:
    """Where each vehicle that the run does not start is reached: the scenario's ``connect``,
    then ``--connect`` (which wins)."""
    urls = {s: u for s in scenario.sysids if (u := scenario.connect_of(s)) is not None}
    for sysid, url in connect:
        if sysid not in scenario.sysids:
            raise RunError(f"--connect: no vehicle {sysid} in {scenario.name}")
        urls[sysid] = url
    try:
        return {s: parse_endpoint(u, allow_remote=allow_remote) for s, u in urls.items()}
    except EndpointError as exc:
        raise RunError(str(exc)) from exc


def run_scenario(
    scenario: Scenario,
    out_dir: Path,
    options: RunOptions | None = None,
    *,
    bus: Bus | None = None,
    filter_factory: FilterFactory | None = None,
    handle: RunHandle | None = None,
    should_stop: Callable[[], bool] = lambda: False,
    clock: HostClock = SYSTEM_CLOCK,
    announce: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Fly ``scenario`` end to end over MAVLink/UDP and return its metrics (metrics.json).

    ``announce`` is told the layout line (:meth:`Layout.describe`) once the run's
    inputs are checked, just before the vehicles start (``mavform run`` prints it).

    ``options`` (default :class:`RunOptions`) say how; ``bus`` publishes the
    fleet, ``filter_factory`` impairs every link, ``handle`` collects the
    processes started (a caller's SIGINT handler can reach them) and
    ``should_stop()`` ends the flight early. ``clock`` is the host's: step
    timeouts, process deadlines, the wall time in metrics.json and the real-time
    tlog stamps. ``options.attach`` flies vehicles that are already running, in
    real time only; ``options.respawn_lost`` needs one vehicle per process.
    """
    opt = options if options is not None else RunOptions()
    if opt.ardupilot_sitl is not None:
        return _run_with_sitl(
            scenario, out_dir, opt, bus=bus, handle=handle, should_stop=should_stop, clock=clock
        )
    dialects = vehicle_dialects(scenario, opt.autopilot)
    connected = vehicle_endpoints(scenario, opt.connect, opt.allow_remote)
    started = [s for s in scenario.sysids if s not in connected]
    layout = plan_layout(scenario, opt)
    groups = vehicle_groups(started, layout.vehicles_per_process, dialects)
    if opt.respawn_lost and any(len(g) > 1 for g in groups):
        raise RunError(
            "--respawn-lost needs --vehicles-per-process 1 (a respawn restarts one vehicle's "
            "process; a host process carries several)"
        )
    check_open_files(scenario, opt, groups)
    attach = dict(opt.attach) if opt.attach is not None else None
    if attach is not None:
        if opt.lockstep:
            raise RunError("--attach needs --realtime (running vehicles keep their own clock)")
        missing = set(scenario.sysids) - set(attach)
        if missing:
            raise RunError(f"--attach: no endpoint for vehicles {sorted(missing)}")
    key = load_signing_key(opt.signing_key_file)
    scenario = scenario.with_avoidance(opt.avoidance).with_mrac(opt.ftc)
    if opt.avoidance_law is not None:
        scenario = scenario.with_law(opt.avoidance_law)
    if opt.airframe is not None:
        scenario = scenario.with_airframe(opt.airframe)
    check_airframes(scenario)
    prepare_out_dir(out_dir, opt.force)
    if announce is not None and attach is None and started:
        announce(layout.describe())
    handle = handle if handle is not None else RunHandle()
    if bus is not None and opt.bus_wait_s > 0.0 and not bus.wait_subscribers(opt.bus_wait_s):
        log.warning("no bus subscriber after %.1f s; starting anyway", opt.bus_wait_s)
    start_wall = clock.monotonic_s()
    config_file = out_dir / "vehicle-config.toml"
    config_file.write_text(vehicle_config_toml(scenario), encoding="utf-8")

    # Hosts of several UAVs that the run starts talk to it over their host channel
    # (docs/lockstep.md): in lockstep one datagram a tick each way instead of one per UAV
    # socket, in real time one a step from the host and one a tick to it.
    use_channel = opt.host_channel and attach is None and not opt.respawn_lost
    # In lockstep the obstacles fly in the first host stepped over a channel, if any (one
    # process and a datagram each way per traffic step fewer); else in a traffic source of
    # their own (in real time always: it keeps the wall clock itself).
    traffic_host: int | None = None
    if scenario.obstacles and use_channel and opt.lockstep:
        traffic_host = next((k for k, g in enumerate(groups) if len(g) > 1), None)
    spin = choose_spin(
        opt,
        processes=run_processes(scenario, opt, groups, traffic_host) if attach is None else 1,
        cores=cpu_cores(),
    )
    if announce is not None and attach is None and started and opt.lockstep:
        announce(spin.describe())
    spin_us = spin.budget_s * 1e6

    def argv_for(sysid: int, port: int = 0, start: StartState | None = None) -> list[str]:
        return vehicle_argv(
            scenario,
            sysid,
            opt.lockstep,
            opt.vehicle_command,
            opt.ftc,
            port=port,
            start=start,
            signing_key_file=opt.signing_key_file,
            orphan_timeout_s=opt.orphan_timeout_s,
            config_file=config_file,
            autopilot=dialects[sysid],
            spin_us=spin_us,
        )

    host_channels: list[HostChannel] = []
    try:
        commands: list[tuple[str, Sequence[str]]] = []
        counts: list[int] = []
        channel_flags: list[bool] = []
        traffic_flags: list[bool] = []
        if attach is None:
            for k, group in enumerate(groups):
                channel_flags.append(use_channel and len(group) > 1)
                traffic_flags.append(k == traffic_host)
                if len(group) == 1:
                    commands.append((f"vehicle-{group[0]}", argv_for(group[0])))
                else:
                    name = host_name(group)
                    argv = host_argv(
                        scenario,
                        group,
                        opt.lockstep,
                        opt.vehicle_command,
                        opt.ftc,
                        signing_key_file=opt.signing_key_file,
                        orphan_timeout_s=opt.orphan_timeout_s,
                        config_file=config_file,
                        autopilot=dialects[group[0]],
                        channel=channel_flags[-1],
                        traffic=traffic_flags[-1],
                        spin_us=spin_us,
                    )
                    commands.append((name, argv))
                counts.append(len(group))
        if scenario.obstacles and traffic_host is None:
            argv = traffic_argv(scenario, opt.lockstep, opt.signing_key_file, opt.orphan_timeout_s)
            commands.append(("traffic", argv))
            counts.append(1)
            channel_flags.append(False)
            traffic_flags.append(False)
        spawn_start = clock.monotonic_s()
        procs = start_processes(
            commands,
            out_dir,
            handle,
            opt.startup_timeout_s,
            counts,
            clock=clock,
            while_starting=lambda: _import_ground_side(opt.make_plots, scenario, opt.lockstep),
            channels=channel_flags,
            traffic=traffic_flags,
        )
        from mavform.running.manager import Manager, ManagerConfig
        from mavform.running.respawn import Respawner

        log.info(
            "processes started: %.3f s wall for %d", clock.monotonic_s() - spawn_start, len(procs)
        )
        vehicle_procs: dict[int, Process] = {}
        vehicles: dict[int, tuple[str, int] | LinkEndpoint] = {}
        if attach is None:
            for group, proc in zip(groups, procs, strict=False):
                for sysid, endpoint in zip(group, proc.endpoints, strict=True):
                    vehicle_procs[sysid] = proc
                    vehicles[sysid] = endpoint
            vehicles.update(connected)
            vehicles = {s: vehicles[s] for s in scenario.sysids}
        else:
            vehicles = {sysid: attach[sysid] for sysid in scenario.sysids}
        traffic_proc = procs[-1] if traffic_host is None else procs[traffic_host]
        write_processes(out_dir, _process_entries(vehicle_procs, vehicles, traffic_proc, scenario))
        links: dict[int, tuple[str, int] | LinkEndpoint | DatagramTransport] = dict(vehicles)
        # The traffic source's own socket, or (below) its blocks on its host's channel.
        traffic: tuple[str, int] | DatagramTransport | None = None
        if scenario.obstacles and traffic_host is None:
            traffic = (traffic_proc.host, traffic_proc.port)
        if attach is None:
            for k, (group, proc) in enumerate(zip(groups, procs, strict=False)):
                if proc.channel is not None:
                    carried = (*group, TRAFFIC_SYSID) if k == traffic_host else tuple(group)
                    channel = HostChannel(proc.channel[0], proc.channel[1], carried)
                    host_channels.append(channel)
                    for sysid in group:
                        links[sysid] = channel.transport(sysid)
                    if k == traffic_host:
                        traffic = channel.transport(TRAFFIC_SYSID)
        router = _open_router(opt) if opt.gcs_out else None
        respawner = Respawner(
            vehicle_procs,
            handle,
            out_dir,
            argv_for,
            enabled=opt.respawn_lost,
            startup_timeout_s=opt.startup_timeout_s,
            clock=clock,
        )
        manager = Manager(
            scenario,
            links,
            out_dir,
            traffic=traffic,
            config=ManagerConfig(
                lockstep=opt.lockstep,
                pipeline=opt.pipeline,
                profile=opt.profile,
                avoidance=opt.avoidance,
                ftc=opt.ftc,
                duration_s=opt.duration_s,
                tick_hz=scenario.outer_loop.rate_hz,
                publish_hz=min(opt.publish_hz, scenario.outer_loop.rate_hz),
                tlogs=opt.tlogs,
                timeseries_rate_hz=opt.timeseries_rate_hz,
                rows_process=opt.rows_process,
                spin_s=spin.budget_s,
            ),
            bus=bus,
            filter_factory=filter_factory,
            signing_key=key,
            clock=clock,
            dialects=_dialects_told(scenario, opt.autopilot, dialects, set(vehicle_procs)),
            gcs_router=router,
        )
        respawner.manager = manager

        def tick_hook() -> bool:
            if should_stop():
                return True
            respawner.check()
            return False

        loop_start = clock.monotonic_s()
        result = manager.run(tick_hook)
        loop_s = clock.monotonic_s() - loop_start
        log.info("manager loop: %.3f s wall for %d ticks", loop_s, result.ticks)
    finally:
        stop_start = clock.monotonic_s()
        for channel in host_channels:
            channel.close()
        stop_all(handle, clock=clock)
        log.info("processes stopped: %.3f s wall", clock.monotonic_s() - stop_start)
    end = clock.monotonic_s()
    timing = RunTiming(
        setup_s=loop_start - start_wall,
        flight_s=loop_s,
        stop_s=end - stop_start,
        layout=layout,
        lockstep=opt.lockstep,
        host_channel=channel_stats(host_channels, result.ticks),
        barrier_wakeups=result.barrier_wakeups,
        phase_wall_s=result.phase_wall_s,
        pipeline=opt.pipeline and opt.lockstep,
        requests_in_flight=result.requests_in_flight,
        rows_process=result.rows_process,
        spin=spin.as_metrics(result.spin) if opt.lockstep else None,
    )
    return finish_run(
        scenario,
        out_dir,
        result,
        end - start_wall,
        make_plots=opt.make_plots,
        timing=timing,
        clock=clock,
    )


def _run_with_sitl(
    scenario: Scenario,
    out_dir: Path,
    opt: RunOptions,
    *,
    bus: Bus | None,
    handle: RunHandle | None,
    should_stop: Callable[[], bool],
    clock: HostClock,
) -> dict[str, Any]:
    """:func:`run_scenario` with ArduPlane SITL instances as the UAVs (``--ardupilot-sitl``).

    One instance per UAV (:mod:`mavform.running.ardupilot_sitl`), each flown up
    to GUIDED at its start point; then the manager flies the formation in the
    ArduPlane dialect, paced by the vehicles' clocks; the traffic source is a
    lockstep participant stepped at fleet time. Every instance is stopped and
    its directory removed at the end.
    """
    from mavform.running.ardupilot_sitl import (
        SitlInstance,
        SitlOptions,
        SpeedupGovernor,
        check_binary,
        fly_up,
        remove_workdirs,
        start_instances,
    )
    from mavform.running.manager import Manager, ManagerConfig

    assert opt.ardupilot_sitl is not None
    sitl = SitlOptions(
        opt.ardupilot_sitl,
        speedup=opt.sitl_speedup,
        preflight_speedup=opt.sitl_preflight_speedup,
    )
    check_binary(sitl)
    if opt.connect or opt.attach:
        raise RunError("--ardupilot-sitl starts every UAV itself (no --connect/--attach)")
    prepare_out_dir(out_dir, opt.force)
    handle = handle if handle is not None else RunHandle()
    scenario = scenario.with_avoidance(opt.avoidance)
    if opt.avoidance_law is not None:
        scenario = scenario.with_law(opt.avoidance_law)
    start_wall = clock.monotonic_s()
    instances: dict[int, SitlInstance] = {}
    try:
        procs: list[Process] = []
        if scenario.obstacles:
            argv = traffic_argv(scenario, True, None)
            procs = start_processes(
                [("traffic", argv)], out_dir, handle, opt.startup_timeout_s, [1], clock=clock
            )
        instances = start_instances(scenario, scenario.sysids, sitl, out_dir, handle)
        entries: list[dict[str, object]] = [
            {
                "name": inst.process.name,
                "sysid": sid,
                "pid": inst.process.popen.pid,
                "host": "127.0.0.1",
                "port": inst.port,
            }
            for sid, inst in instances.items()
        ]
        entries += [
            {"name": p.name, "sysid": None, "pid": p.popen.pid, "host": p.host, "port": p.port}
            for p in procs
        ]
        write_processes(out_dir, entries)
        links = fly_up(instances, scenario, sitl, clock=clock)
        router = _open_router(opt) if opt.gcs_out else None
        manager = Manager(
            scenario,
            dict(links),
            out_dir,
            traffic=(procs[0].host, procs[0].port) if procs else None,
            config=ManagerConfig(
                lockstep=False,
                vehicle_clock=True,
                hand_back=True,
                profile="attitude",
                avoidance=opt.avoidance,
                duration_s=opt.duration_s,
                tick_hz=scenario.outer_loop.rate_hz,
                publish_hz=min(opt.publish_hz, scenario.outer_loop.rate_hz),
            ),
            bus=bus,
            clock=clock,
            dialects=dict.fromkeys(scenario.sysids, "ardupilot"),
            gcs_router=router,
            clock_governor=SpeedupGovernor(sitl.speedup),
        )
        result = manager.run(should_stop)
    finally:
        stop_all(handle, timeout_s=5.0, clock=clock)
        remove_workdirs(instances)
    wall = clock.monotonic_s() - start_wall
    return finish_run(scenario, out_dir, result, wall, make_plots=opt.make_plots)


def _open_router(opt: RunOptions) -> GcsRouter:
    """The fleet's GCS port for ``--gcs-out`` (loopback unless remote addresses are allowed)."""
    for host, port in opt.gcs_out:
        if not opt.allow_remote and not (host.startswith("127.") or host == "localhost"):
            raise RunError(f"--gcs-out {host}:{port}: not loopback (add --allow-remote)")
    bind = ("0.0.0.0" if opt.allow_remote else "127.0.0.1", 0)
    try:
        router = GcsRouter(opt.gcs_out, bind=bind)
    except RouterError as exc:
        raise RunError(str(exc)) from exc
    outs = ", ".join(f"{h}:{p}" for h, p in opt.gcs_out)
    log.warning("GCS port %s:%d -> %s", router.address[0], router.address[1], outs)
    return router


def _dialects_told(
    scenario: Scenario, autopilot: str | None, started: Mapping[int, str], ours: set[int]
) -> dict[int, str]:
    """What the manager is told: the dialect of every vehicle it started; for the others
    the one ``--autopilot`` or the scenario names (the rest: from their HEARTBEAT)."""
    named = {s: autopilot or scenario.autopilot_of(s) for s in scenario.sysids}
    told = {s: d for s, d in named.items() if d is not None}
    told.update({s: started[s] for s in ours})
    return told


def _process_entries(
    vehicle_procs: Mapping[int, Process],
    vehicles: Mapping[int, tuple[str, int] | LinkEndpoint],
    traffic: Process,
    scenario: Scenario,
) -> list[dict[str, object]]:
    """``processes.json`` rows: every vehicle's process and endpoint, then the traffic source
    (its own process, or the vehicle host that flies it: ``"name": "traffic"`` either way)."""
    entries: list[dict[str, object]] = []
    for sysid, p in vehicle_procs.items():
        where = vehicles[sysid]
        assert not isinstance(where, LinkEndpoint)  # the run's own vehicles are on UDP
        entries.append(
            {"name": p.name, "sysid": sysid, "pid": p.popen.pid, "host": where[0], "port": where[1]}
        )
    if scenario.obstacles:
        host, port = traffic.traffic or (traffic.host, traffic.port)
        pid = traffic.popen.pid
        entries.append({"name": "traffic", "sysid": None, "pid": pid, "host": host, "port": port})
    return entries


@dataclasses.dataclass(frozen=True)
class RunTiming:
    """Where a run's wall time went before its outputs (metrics.json ``timing_s``)."""

    setup_s: float
    """Start of the run to the first tick: processes started, links opened."""
    flight_s: float
    """The manager's loop (the flight itself)."""
    stop_s: float
    """Stopping every process."""
    layout: Layout | None = None
    """How the vehicles were hosted."""
    lockstep: bool = True
    """The clock of the run (what the tick figures mean)."""
    host_channel: dict[str, Any] | None = None
    """Lockstep: what the host channels carried (:func:`channel_stats`)."""
    barrier_wakeups: int = 0
    """Lockstep: the step barrier's wake-ups over the run."""
    phase_wall_s: dict[str, float] = dataclasses.field(default_factory=dict)
    """Lockstep: wall time in each phase of the ticks, summed (metrics.json ``phases_ms``)."""
    pipeline: bool = False
    """Lockstep: pipelined (the setpoints flown one tick later, ``--pipeline``)."""
    requests_in_flight: int = 1
    """Lockstep: step requests out at once."""
    rows_process: bool = False
    """timeseries.csv's rows were formatted by a child process (metrics.json ``outputs``)."""
    spin: dict[str, Any] | None = None
    """Lockstep: how the waits went (metrics.json ``ticks.spin``, :meth:`SpinChoice.as_metrics`)."""


def channel_stats(channels: Sequence[HostChannel], ticks: int) -> dict[str, Any]:
    """metrics.json ``host_channel``: the hosts stepped over a host channel, what it carried.

    ``hosts`` 0 when every vehicle was stepped over its own socket (real time,
    one UAV per host, ``--no-host-channel``, ``--respawn-lost``); ``traffic``:
    the obstacles were flown by a host and stepped over its channel.
    """
    totals: dict[str, int] = {}
    for channel in channels:
        for name, value in channel.counters.as_dict().items():
            totals[name] = totals.get(name, 0) + value
    per_tick = max(1, ticks)
    return {
        "hosts": len(channels),
        "vehicles": sum(sum(1 for s in c.sysids if s != TRAFFIC_SYSID) for c in channels),
        "traffic": any(TRAFFIC_SYSID in c.sysids for c in channels),
        **totals,
        "tx_datagrams_per_tick": round(totals.get("tx_datagrams", 0) / per_tick, 3),
        "rx_datagrams_per_tick": round(totals.get("rx_datagrams", 0) / per_tick, 3),
    }


def tick_stats(tick_wall_s: Sequence[float], *, lockstep: bool, skipped: int = 0) -> dict[str, Any]:
    """metrics.json ``ticks``: lockstep tick durations, or real-time lateness, in ms.

    ``late_ticks`` (real time) counts ticks that started more than 50 ms (one
    default tick) late: the manager fell behind the wall clock. ``skipped_ticks``
    (real time) those it did not fly at all, more than ``max_lag_s`` behind.
    """
    values = sorted(1000.0 * v for v in tick_wall_s)
    if not values:
        return {"what": "none"}
    out: dict[str, Any] = {
        "what": "tick wall duration" if lockstep else "tick lateness",
        "count": len(values),
        "mean_ms": round(sum(values) / len(values), 3),
        "p50_ms": _percentile(values, 0.5),
        "p99_ms": _percentile(values, 0.99),
        "max_ms": round(values[-1], 3),
    }
    if not lockstep:
        out["late_ticks"] = sum(1 for v in values if v > 50.0)
        out["skipped_ticks"] = skipped
    return out


def state_age_stats(state_age_s: Sequence[float]) -> dict[str, float]:
    """metrics.json ``ticks.state_age_ms`` (real time): how old the oldest live state a tick
    flew on was, at the tick's time, in ms: p50, p99, max. Telemetry at 20 Hz makes it 0 to
    about 50 ms plus the link's latency; more is stale telemetry, or vehicle clocks mapped
    wrong (docs/lockstep.md)."""
    values = sorted(1000.0 * v for v in state_age_s)
    return {
        "p50": _percentile(values, 0.5),
        "p99": _percentile(values, 0.99),
        "max": round(values[-1], 3),
    }


def _percentile(values: Sequence[float], q: float) -> float:
    """The ``q`` quantile of sorted ``values`` (the lower of two neighbours), 3 decimals."""
    return round(values[min(len(values) - 1, int(q * (len(values) - 1)))], 3)


def phases_ms(phase_wall_s: Mapping[str, float], ticks: int) -> dict[str, float]:
    """metrics.json ``ticks.phases_ms``: the mean wall time of each part of a lockstep tick.

    ``request`` (step requests out), ``records`` (the last tick's rows, tlogs and bus
    publishing, while the vehicles step), ``blocked`` (in ``poll``, waiting for the
    vehicles' "done"), ``reading`` (reading and decoding their telemetry), ``tick`` (the
    law and the setpoints). They add up to the ticks' mean duration (each part runs
    from one clock read to the next); where the time of a tick goes (docs/scale.md).
    """
    per_tick = max(1, ticks)
    return {name: round(1000.0 * s / per_tick, 3) for name, s in phase_wall_s.items()}


def finish_run(
    scenario: Scenario,
    out_dir: Path,
    result: ManagerResult,
    wall: float,
    *,
    make_plots: bool = True,
    timing: RunTiming | None = None,
    clock: HostClock = SYSTEM_CLOCK,
) -> dict[str, Any]:
    """metrics.json and plots from the time series on disk.

    With ``timing`` metrics.json also says where the wall time went
    (``timing_s``: setup, flight, stop, metrics, plots), the flight loop's
    real-time factor and the layout; it is then written again after the plots
    so that their time is in it.

    The cyclic garbage collector is paused meanwhile: the rows read back are
    tens of thousands of acyclic dicts, and a process holding few long-lived
    objects (scipy is not imported: :mod:`mavlayer.precomputed`) ran full
    collections through them, 0.1 s of paper-s1's 0.25 s of metrics.
    """
    paused = gc.isenabled()
    gc.disable()
    try:
        return _finish_run(scenario, out_dir, result, wall, make_plots, timing, clock)
    finally:
        if paused:
            gc.enable()


def _finish_run(
    scenario: Scenario,
    out_dir: Path,
    result: ManagerResult,
    wall: float,
    make_plots: bool,
    timing: RunTiming | None,
    clock: HostClock,
) -> dict[str, Any]:
    outputs_start = clock.monotonic_s()
    # The file as columns, only those the metrics (and figures) read: at 250 UAVs a third
    # of the memory and of the time of a dict per row (docs/scale-history.md).
    names = set(metrics_mod.COLUMNS_READ)
    if make_plots:
        from mavform.outputs import plots as plots_mod

        names.update(plots_mod.COLUMNS_READ)
    rows = read_timeseries_columns(out_dir / "timeseries.csv", names)
    if not rows:
        raise RunError("the run produced no telemetry (did the vehicles answer?)")
    crashed = [
        int(e["sysid"])  # type: ignore[call-overload]
        for e in result.events
        if e.get("event") == "crashed" and e.get("sysid") is not None
    ]
    metrics = metrics_mod.compute_metrics(
        rows, scenario, wall_s=wall, vehicles_lost=result.vehicles_lost, crashed=crashed
    )
    metrics_s = clock.monotonic_s() - outputs_start
    if timing is not None:
        metrics["flight_realtime_factor"] = (
            result.time_s / timing.flight_s if timing.flight_s > 0.0 else None
        )
        metrics["timing_s"] = {
            "setup": round(timing.setup_s, 4),
            "flight": round(timing.flight_s, 4),
            "stop": round(timing.stop_s, 4),
            "metrics": round(metrics_s, 4),
            "plots": None,
        }
        if timing.layout is not None:
            metrics["layout"] = dataclasses.asdict(timing.layout)
        metrics["outputs"] = {"rows_process": timing.rows_process}
        metrics["ticks"] = tick_stats(
            result.tick_wall_s, lockstep=timing.lockstep, skipped=result.ticks_skipped
        )
        if result.state_age_s:
            metrics["ticks"]["state_age_ms"] = state_age_stats(result.state_age_s)
        if timing.lockstep:
            metrics["ticks"]["barrier_wakeups_per_tick"] = round(
                timing.barrier_wakeups / max(1, result.ticks), 3
            )
            metrics["ticks"]["phases_ms"] = phases_ms(timing.phase_wall_s, result.ticks)
            metrics["ticks"]["pipeline"] = timing.pipeline
            metrics["ticks"]["requests_in_flight"] = timing.requests_in_flight
            if timing.spin is not None:
                metrics["ticks"]["spin"] = timing.spin
        metrics["host_channel"] = timing.host_channel
    write_json(out_dir / "metrics.json", metrics)
    if make_plots:
        plots_start = clock.monotonic_s()
        # matplotlib is imported after the vehicles started (runner._import_ground_side
        # imports it while they start when plotting), never before them.
        from mavform.outputs import plots

        slots = {f.sysid: (f.slot.forward_m, f.slot.lateral_m) for f in scenario.followers}
        end = float(metrics.get("duration_s") or 0.0)
        tracks = [[ob.position_m(t * end / 50.0) for t in range(51)] for ob in scenario.obstacles]
        plots.write_plots(
            rows,
            out_dir,
            slots=slots,
            obstacle_tracks=tracks,
            title=scenario.name,
            d_min_m=scenario.avoidance.d_min_m,
        )
        if timing is not None:
            metrics["timing_s"]["plots"] = round(clock.monotonic_s() - plots_start, 4)
            write_json(out_dir / "metrics.json", metrics)
    return metrics
