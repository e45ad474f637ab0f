"""Simulated vehicles for tests: ``sim-vehicle`` processes on free loopback ports.

:func:`start_vehicle` starts one UAV from typed arguments (a
:class:`sim_vehicle.launch.VehicleLaunch` underneath: position, lockstep or
real time, faults, signing), :func:`start_fleet` a scenario's whole fleet the
way ``mavform run`` does (one process per UAV, or several hosted per
process; the traffic source for its obstacles), and :func:`start_sim_vehicle`
one from raw ``sim-vehicle`` arguments. Every process listens on
``127.0.0.1:0`` and its port is read back from its stdout (bounded wait);
:meth:`SitlVehicle.stop` and :meth:`SitlFleet.stop` terminate, wait (bounded)
and kill.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from mavlayer.clock import wall_s
from mavlayer.geodesy import Home
from mavlayer.profile import ACTUATOR_NAMES
from mavlayer.udp import Address
from sim_vehicle import launch

if TYPE_CHECKING:
    from mavform.running.processes import RunHandle
    from mavform.scenario.loader import Scenario

START_TIMEOUT_S = 15.0
"""Wall time for a vehicle to report its port, s."""
STOP_TIMEOUT_S = 5.0
"""Wall time for a vehicle to exit after SIGTERM before it is killed, s."""


@dataclass
class SitlVehicle:
    """A running ``sim-vehicle`` and the address it listens on."""

    proc: subprocess.Popen[str]
    """The process."""
    sysid: int
    """Its (first) vehicle's system id."""
    address: Address
    """Where it listens (send to it from a client; it answers the sender)."""
    args: tuple[str, ...] = field(default_factory=tuple)
    """Its ``sim-vehicle`` arguments."""

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> int:
        """SIGTERM, wait (bounded), SIGKILL if needed; returns the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=timeout_s)
        return int(self.proc.returncode)

    def stderr_text(self) -> str:
        """stderr after the process ended (empty while it runs)."""
        if self.proc.poll() is None or self.proc.stderr is None:
            return ""
        return self.proc.stderr.read()

    def close(self) -> None:
        """Stop it and close its pipes."""
        self.stop()
        for pipe in (self.proc.stdout, self.proc.stderr):
            if pipe is not None:
                pipe.close()


def start_sim_vehicle(*args: str, timeout_s: float = START_TIMEOUT_S) -> SitlVehicle:
    """Start ``sim-vehicle`` with ``args`` (``--listen 127.0.0.1:0`` unless given)."""
    argv = list(args)
    if "--listen" not in argv:
        argv += ["--listen", "127.0.0.1:0"]
    sysid = int(argv[argv.index("--sysid") + 1]) if "--sysid" in argv else 0
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_vehicle.cli", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    assert proc.stdout is not None
    deadline = wall_s() + timeout_s
    line = ""
    while wall_s() < deadline:
        ready, _, _ = select.select([proc.stdout], [], [], max(0.0, deadline - wall_s()))
        if ready:
            line = proc.stdout.readline()
            break
    if not line.startswith(f"sim-vehicle {sysid} listening on "):
        proc.kill()
        _, err = proc.communicate(timeout=STOP_TIMEOUT_S)
        raise RuntimeError(f"sim-vehicle did not start: {line!r} {err.strip()}")
    host, port = line.rsplit(" ", 1)[1].strip().rsplit(":", 1)
    return SitlVehicle(proc, sysid, (host, int(port)), tuple(argv))


def fault(actuator: str, stuck_deg: float, at_s: float) -> launch.FaultSpec:
    """A timed stuck-actuator fault (eq 5) by actuator name: ``fault("aileron", 20.0, 60.0)``."""
    return launch.FaultSpec(ACTUATOR_NAMES.index(actuator), float(stuck_deg), float(at_s))


def start_vehicle(
    sysid: int = 1,
    *,
    north_m: float = 0.0,
    east_m: float = 0.0,
    heading_deg: float = 0.0,
    speed_mps: float | None = None,
    lockstep: bool = False,
    ftc: bool = True,
    faults: Sequence[launch.FaultSpec] = (),
    signing_key_file: Path | None = None,
    home: Home = launch.DEFAULT_HOME,
    orphan_timeout_s: float | None = None,
    timeout_s: float = START_TIMEOUT_S,
) -> SitlVehicle:
    """One simulated UAV on a free loopback port (its argv from sim_vehicle.launch)."""
    description = launch.VehicleLaunch(
        vehicles=(launch.VehicleStart(sysid, north_m, east_m, heading_deg, speed_mps),),
        home=home,
        lockstep=lockstep,
        ftc=ftc,
        faults=tuple(faults),
        signing_key_file=signing_key_file,
        orphan_timeout_s=orphan_timeout_s,
    )
    argv = launch.vehicle_argv(description, command=[])
    return start_sim_vehicle(*argv, timeout_s=timeout_s)


@dataclass
class SitlFleet:
    """A scenario's vehicles (and traffic source) as ``mavform run`` would start them."""

    scenario: Scenario
    """The scenario they fly."""
    vehicles: dict[int, Address]
    """Each vehicle's endpoint, by sysid."""
    traffic: Address | None
    """The traffic source's endpoint (None: the scenario has no obstacles)."""
    handle: RunHandle
    """The processes (:class:`mavform.running.processes.RunHandle`)."""
    lockstep: bool
    """Whether they wait for step requests."""

    def stop(self) -> None:
        """Stop every process of the fleet (terminate, bounded wait, kill)."""
        from mavform.running.processes import stop_all

        stop_all(self.handle)

    @property
    def pids(self) -> list[int]:
        """PIDs of its processes."""
        return self.handle.pids


