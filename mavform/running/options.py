"""How one run is flown: :class:`RunOptions`, one frozen record instead of many parameters.

Built by the command line (``mavform run`` flags, :mod:`mavform.cli.main`), the
demo, the benchmarks and the tests, and handed to
:func:`mavform.running.runner.run_scenario`. The collaborators a run talks to
(a bus, impairment filters, a stop callback) are not options: they are passed
beside it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from mavlayer.errors import MavformError

TlogChoice = bool | frozenset[int]
"""Which vehicles get a ``vehicle-<sysid>.tlog``: True every one, False none, or these sysids."""


@dataclass(frozen=True)
class RunOptions:
    """Every setting of one end-to-end run (defaults: ``mavform run SCENARIO``)."""

    lockstep: bool = True
    """Clock master of the lockstep protocol (False: ``--realtime``, the wall clock)."""
    avoidance: bool = True
    """Semi-rigid avoidance on (eq 9-13; ``--no-avoidance``: off)."""
    avoidance_law: Literal["paper", "protected"] | None = None
    """Which avoidance the built-in law flies (``--avoidance-law``): ``paper`` (eq 9-13
    alone, followers only) or ``protected`` (every UAV, under the look-ahead); None: the
    scenario's ``[avoidance] law`` (protected unless the file says otherwise)."""
    ftc: bool = True
    """Vehicles run the MRAC (``--no-ftc``: the fixed-gain baseline)."""
    profile: Literal["velocity", "attitude"] = "velocity"
    """Setpoint profile of every link (docs/mavlink-profile.md)."""
    force: bool = False
    """Overwrite a non-empty output directory."""
    duration_s: float | None = None
    """Stop after this much simulated time (None: the scenario's duration)."""
    publish_hz: float = 10.0
    """Bus publishing rate, Hz (capped at the manager's tick rate)."""
    bus_wait_s: float = 0.0
    """Wait (bounded) this long for a bus subscriber before the vehicles start."""
    make_plots: bool = True
    """Write the plots after metrics.json."""
    tlogs: TlogChoice = True
    """Write a vehicle-<sysid>.tlog per vehicle (``--no-tlogs``: none; ``--tlogs 1,5-9``:
    these sysids only, :func:`wants_tlog`)."""
    timeseries_rate_hz: float | None = None
    """Rows per second in timeseries.csv (``--timeseries-rate-hz``; None: every tick).
    metrics.json is computed from these rows."""
    rows_process: bool | None = None
    """Format timeseries.csv's rows in a child process (``--rows-process``; None: from
    :data:`~mavform.outputs.rows_process.ROWS_PROCESS_MIN_VEHICLES` UAVs)."""
    startup_timeout_s: float = 20.0
    """Wall time for every started process to report its port(s)."""
    vehicle_command: tuple[str, ...] | None = None
    """The ``sim-vehicle`` program and leading arguments (None: the installed one)."""
    signing_key_file: Path | None = None
    """MAVLink 2 signing key file for every vehicle and the manager (its path only)."""
    orphan_timeout_s: float | None = None
    """Vehicles exit after this much wall time without the manager (None: never)."""
    respawn_lost: bool = False
    """Restart a vehicle whose process died, once lost (one vehicle per process only)."""
    attach: tuple[tuple[int, tuple[str, int]], ...] | None = None
    """(sysid, (host, port)) of every vehicle already running (``--attach``, real time);
    nothing is started for them and nothing of theirs is stopped."""
    host_channel: bool = True
    """Lockstep: talk to each host of several UAVs that the run starts over its host channel,
    one datagram a tick each way (``--no-host-channel``: over each UAV's own socket;
    docs/lockstep.md, "The host channel")."""
    pipeline: bool = False
    """Lockstep: run the law while the vehicles step, the setpoints flown one tick later
    (``--pipeline``; mavform.running.manager.ManagerConfig.pipeline)."""
    lockstep_spin: Literal["auto", "on", "off"] = "auto"
    """Lockstep: the manager and the hosts spin before blocking while they wait for each other
    (``--lockstep-spin``): ``auto`` when the run's busy processes fit the cores
    (mavform.running.runner.choose_spin), ``on`` always, ``off`` never; either way only
    while the machine has a core free (:mod:`mavlayer.spin`)."""
    vehicles_per_process: int | None = None
    """UAVs hosted per ``sim-vehicle`` process (0: all in one; None: chosen from the
    fleet size and the cores, mavform.running.runner.choose_vehicles_per_process)."""
    airframe: str | None = None
    """Every vehicle's airframe, ``linear`` or ``jsbsim:MODEL`` (``--airframe``; None: the
    scenario's, fleet-wide and per vehicle)."""
    connect: tuple[tuple[int, str], ...] = ()
    """(sysid, connection string) of vehicles already running somewhere (``--connect``;
    ``tcpout://``, ``serial://``, ... see mavform.link.endpoints); they are not started.
    A vehicle's ``connect`` in the scenario does the same; these win."""
    gcs_out: tuple[tuple[str, int], ...] = ()
    """GCS addresses (``--gcs-out HOST:PORT``): every vehicle's MAVLink is forwarded there and
    what the GCS sends is routed to the vehicles (mavform.running.gcs_router)."""
    allow_remote: bool = False
    """Allow connection strings to addresses other than loopback (``--allow-remote``)."""
    ardupilot_sitl: Path | None = None
    """Fly the UAVs as real ArduPlane SITL instances of this binary (``--ardupilot-sitl``)
    instead of simulated vehicles: real time on the vehicles' own clocks, ArduPlane dialect."""
    sitl_speedup: float = 1.0
    """ArduPlane SITL's SIM_SPEEDUP while the formation flies (``--speedup``)."""
    sitl_preflight_speedup: float = 10.0
    """... and during take-off and positioning (``--preflight-speedup``)."""
    autopilot: str | None = None
    """Autopilot dialect of every vehicle (``px4``, ``ardupilot``; ``--autopilot``); None:
    each vehicle's ``autopilot`` in the scenario, else px4 for the vehicles the run starts
    and the HEARTBEAT's for vehicles it attaches to."""


class SysidListError(MavformError, ValueError):
    """A list of sysids that cannot be read (``--tlogs``)."""


def parse_sysids(text: str) -> frozenset[int]:
    """``"1,2,10-20"`` as the sysids it names (1..255; ranges inclusive, either order refused).

    Raises :class:`SysidListError` with the offending item for anything else.
    """
    out: set[int] = set()
    for item in text.split(","):
        item = item.strip()
        low_s, dash, high_s = item.partition("-")
        try:
            low = int(low_s)
            high = int(high_s) if dash else low
        except ValueError:
            raise SysidListError(f"not a sysid or a range of sysids: {item!r}") from None
        if not 1 <= low <= high <= 255:
            raise SysidListError(f"sysids are 1-255, a range low to high: {item!r}")
        out.update(range(low, high + 1))
    return frozenset(out)


def wants_tlog(tlogs: TlogChoice, sysid: int) -> bool:
    """Whether vehicle ``sysid`` gets its tlog under ``tlogs`` (:data:`TlogChoice`)."""
    if isinstance(tlogs, bool):
        return tlogs
    return sysid in tlogs
