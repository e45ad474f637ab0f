"""Typed launch descriptions of the vehicle-side processes, and their command lines.

One place builds a ``sim-vehicle`` or traffic-source command line:
:func:`vehicle_argv` from a :class:`VehicleLaunch`, :func:`traffic_argv` from
a :class:`TrafficLaunch`. The parsers are the processes' own
(:func:`sim_vehicle.cli.parse_launch`, :func:`sim_vehicle.traffic.parse_launch`),
which give back the same description, so a launch survives the round trip
through its argv exactly (``tests/unit/test_launch.py``). Floats are written
with ``repr`` (exact), and every value that may start with ``-`` (a southern
home, a south-west obstacle) as ``--flag=value`` so that it cannot read as
an option. Only a signing key file's *path* ever enters an argv (visible in
``ps``), never the key.
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from mavlayer.errors import MavformError
from mavlayer.geodesy import Home
from mavlayer.profile import ACTUATOR_NAMES, LOCKSTEP_WAIT_S
from mavlayer.udp import Address

DEFAULT_HOME = Home(47.397742, 8.545594, 488.0)
"""PX4 SITL's default home (Zurich): lat deg, lon deg, alt m AMSL."""
DEFAULT_LISTEN: Address = ("127.0.0.1", 0)
"""Where a process binds unless told: loopback, a free port (read back from its stdout)."""


def sim_vehicle_command() -> list[str]:
    """The ``sim-vehicle`` program of this interpreter's environment.

    The script installed beside ``sys.executable``, else ``python -m sim_vehicle.cli``;
    never whatever ``sim-vehicle`` comes first on ``PATH``: a venv's ``mavform``
    run by its path without activating the venv found another installation's
    script (a pyenv shim) and every vehicle failed to start.
    """
    exe = Path(sys.executable).with_name("sim-vehicle")
    if exe.is_file() and os.access(exe, os.X_OK):
        return [str(exe)]
    return [sys.executable, "-m", "sim_vehicle.cli"]


def traffic_command() -> list[str]:
    """The traffic-source program, ``python -m sim_vehicle.traffic``."""
    return [sys.executable, "-m", "sim_vehicle.traffic"]


@dataclass(frozen=True)
class VehicleStart:
    """One hosted vehicle, where it starts and on what:
    ``SYSID:NORTH,EAST,HEADING_DEG[,SPEED][@AIRFRAME]``."""

    sysid: int
    """MAVLink system id, 1..250."""
    north_m: float = 0.0
    """Start north of home, m."""
    east_m: float = 0.0
    """Start east of home, m."""
    heading_deg: float = 0.0
    """Start heading, degrees from north toward east."""
    speed_mps: float | None = None
    """Start airspeed, m/s (None: trim)."""
    airframe: str | None = None
    """Its own airframe, ``linear`` or ``jsbsim:MODEL`` (None: the launch's ``airframe``)."""


@dataclass(frozen=True)
class FaultSpec:
    """A timed stuck-actuator fault (eq 5): ``[SYSID=]ACTUATOR:STUCK_DEG@T_S``."""

    actuator: int
    """0..3 = elevator, throttle, aileron, rudder (mavlayer.profile.ACTUATOR_NAMES)."""
    stuck_deg: float
    """Stuck value, degrees; NaN = the surface's position at injection."""
    at_s: float
    """Simulation time of injection, s."""
    sysid: int | None = None
    """The hosted vehicle it applies to (None: the only one)."""