def start_fleet(
    scenario: Scenario,
    log_dir: Path,
    *,
    lockstep: bool = True,
    vehicles_per_process: int = 1,
    signing_key_file: Path | None = None,
    traffic: bool = True,
    timeout_s: float = 20.0,
) -> SitlFleet:
    """Start ``scenario``'s vehicles (and its traffic source) on free loopback ports.

    ``log_dir`` receives each process's stderr. The command lines are the
    runner's (:func:`mavform.running.runner.vehicle_argv`, ``host_argv``,
    ``traffic_argv``), so the fleet is the one ``mavform run`` flies; the
    faults of the scenario are not scheduled (the manager injects them), add
    them to a :func:`start_vehicle` instead.
    """
    from mavform.running.processes import RunHandle, start_processes, stop_all
    from mavform.running.runner import host_argv, traffic_argv, vehicle_argv, vehicle_groups
    from mavform.running.vehicles import vehicle_config_toml

    config = log_dir / "vehicle-config.toml"
    config.write_text(vehicle_config_toml(scenario), encoding="utf-8")
    groups = vehicle_groups(scenario.sysids, vehicles_per_process)
    commands: list[tuple[str, Sequence[str]]] = []
    counts: list[int] = []
    for group in groups:
        if len(group) == 1:
            argv = vehicle_argv(
                scenario,
                group[0],
                lockstep,
                signing_key_file=signing_key_file,
                config_file=config,
            )
            commands.append((f"vehicle-{group[0]}", argv))
        else:
            argv = host_argv(
                scenario, group, lockstep, signing_key_file=signing_key_file, config_file=config
            )
            commands.append(("vehicles-" + "-".join(map(str, group)), argv))
        counts.append(len(group))
    with_traffic = traffic and bool(scenario.obstacles)
    if with_traffic:
        commands.append(("traffic", traffic_argv(scenario, lockstep, signing_key_file)))
        counts.append(1)
    handle = RunHandle()
    try:
        procs = start_processes(commands, log_dir, handle, timeout_s, counts)
    except BaseException:
        stop_all(handle)
        raise
    vehicles: dict[int, Address] = {}
    for group, proc in zip(groups, procs, strict=False):
        for sysid, endpoint in zip(group, proc.endpoints, strict=True):
            vehicles[sysid] = endpoint
    traffic_at = (procs[-1].host, procs[-1].port) if with_traffic else None
    return SitlFleet(scenario, vehicles, traffic_at, handle, lockstep)