@dataclass(frozen=True)
class VehicleLaunch:
    """One ``sim-vehicle`` process: the vehicles it hosts and how it runs.

    One vehicle is written with the single-vehicle flags (``--sysid``,
    ``--north``, ...), several with one ``--vehicle`` each on one batched
    fleet.
    """

    vehicles: tuple[VehicleStart, ...]
    """The hosted vehicles, in port-line order (at least one)."""
    home: Home = DEFAULT_HOME
    """Origin of the local NED frame."""
    listen: tuple[Address, ...] = (DEFAULT_LISTEN,)
    """Bind addresses: one for all (port 0), or one per vehicle."""
    outs: tuple[Address, ...] = ()
    """GCS addresses to stream to from the start (``--out``)."""
    allow_remote: bool = False
    """Accept non-loopback addresses and peers."""
    lockstep: bool = False
    """Advance only on SYSTEM_TIME step requests (docs/lockstep.md)."""
    ftc: bool = True
    """The MRAC on (False: ``--no-ftc``, the fixed-gain baseline)."""
    signing_key_file: Path | None = None
    """MAVLink 2 signing key file (its path only)."""
    faults: tuple[FaultSpec, ...] = ()
    """Timed faults (``--fault``)."""
    lockstep_wait_s: float = LOCKSTEP_WAIT_S
    """Hosting several: wall time to wait for a silent vehicle's step request, s."""
    spin_us: float = 0.0
    """Lockstep: spin up to this long before blocking while waiting for the next datagram,
    while the machine has a core free (``--spin-us``, :mod:`mavlayer.spin`); 0: block."""
    config_file: Path | None = None
    """A ``--config`` TOML file ([vehicle], [params], [[fault]])."""
    duration_s: float | None = None
    """Stop after this much simulated time, s (None: run until stopped)."""
    orphan_timeout_s: float | None = None
    """Exit after this much wall time without any GCS datagram, s (None: never)."""
    verbose: int = 0
    """Log verbosity (``-v`` count)."""
    airframe: str | None = None
    """Airframe of every hosted vehicle without its own (``--airframe``; None: the config
    file's ``airframe``, else ``linear``)."""
    autopilot: str = "px4"
    """The autopilot dialect every hosted vehicle speaks (``px4``, ``ardupilot``)."""
    channel: bool = False
    """Also open the host channel for the run's manager (``--channel``; in lockstep one
    datagram a tick for every hosted vehicle, in real time one a step, docs/lockstep.md)."""
    traffic: tuple[TrafficTrack, ...] = ()
    """With the channel: also fly these obstacles as the traffic source (sysid 254) in this
    process, stepped over the channel (``--traffic``,
    :mod:`sim_vehicle.endpoint.hosted_traffic`)."""


def _float(value: float) -> str:
    return repr(float(value))


def _address(addr: Address) -> str:
    return f"{addr[0]}:{int(addr[1])}"


def _home(home: Home) -> str:
    return f"--home={home.lat_deg!r},{home.lon_deg!r},{home.alt_m!r}"


def fault_arg(fault: FaultSpec) -> str:
    """``[SYSID=]ACTUATOR:STUCK_DEG@T_S`` (``current`` for a NaN stuck value)."""
    stuck = "current" if math.isnan(fault.stuck_deg) else _float(fault.stuck_deg)
    prefix = "" if fault.sysid is None else f"{fault.sysid}="
    return f"{prefix}{ACTUATOR_NAMES[fault.actuator]}:{stuck}@{_float(fault.at_s)}"


def vehicle_arg(start: VehicleStart) -> str:
    """``SYSID:NORTH,EAST,HEADING_DEG[,SPEED][@AIRFRAME]``."""
    text = f"{start.sysid}:{start.north_m!r},{start.east_m!r},{start.heading_deg!r}"
    if start.speed_mps is not None:
        text = f"{text},{start.speed_mps!r}"
    return text if start.airframe is None else f"{text}@{start.airframe}"


def vehicle_argv(launch: VehicleLaunch, command: Sequence[str] | None = None) -> list[str]:
    """The ``sim-vehicle`` command line of ``launch`` (``command``: the program)."""
    if not launch.vehicles:
        raise ValueError("a vehicle launch needs at least one vehicle")
    argv = list(command if command is not None else sim_vehicle_command())
    # One vehicle without its own airframe: the single-vehicle flags; else one --vehicle each.
    single = len(launch.vehicles) == 1 and launch.vehicles[0].airframe is None
    if single:
        argv += ["--sysid", str(launch.vehicles[0].sysid)]
    for addr in launch.listen:
        argv += ["--listen", _address(addr)]
    argv.append(_home(launch.home))
    if single:
        s = launch.vehicles[0]
        argv += [f"--north={s.north_m!r}", f"--east={s.east_m!r}", f"--heading={s.heading_deg!r}"]
        if s.speed_mps is not None:
            argv.append(f"--speed={s.speed_mps!r}")
    else:
        argv += [f"--vehicle={vehicle_arg(s)}" for s in launch.vehicles]
    argv += [f"--out={_address(o)}" for o in launch.outs]
    if launch.airframe is not None:
        argv.append(f"--airframe={launch.airframe}")
    if launch.allow_remote:
        argv.append("--allow-remote")
    if launch.lockstep:
        argv.append("--lockstep")
    if not launch.ftc:
        argv.append("--no-ftc")
    if launch.signing_key_file is not None:
        argv += ["--signing-key-file", str(launch.signing_key_file)]
    if launch.orphan_timeout_s is not None:
        argv += ["--orphan-timeout", _float(launch.orphan_timeout_s)]
    if launch.config_file is not None:
        argv.append(f"--config={launch.config_file}")
    argv += [f"--fault={fault_arg(f)}" for f in launch.faults]
    if launch.lockstep_wait_s != LOCKSTEP_WAIT_S:
        argv.append(f"--lockstep-wait={_float(launch.lockstep_wait_s)}")
    if launch.spin_us > 0.0:
        argv.append(f"--spin-us={_float(launch.spin_us)}")
    if launch.duration_s is not None:
        argv.append(f"--duration={_float(launch.duration_s)}")
    argv += ["-v"] * launch.verbose
    if launch.autopilot != "px4":
        argv.append(f"--autopilot={launch.autopilot}")
    if launch.channel:
        argv.append("--channel")
    argv += [f"--traffic={track_arg(t)}" for t in launch.traffic]
    return argv


class LaunchError(MavformError, ValueError):
    """A launch description that has no command line."""


@dataclass(frozen=True)
class TrafficTrack:
    """One obstacle flying at constant velocity in the scenario's NED frame (``--obstacle``)."""

    north_m: float
    """Position north of home at t = 0, metres."""
    east_m: float
    """Position east of home at t = 0, metres."""
    north_mps: float
    """Velocity north, m/s."""
    east_mps: float
    """Velocity east, m/s."""
    down_m: float = 0.0
    """Height below home, metres (constant)."""
    icao_address: int | None = None
    """24-bit ICAO address (None: the traffic source's ICAO_BASE + index)."""
    reported_from_s: float = 0.0
    """First time it is reported, s (it flies its line from t = 0 regardless; a scenario
    obstacle's ``reported_from_s``: traffic first heard late)."""

    def position_at(self, t_s: float) -> tuple[float, float]:
        """(north_m, east_m) at time ``t_s``."""
        return self.north_m + self.north_mps * t_s, self.east_m + self.east_mps * t_s


DEFAULT_TRAFFIC_RATE_HZ = 5.0
"""ADSB_VEHICLE reports per second of each obstacle."""
DEFAULT_TRAFFIC_IDLE_TIMEOUT_S = 30.0
"""A lockstep traffic source ends after this much wall time without a datagram unless told
otherwise, s (a real-time one runs on unless given an idle timeout)."""


@dataclass(frozen=True)
class TrafficLaunch:
    """One traffic-source process: the obstacles it flies and how it runs."""

    tracks: tuple[TrafficTrack, ...] = ()
    """The obstacles, reported as ICAO_BASE + index unless they carry an address."""
    home: Home = DEFAULT_HOME
    """Origin of the local NED frame."""
    listen: Address = DEFAULT_LISTEN
    """Bind address."""
    rate_hz: float = DEFAULT_TRAFFIC_RATE_HZ
    """ADSB_VEHICLE rate per obstacle, Hz."""
    lockstep: bool = False
    """Advance only on SYSTEM_TIME step requests."""
    idle_timeout_s: float | None = None
    """End after this much wall time without a datagram, s (a manager that started it and
    died leaves no source behind); None: 30 s in lockstep (DEFAULT_TRAFFIC_IDLE_TIMEOUT_S),
    never in real time."""
    duration_s: float | None = None
    """Real time: stop after this long, s (None: run until stopped)."""
    signing_key_file: Path | None = None
    """MAVLink 2 signing key file (its path only)."""


def track_arg(track: TrafficTrack) -> str:
    """``N,E,VN,VE[,DOWN[,ICAO[,FROM_S]]]`` (FROM_S needs an ICAO address)."""
    text = f"{track.north_m!r},{track.east_m!r},{track.north_mps!r},{track.east_mps!r}"
    if track.icao_address is None:
        if track.reported_from_s != 0.0:  # FROM_S is the 7th field, after the address
            raise LaunchError("a track first reported late needs its icao_address")
        return text if track.down_m == 0.0 else f"{text},{track.down_m!r}"
    text = f"{text},{track.down_m!r},{track.icao_address}"
    return text if track.reported_from_s == 0.0 else f"{text},{track.reported_from_s!r}"


def traffic_argv(launch: TrafficLaunch, command: Sequence[str] | None = None) -> list[str]:
    """The traffic source's command line of ``launch`` (``command``: the program)."""
    argv = list(command if command is not None else traffic_command())
    argv += ["--listen", _address(launch.listen), _home(launch.home)]
    argv += [f"--obstacle={track_arg(t)}" for t in launch.tracks]
    if launch.rate_hz != DEFAULT_TRAFFIC_RATE_HZ:
        argv.append(f"--rate-hz={_float(launch.rate_hz)}")
    if launch.lockstep:
        argv.append("--lockstep")
    if launch.idle_timeout_s is not None:
        argv.append(f"--idle-timeout-s={_float(launch.idle_timeout_s)}")
    if launch.duration_s is not None:
        argv.append(f"--duration-s={_float(launch.duration_s)}")
    if launch.signing_key_file is not None:
        argv.append(f"--signing-key-file={launch.signing_key_file}")
    return argv
