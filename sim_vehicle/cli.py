"""``sim-vehicle``: simulated fixed-wing UAVs speaking MAVLink 2 over UDP.

Usable alone with MAVProxy, MAVSDK or QGroundControl::

    sim-vehicle --sysid 1 --out 127.0.0.1:14550          # stream to a GCS, as PX4 SITL
    sim-vehicle --sysid 2 --listen 127.0.0.1:0 --lockstep # a lockstep participant
    sim-vehicle --sysid 1 --listen 0.0.0.0:14540 --allow-remote  # QGroundControl elsewhere
    sim-vehicle --vehicle 1:0,0,0 --vehicle 2:-100,-100,0 --lockstep  # two in one process
    sim-vehicle --sysid 1 --airframe jsbsim:small-uav --speed 25 --out 127.0.0.1:14550
    sim-vehicle --sysid 1 --autopilot ardupilot          # ArduPlane's dialect (GUIDED)

``--airframe linear|jsbsim:MODEL`` picks the plant of every hosted vehicle
(the paper's linear model by default; ``--vehicle ...@AIRFRAME`` for one, a
config file's ``airframe`` key otherwise); JSBSim airframes take ``[jsbsim]``
and ``[weather]`` from the config file; ``[battery]`` sets the simulated pack
(:class:`sim_vehicle.endpoint.battery.BatteryConfig`). In real time the
vehicle streams the ground-station messages (GPS_RAW_INT, BATTERY_STATUS,
EXTENDED_SYS_STATE, MISSION_CURRENT); with ``--lockstep`` they start off.

``--listen`` binds a port and answers whoever talks to it; the first line on
stdout is always ``sim-vehicle <sysid> listening on HOST:PORT``. With
repeated ``--vehicle SYSID:NORTH,EAST,HEADING_DEG[,SPEED][@AIRFRAME]`` one process hosts
several vehicles on one batched fleet, each with its own socket, params,
mode and failsafe; one "listening" line per vehicle comes first, in order.
``--channel`` also opens the host channel for the run's manager
(docs/lockstep.md; in lockstep and in real time): its line, ``sim-vehicle
channel listening on HOST:PORT``, comes after the vehicles'.
Bad arguments give one line on stderr and exit code 2; SIGINT/SIGTERM end it
cleanly with exit code 0.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path
from types import FrameType
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from mavlayer.channel import CHANNEL_LINE, TRAFFIC_LINE
from mavlayer.clock import SystemClock, WallClock
from mavlayer.codec import MavlinkCodec, signing_timestamp_from_seconds
from mavlayer.errors import MavformError
from mavlayer.exiting import exit_now
from mavlayer.geodesy import Home
from mavlayer.heap import frozen_setup
from mavlayer.keyfile import KeyFileError, load_key_file
from mavlayer.open_files import SPARE_FILES, raise_open_files
from mavlayer.profile import (
    ACTUATOR_NAMES,
    AUTOPILOT_DIALECTS,
    LOCKSTEP_WAIT_S,
    MAX_VEHICLE_SYSID,
    TRAFFIC_SYSID,
    VEHICLE_COMPID,
)
from mavlayer.spin import spin_wait
from mavlayer.udp import Address, UdpEndpoint, UdpError, is_loopback, parse_host_port
from sim_vehicle import __version__
from sim_vehicle.dynamics.airframe import (
    LINEAR,
    AirframeError,
    check_airframe,
    make_fleet,
    parse_airframe,
)
from sim_vehicle.dynamics.fleet import Fleet, InitialState, VehicleConfig
from sim_vehicle.dynamics.mixed_fleet import MixedFleet
from sim_vehicle.dynamics.weather import Weather
from sim_vehicle.endpoint.battery import BatteryConfig, BatteryError
from sim_vehicle.endpoint.channel import ChannelEndpoint
from sim_vehicle.endpoint.host import VehicleHost
from sim_vehicle.endpoint.hosted_traffic import ChannelTee, HostedTraffic
from sim_vehicle.endpoint.loops import run_lockstep, run_realtime
from sim_vehicle.endpoint.param_protocol import params_for_config
from sim_vehicle.endpoint.params import ParamError
from sim_vehicle.endpoint.vehicle_endpoint import VehicleIdentity
from sim_vehicle.launch import DEFAULT_HOME, DEFAULT_LISTEN, FaultSpec, VehicleLaunch, VehicleStart
from sim_vehicle.traffic import TrafficError, TrafficSource, parse_track

logger = logging.getLogger("sim_vehicle")


class UsageError(MavformError):
    """A bad command line or config file; the message is the one line printed."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> Any:  # one line, no usage dump
        raise UsageError(message)


def _airframe_name(text: str) -> str:
    """An airframe name checked (the model exists) and normalised; argparse's ``type``."""
    try:
        return check_airframe(text).name
    except AirframeError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def build_parser() -> argparse.ArgumentParser:
    """The ``sim-vehicle`` argument parser."""
    p = _Parser(prog="sim-vehicle", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"sim-vehicle {__version__}")
    p.add_argument(
        "--sysid", type=int, default=None, help=f"MAVLink system id, 1..{MAX_VEHICLE_SYSID}"
    )
    p.add_argument(
        "--vehicle",
        action="append",
        default=[],
        metavar="SYSID:NORTH,EAST,HEADING_DEG[,SPEED][@AIRFRAME]",
        help="host this vehicle (repeatable; instead of --sysid/--north/--east/--heading/--speed)",
    )
    p.add_argument(
        "--airframe",
        type=_airframe_name,
        default=None,
        metavar="NAME",
        help="linear (the paper's model, default) or jsbsim:MODEL (jsbsim:small-uav, ...)",
    )
    p.add_argument(
        "--listen",
        action="append",
        default=None,
        help="HOST:PORT to bind (port 0 = free; once for all vehicles, or once per --vehicle)",
    )
    p.add_argument("--out", action="append", default=[], help="HOST:PORT of a GCS (repeatable)")
    p.add_argument(
        "--allow-remote",
        action="store_true",
        help="allow non-loopback --listen/--out and remote GCS peers (default: loopback only)",
    )
    p.add_argument("--home", default=None, help="LAT,LON,ALT of the local origin (deg, deg, m)")
    p.add_argument("--north", type=float, default=0.0, help="start north of home, m")
    p.add_argument("--east", type=float, default=0.0, help="start east of home, m")
    p.add_argument("--heading", type=float, default=0.0, help="start heading, deg")
    p.add_argument("--speed", type=float, default=None, help="start airspeed, m/s (trim)")
    p.add_argument("--lockstep", action="store_true", help="advance only on SYSTEM_TIME")
    p.add_argument("--signing-key-file", default=None, help="64-hex-char key file (mode 600)")
    p.add_argument("--no-ftc", action="store_true", help="fixed-gain baseline, MRAC off")
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        help="[SYSID=]ACTUATOR:STUCK_DEG@T_S, e.g. aileron:20@60 (SYSID= needed with --vehicle)",
    )
    p.add_argument(
        "--lockstep-wait",
        type=float,
        default=LOCKSTEP_WAIT_S,
        metavar="S",
        help="hosting several: step without a vehicle whose GCS is silent this long (wall s)",
    )
    p.add_argument(
        "--spin-us",
        type=float,
        default=0.0,
        metavar="US",
        help="lockstep: spin up to US microseconds before blocking while waiting for the next "
        "datagram, while the machine has a core free (default 0: block; docs/lockstep.md)",
    )
    p.add_argument(
        "--config",
        default=None,
        help="TOML: [vehicle], [params], [[fault]], airframe, [jsbsim], [weather]",
    )
    p.add_argument("--duration", type=float, default=None, help="stop after S simulated s")
    p.add_argument(
        "--orphan-timeout",
        type=float,
        default=None,
        metavar="S",
        help="exit 0 after S s of wall time without any GCS datagram (default: never)",
    )
    p.add_argument(
        "--autopilot",
        choices=AUTOPILOT_DIALECTS,
        default="px4",
        help="autopilot dialect: px4 (OFFBOARD, default) or ardupilot (ArduPlane GUIDED)",
    )
    p.add_argument(
        "--channel",
        action="store_true",
        help="also open the host channel (127.0.0.1, a free port, reported as 'sim-vehicle "
        "channel listening on HOST:PORT') for the manager that started this host: in lockstep "
        "one datagram a tick for every hosted vehicle, in real time one per step",
    )
    p.add_argument(
        "--traffic",
        action="append",
        default=[],
        metavar="N,E,VN,VE[,DOWN[,ICAO[,FROM_S]]]",
        help="with --channel: also fly this obstacle (repeatable) as the traffic source, sysid "
        "254, in this process: ADSB_VEHICLE on its own socket (reported as 'traffic listening "
        "on HOST:PORT' after the vehicles' lines) and over the channel",
    )
    p.add_argument("-v", "--verbose", action="count", default=0, help="log more (repeatable)")
    return p


def parse_fault(text: str) -> FaultSpec:
    """Parse ``[SYSID=]ACTUATOR:STUCK_DEG@T_S``; STUCK_DEG may be ``current`` (= NaN)."""
    sysid: int | None = None
    body = text
    if "=" in text:
        sysid_text, body = text.split("=", 1)
        try:
            sysid = int(sysid_text)
        except ValueError:
            raise UsageError(f"--fault {text!r}: expected SYSID=ACTUATOR:STUCK_DEG@T_S") from None
    try:
        name, rest = body.split(":", 1)
        stuck_text, at_text = rest.split("@", 1)
    except ValueError:
        raise UsageError(f"--fault {text!r}: expected ACTUATOR:STUCK_DEG@T_S") from None
    spec = _fault(name.strip().lower(), stuck_text.strip(), at_text.strip(), f"--fault {text!r}")
    return replace(spec, sysid=sysid)


def parse_vehicle(text: str) -> VehicleStart:
    """Parse ``SYSID:NORTH,EAST,HEADING_DEG[,SPEED][@AIRFRAME]`` (``--vehicle``)."""
    where = f"--vehicle {text!r}"
    sysid_text, sep, rest = text.partition(":")
    rest, at, airframe_text = rest.partition("@")
    values = rest.split(",")
    if not sep or len(values) not in (3, 4):
        raise UsageError(f"{where}: expected SYSID:NORTH,EAST,HEADING_DEG[,SPEED][@AIRFRAME]")
    airframe = None
    if at:
        try:
            airframe = check_airframe(airframe_text).name
        except AirframeError as exc:
            raise UsageError(f"{where}: {exc}") from None
    try:
        sysid = int(sysid_text)
        north, east, heading = (float(v) for v in values[:3])
        speed = float(values[3]) if len(values) == 4 else None
    except ValueError:
        raise UsageError(f"{where}: sysid must be an integer, the rest numbers") from None
    if not all(math.isfinite(v) for v in (north, east, heading)):
        raise UsageError(f"{where}: start values must be finite")
    return VehicleStart(sysid, north, east, heading, speed, airframe)


def _fault(name: str, stuck: object, at: object, where: str) -> FaultSpec:
    if name not in ACTUATOR_NAMES:
        raise UsageError(f"{where}: actuator must be one of {', '.join(ACTUATOR_NAMES)}")
    try:
        stuck_deg = math.nan if stuck in ("current", "nan") else float(stuck)  # type: ignore[arg-type]
        at_s = float(at)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise UsageError(f"{where}: stuck value and time must be numbers") from None
    if math.isinf(stuck_deg) or abs(stuck_deg) > 45.0:
        raise UsageError(f"{where}: stuck value must be within +/-45 deg or 'current'")
    if not (math.isfinite(at_s) and at_s >= 0.0):
        raise UsageError(f"{where}: time must be >= 0 s")
    return FaultSpec(ACTUATOR_NAMES.index(name), stuck_deg, at_s)


def parse_home(text: str) -> Home:
    """Parse ``LAT,LON,ALT`` (degrees, degrees, metres)."""
    parts = text.split(",")
    try:
        lat, lon, alt = (float(v) for v in parts)
    except ValueError:
        raise UsageError(f"--home {text!r}: expected LAT,LON,ALT") from None
    if not (-90.0 < lat < 90.0 and -180.0 <= lon <= 180.0 and math.isfinite(alt)):
        raise UsageError(f"--home {text!r}: latitude/longitude out of range")
    return Home(lat, lon, alt)


@dataclass(frozen=True)
class FileConfig:
    """What ``--config FILE.toml`` may set."""

    vehicle: dict[str, Any]
    """VehicleConfig fields (SI units, radians), checked by VehicleConfig."""
    params: dict[str, float]
    """Initial parameter values, by MAVLink name."""
    faults: tuple[FaultSpec, ...]
    """Timed faults."""
    airframe: str | None = None
    """``airframe = "NAME"``: every vehicle's airframe without another (None: linear)."""
    airframes: dict[int, str] | None = None
    """``[airframe]`` table: airframe by sysid (key ``default`` for the others)."""
    jsbsim: dict[str, Any] | None = None
    """``[jsbsim]``: JsbsimOptions fields (None: the airframe's defaults)."""
    weather: dict[str, Any] | None = None
    """``[weather]``: Weather fields, its seed included (None: still air)."""
    battery: dict[str, Any] | None = None
    """``[battery]``: BatteryConfig fields (None: the default pack)."""


_WEATHER_KEYS = {
    "wind_north_mps": float,
    "wind_east_mps": float,
    "wind_down_mps": float,
    "turbulence": str,
    "turbulence_wind_20ft_mps": float,
    "turbulence_severity": int,
    "seed": int,
}
"""``[weather]`` keys (the Weather fields) and their TOML types."""
_JSBSIM_KEYS = {
    "home_height_m": float,
    "substeps": int,
    "altitude_p_rad_per_m": float,
    "altitude_d_rad_per_mps": float,
    "altitude_i_rad_per_m_s": float,
    "max_pitch_ref_rad": float,
    "mrac_gamma": float,
    "mrac_dead_zone": float,
    "speed_range_mps": tuple,
}
"""``[jsbsim]`` keys (the JsbsimOptions fields, tests/unit check) and their TOML types."""
_BATTERY_KEYS = {
    "capacity_mah": float,
    "cells": int,
    "cell_full_v": float,
    "cell_empty_v": float,
    "resistance_ohm": float,
    "idle_current_a": float,
    "full_throttle_current_a": float,
    "low_remaining": float,
    "critical_remaining": float,
    "update_ms": int,
}
"""``[battery]`` keys (the BatteryConfig fields) and their TOML types."""


def _typed_table(table: object, keys: dict[str, type], where: str) -> dict[str, Any]:
    """A TOML table checked against ``keys`` (name -> float/int/str/tuple of 2 numbers)."""
    if not isinstance(table, dict):
        raise UsageError(f"{where} must be a table")
    out: dict[str, Any] = {}
    for key, value in table.items():
        kind = keys.get(key)
        if kind is None:
            raise UsageError(f"{where}: unknown key {key} (expected one of {', '.join(keys)})")
        number = isinstance(value, int | float) and not isinstance(value, bool)
        if kind is float and number:
            out[key] = float(value)
        elif (kind is int and isinstance(value, int) and not isinstance(value, bool)) or (
            kind is str and isinstance(value, str)
        ):
            out[key] = value
        elif (
            kind is tuple
            and isinstance(value, list)
            and len(value) == 2
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        ):
            out[key] = (float(value[0]), float(value[1]))
        else:
            raise UsageError(f"{where}.{key} has the wrong type")
    return out


def _airframe_key(value: object, where: str) -> tuple[str | None, dict[int, str] | None]:
    """The config file's ``airframe``: one name, or a table of names by sysid."""

    def name(text: object, key: str) -> str:
        if not isinstance(text, str):
            raise UsageError(f"{where}: {key} must be a string")
        try:
            return check_airframe(text).name
        except AirframeError as exc:
            raise UsageError(f"{where}: {key}: {exc}") from None

    if isinstance(value, str):
        return name(value, "airframe"), None
    if not isinstance(value, dict):
        raise UsageError(f"{where}: airframe must be a string or a table by sysid")
    default = None
    by_sysid: dict[int, str] = {}
    for key, text in value.items():
        if key == "default":
            default = name(text, "airframe.default")
            continue
        try:
            sysid = int(key)
        except ValueError:
            raise UsageError(f"{where}: airframe.{key}: keys are sysids or 'default'") from None
        by_sysid[sysid] = name(text, f"airframe.{key}")
    return default, by_sysid


def load_config(path: str) -> FileConfig:
    """Load and strictly check a vehicle config file (unknown keys are errors)."""
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise UsageError(f"--config {path}: {exc.strerror}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise UsageError(f"--config {path}: not valid TOML: {exc}") from None
    unknown = set(data) - {"vehicle", "params", "fault", "airframe", "jsbsim", "weather", "battery"}
    if unknown:
        raise UsageError(f"--config {path}: unknown section(s) {sorted(unknown)}")
    vehicle = data.get("vehicle", {})
    params = data.get("params", {})
    if not isinstance(vehicle, dict) or not isinstance(params, dict):
        raise UsageError(f"--config {path}: [vehicle] and [params] must be tables")
    known = {f.name: f for f in fields(VehicleConfig)}
    defaults = VehicleConfig()
    for key, value in vehicle.items():
        if key not in known:
            raise UsageError(f"--config {path}: unknown key vehicle.{key}")
        default = getattr(defaults, key)
        ok = (
            isinstance(value, bool)
            if isinstance(default, bool)
            else isinstance(value, int | float) and not isinstance(value, bool)
        )
        if not ok:
            raise UsageError(f"--config {path}: vehicle.{key} has the wrong type")
    for key, value in params.items():
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise UsageError(f"--config {path}: params.{key} must be a number")
    faults = []
    for k, entry in enumerate(data.get("fault", [])):
        where = f"--config {path}: fault[{k}]"
        if not isinstance(entry, dict) or set(entry) - {"actuator", "stuck_deg", "at_s", "sysid"}:
            raise UsageError(f"{where}: keys are actuator, stuck_deg, at_s, sysid")
        stuck = entry.get("stuck_deg", "current")
        spec = _fault(str(entry.get("actuator", "")), stuck, entry.get("at_s"), where)
        sysid = entry.get("sysid")
        if sysid is not None and (isinstance(sysid, bool) or not isinstance(sysid, int)):
            raise UsageError(f"{where}: sysid must be an integer")
        faults.append(replace(spec, sysid=sysid))
    where = f"--config {path}"
    airframe, airframes = (
        _airframe_key(data["airframe"], where) if "airframe" in data else (None, None)
    )
    jsbsim = (
        _typed_table(data["jsbsim"], _JSBSIM_KEYS, f"{where}: jsbsim") if "jsbsim" in data else None
    )
    weather = (
        _typed_table(data["weather"], _WEATHER_KEYS, f"{where}: weather")
        if "weather" in data
        else None
    )
    battery = (
        _typed_table(data["battery"], _BATTERY_KEYS, f"{where}: battery")
        if "battery" in data
        else None
    )
    if battery is not None:
        try:
            BatteryConfig(**battery)
        except BatteryError as exc:
            raise UsageError(f"{where}: battery: {exc}") from None
    return FileConfig(
        dict(vehicle),
        {k: float(v) for k, v in params.items()},
        tuple(faults),
        airframe=airframe,
        airframes=airframes,
        jsbsim=jsbsim,
        weather=weather,
        battery=battery,
    )


class _StopRequestedError(BaseException):
    """SIGINT/SIGTERM arrived: leave the run loop at once (raised by :class:`_Stop`).

    A :class:`BaseException`, as :class:`KeyboardInterrupt` is: the signal may land
    inside a message handler, and the dispatcher's guard against handler bugs
    (``except Exception``) must not log it as one and carry on.
    """


@dataclass
class _Stop:
    """The stop request; the signal handler also breaks out of a waiting ``select``.

    Without the raise, Python retries the interrupted ``select`` (PEP 475)
    and the vehicle would exit only when its poll interval ran out.
    """

    requested: bool = False

    def __call__(self) -> bool:
        return self.requested

    def handle(self, _signum: int, _frame: FrameType | None) -> None:
        if self.requested:
            return
        self.requested = True
        raise _StopRequestedError


def _vehicle_specs(args: argparse.Namespace) -> list[VehicleStart]:
    """The hosted vehicles: ``--vehicle`` entries, or the single-vehicle flags."""
    if not args.vehicle:
        if args.sysid is None:
            raise UsageError("one of --sysid or --vehicle is required")
        for name, value in (
            ("--north", args.north),
            ("--east", args.east),
            ("--heading", args.heading),
        ):
            if not math.isfinite(value):
                raise UsageError(f"{name} must be finite")
        return [VehicleStart(args.sysid, args.north, args.east, args.heading, args.speed)]
    single = [
        flag
        for flag, value, default in (
            ("--sysid", args.sysid, None),
            ("--north", args.north, 0.0),
            ("--east", args.east, 0.0),
            ("--heading", args.heading, 0.0),
            ("--speed", args.speed, None),
        )
        if value != default
    ]
    if single:
        raise UsageError(f"--vehicle replaces {', '.join(single)} (give each start in --vehicle)")
    specs = [parse_vehicle(v) for v in args.vehicle]
    sysids = [v.sysid for v in specs]
    if len(set(sysids)) != len(sysids):
        raise UsageError(f"--vehicle: sysids must be unique, got {sysids}")
    return specs


def _listen_addresses(args: argparse.Namespace, n: int) -> tuple[Address, ...]:
    """The ``--listen`` addresses as given, checked: one with port 0 serves all, else one each."""
    texts = args.listen or [f"{DEFAULT_LISTEN[0]}:{DEFAULT_LISTEN[1]}"]
    try:
        addrs = tuple(parse_host_port(t) for t in texts)
    except UdpError as exc:
        raise UsageError(str(exc)) from None
    _expand_listen(addrs, n)
    return addrs


def _expand_listen(addrs: Sequence[Address], n: int) -> list[Address]:
    """One bind address per vehicle: one ``--listen`` with port 0 serves all."""
    out = list(addrs)
    if len(out) == 1 and n > 1:
        if out[0][1] != 0:
            raise UsageError("with several vehicles give one --listen per vehicle, or port 0")
        out = out * n
    if len(out) != n:
        raise UsageError(f"{len(out)} --listen for {n} vehicles (give one, or one each)")
    return out


def parse_launch(argv: Sequence[str] | None = None) -> VehicleLaunch:
    """Parse and check a ``sim-vehicle`` command line into its launch description.

    The inverse of :func:`sim_vehicle.launch.vehicle_argv`. Raises
    :class:`UsageError` (its message is the one line printed) for anything
    wrong that can be seen without opening a file; the config and key files
    are read by :func:`_setup`.
    """
    args = build_parser().parse_args(argv)
    specs = _vehicle_specs(args)
    if not all(1 <= v.sysid <= MAX_VEHICLE_SYSID for v in specs):
        raise UsageError(f"--sysid must be in 1..{MAX_VEHICLE_SYSID}")
    orphan = args.orphan_timeout
    if orphan is not None and not (math.isfinite(orphan) and orphan > 0.0):
        raise UsageError("--orphan-timeout must be a positive number of seconds")
    if not (math.isfinite(args.lockstep_wait) and args.lockstep_wait > 0.0):
        raise UsageError("--lockstep-wait must be a positive number of seconds")
    if not (math.isfinite(args.spin_us) and args.spin_us >= 0.0):
        raise UsageError("--spin-us must be a number of microseconds >= 0")
    if args.spin_us > 0.0 and not args.lockstep:
        raise UsageError("--spin-us is for --lockstep (real time waits on its own clock)")
    if args.traffic and not (args.channel and args.lockstep):
        raise UsageError("--traffic needs --lockstep --channel")
    try:
        traffic = tuple(parse_track(t) for t in args.traffic)
    except TrafficError as exc:
        raise UsageError(f"--traffic: {exc}") from None
    home = parse_home(args.home) if args.home else DEFAULT_HOME
    listens = _listen_addresses(args, len(specs))
    try:
        outs = tuple(parse_host_port(o) for o in args.out)
    except UdpError as exc:
        raise UsageError(str(exc)) from None
    if not args.allow_remote:
        named = [("--listen", a) for a in listens] + [("--out", o) for o in outs]
        for name, (addr_host, _port) in named:
            if not is_loopback(addr_host):
                raise UsageError(f"{name} {addr_host} is not loopback (add --allow-remote)")
    faults = tuple(parse_fault(f) for f in args.fault)
    return VehicleLaunch(
        vehicles=tuple(specs),
        home=home,
        listen=listens,
        outs=outs,
        allow_remote=args.allow_remote,
        lockstep=args.lockstep,
        ftc=not args.no_ftc,
        signing_key_file=Path(args.signing_key_file) if args.signing_key_file else None,
        faults=faults,
        lockstep_wait_s=args.lockstep_wait,
        spin_us=args.spin_us,
        config_file=Path(args.config) if args.config else None,
        duration_s=args.duration,
        orphan_timeout_s=orphan,
        verbose=args.verbose,
        airframe=args.airframe,
        autopilot=args.autopilot,
        channel=args.channel,
        traffic=traffic,
    )


def _airframes(launch: VehicleLaunch, file_cfg: FileConfig) -> list[str]:
    """Each hosted vehicle's airframe: its ``@AIRFRAME``, else ``--airframe``, else the config
    file's for its sysid, else the file's default, else linear."""
    by_sysid = file_cfg.airframes or {}
    return [
        v.airframe or launch.airframe or by_sysid.get(v.sysid) or file_cfg.airframe or LINEAR
        for v in launch.vehicles
    ]


def _fleet_settings(file_cfg: FileConfig) -> tuple[Any, Weather | None]:
    """The config file's ``[jsbsim]`` (JsbsimOptions) and ``[weather]``, checked."""
    jsbsim = None
    if file_cfg.jsbsim is not None:
        from sim_vehicle.dynamics.jsbsim_fleet import JsbsimOptions

        try:
            jsbsim = JsbsimOptions(**file_cfg.jsbsim)
        except ValueError as exc:
            raise UsageError(f"jsbsim config: {exc}") from None
    weather = None
    if file_cfg.weather is not None:
        try:
            weather = Weather(**file_cfg.weather)
        except ValueError as exc:
            raise UsageError(f"weather config: {exc}") from None
    return jsbsim, weather


def _trim_for_airframes(
    config: VehicleConfig, airframes: Sequence[str], file_cfg: FileConfig, jsbsim: Any
) -> VehicleConfig:
    """A JSBSim airframe flies at its model's cruise speed unless the config file sets the
    trim speed (the default trim, 10 m/s, is the paper's; small-uav cannot fly it)."""
    models = [parse_airframe(a).model for a in airframes if a != LINEAR]
    if "trim_speed_mps" in file_cfg.vehicle or not models:
        return config
    from sim_vehicle.dynamics.jsbsim_fleet import JsbsimOptions
    from sim_vehicle.dynamics.jsbsim_model import cruise_speed_mps

    home_m = (jsbsim or JsbsimOptions()).home_height_m
    assert models[0] is not None
    return replace(config, trim_speed_mps=cruise_speed_mps(models[0], home_m))


def _members(fleet: Fleet | MixedFleet) -> list[Fleet]:
    """The single-airframe fleet that flies each vehicle (the fleet itself unless mixed)."""
    if isinstance(fleet, MixedFleet):
        return [fleet.fleet_of(i)[0] for i in range(fleet.n)]
    return [fleet] * fleet.n


def _airframe_params(member: Fleet) -> dict[str, float]:
    """Parameters a JSBSim airframe sets itself: its speed range and its MRAC gain."""
    if member.airframe == LINEAR:
        return {}
    lo, hi = member.speed_range_mps
    return {
        "FW_AIRSPD_MIN": lo,
        "FW_AIRSPD_MAX": hi,
        "FTC_ADAPT_GAIN": member.config.mrac_gamma,
    }


def _setup(launch: VehicleLaunch) -> tuple[VehicleHost, list[UdpEndpoint]]:
    """The host and its sockets for ``launch``: config file, fleet, codecs, bound ports."""
    specs = launch.vehicles
    sysids = [v.sysid for v in specs]
    listens = _expand_listen(launch.listen, len(specs))
    file_cfg = (
        load_config(str(launch.config_file))
        if launch.config_file is not None
        else FileConfig({}, {}, ())
    )
    all_faults = [*file_cfg.faults, *launch.faults]
    for fault in all_faults:
        if fault.sysid is None and len(specs) > 1:
            raise UsageError("with several vehicles each fault needs its SYSID= (or sysid key)")
        if fault.sysid is not None and fault.sysid not in sysids:
            raise UsageError(f"fault for sysid {fault.sysid}: no such hosted vehicle")
    try:
        config = replace(VehicleConfig(), **file_cfg.vehicle)
        if not launch.ftc:
            config = replace(config, adaptive=False)
    except (TypeError, ValueError) as exc:
        raise UsageError(f"vehicle config: {exc}") from None
    initial = [
        InitialState(
            north_m=v.north_m,
            east_m=v.east_m,
            heading_rad=math.radians(v.heading_deg),
            speed_mps=v.speed_mps,
        )
        for v in specs
    ]
    airframes = _airframes(launch, file_cfg)
    jsbsim, weather = _fleet_settings(file_cfg)
    if all(a == LINEAR for a in airframes):
        # As in a mixed fleet, the linear airframe flies in still air and has no JSBSim
        # options: a run's shared config file may carry both for its JSBSim processes.
        if weather is not None and not weather.calm:
            logger.warning("[weather] ignored: the linear airframe flies in still air")
        jsbsim = weather = None
    try:
        config = _trim_for_airframes(config, airframes, file_cfg, jsbsim)
        fleet = make_fleet(
            config, initial, airframes, weather=weather, jsbsim=jsbsim, vehicle_keys=sysids
        )
    except (AirframeError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    lo, hi = fleet.speed_range_mps
    for spec in specs:
        if spec.speed_mps is not None and not lo <= spec.speed_mps <= hi:
            raise UsageError(f"--speed must be within the airframe's {lo:g}..{hi:g} m/s")
    overrides = dict(file_cfg.params)
    if not launch.ftc:
        overrides["FTC_MRAC_EN"] = 0.0
    try:
        # One table per vehicle: params, modes and failsafes stay per vehicle.
        params = [
            params_for_config(config, {**_airframe_params(member), **overrides}, launch.autopilot)
            for member in _members(fleet)
        ]
    except (ParamError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    host_holder: list[VehicleHost] = []

    def sim_seconds() -> float:
        return host_holder[0].time_ms / 1000.0 if host_holder else 0.0

    key = None
    if launch.signing_key_file is not None:
        try:
            key = load_key_file(launch.signing_key_file)
        except KeyFileError as exc:
            raise UsageError(str(exc)) from None
        logger.info("signing on, key %s", key.fingerprint)
    codecs = []
    for sysid in sysids:
        codec = MavlinkCodec(
            sysid,
            VEHICLE_COMPID,
            timestamp_fn=signing_timestamp_from_seconds(sim_seconds) if launch.lockstep else None,
        )
        if key is not None:
            # docs/mavlink-profile.md: heartbeats may pass unsigned; all else must be signed.
            codec.setup_signing(
                key.reveal(),
                sign_outgoing=True,
                allow_unsigned_callback=lambda msgid: msgid == mavlink2.MAVLINK_MSG_ID_HEARTBEAT,
            )
        codecs.append(codec)
    home = launch.home
    host = VehicleHost(
        fleet,
        [VehicleIdentity(sysid, home.lat_deg, home.lon_deg, home.alt_m) for sysid in sysids],
        params=params,
        codecs=codecs,
        speed_bounds_mps=(lo, hi),
        max_bank_rad=config.max_bank_rad,
        adopt_first_lockstep=True,  # a restarted vehicle rejoins its run at the run's time
        autopilot=launch.autopilot,
        gcs_streams=not launch.lockstep,  # lockstep runs keep their bytes (mavlink-profile.md)
        battery=BatteryConfig(**file_cfg.battery) if file_cfg.battery else None,
    )
    host_holder.append(host)
    for fault in all_faults:
        index = 0 if fault.sysid is None else sysids.index(fault.sysid)
        host.schedule_fault(index, fault.actuator, fault.stuck_deg, fault.at_s)
    sockets: list[UdpEndpoint] = []
    try:
        for listen in listens:
            sockets.append(UdpEndpoint(*listen, allow_remote=launch.allow_remote))
    except UdpError as exc:
        for sock in sockets:
            sock.close()
        raise UsageError(str(exc)) from None
    for ep in host.endpoints:
        for out in launch.outs:
            ep.add_peer(out)
    return host, sockets


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code (0 ok, 2 bad usage, 1 runtime failure)."""
    try:
        launch = parse_launch(argv)
    except UsageError as exc:
        print(f"sim-vehicle: error: {exc}", file=sys.stderr)
        return 2
    logging.basicConfig(
        level=logging.WARNING - 10 * min(launch.verbose, 2),
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
        stream=sys.stderr,
    )
    # A socket per vehicle: the soft open-file limit raised toward the hard one if need be.
    raise_open_files(len(launch.vehicles) + SPARE_FILES)
    try:
        host, sockets = _setup(launch)
    except UsageError as exc:
        print(f"sim-vehicle: error: {exc}", file=sys.stderr)
        return 2
    channel: ChannelEndpoint | None = None
    traffic: HostedTraffic | None = None
    try:
        if launch.channel:
            carried = [v.sysid for v in launch.vehicles]
            channel = ChannelEndpoint([*carried, TRAFFIC_SYSID] if launch.traffic else carried)
        if launch.traffic:
            traffic = _hosted_traffic(launch)
    except (UdpError, KeyFileError) as exc:
        for sock in sockets:
            sock.close()
        if channel is not None:
            channel.close()
        print(f"sim-vehicle: error: {exc}", file=sys.stderr)
        return 2
    stop = _Stop()
    signal.signal(signal.SIGINT, stop.handle)
    signal.signal(signal.SIGTERM, stop.handle)
    try:
        return _serve(launch, host, sockets, stop, channel, traffic)
    except _StopRequestedError:
        return 0
    finally:
        for sock in sockets:
            sock.close()
        if channel is not None:
            channel.close()
        if traffic is not None:
            traffic.sock.close()


def _hosted_traffic(launch: VehicleLaunch) -> HostedTraffic:
    """The obstacles of ``--traffic`` as a lockstep traffic source on a socket of its own."""
    key = load_key_file(launch.signing_key_file) if launch.signing_key_file else None
    sock = UdpEndpoint(*DEFAULT_LISTEN)
    tee = ChannelTee(sock)
    source = TrafficSource(
        launch.traffic,
        launch.home,
        sock,
        signing_key=key,
        lockstep=True,
        wall=SystemClock(),
        out=tee,
    )
    return HostedTraffic(source, tee)


def _serve(
    launch: VehicleLaunch,
    host: VehicleHost,
    sockets: list[UdpEndpoint],
    stop: _Stop,
    channel: ChannelEndpoint | None = None,
    traffic: HostedTraffic | None = None,
) -> int:
    """Print the port lines, then run the lockstep or real-time loop until told to stop.

    One line per vehicle, in order, then the hosted traffic's (``--traffic``), then the
    host channel's (``--channel``).
    """
    lines = []
    for spec, sock in zip(launch.vehicles, sockets, strict=True):
        host_addr, port = sock.address
        lines.append(f"sim-vehicle {spec.sysid} listening on {host_addr}:{port}\n")
    if traffic is not None:
        host_addr, port = traffic.sock.address
        lines.append(f"{TRAFFIC_LINE} {host_addr}:{port}\n")
    if channel is not None:
        host_addr, port = channel.address
        lines.append(f"sim-vehicle {CHANNEL_LINE} listening on {host_addr}:{port}\n")
    sys.stdout.write("".join(lines))
    sys.stdout.flush()
    if launch.allow_remote:
        ports = ", ".join(str(sock.address[1]) for sock in sockets)
        logger.warning("--allow-remote: accepting MAVLink from any host that reaches %s", ports)
    try:
        with frozen_setup():
            _fly(launch, host, sockets, stop, channel, traffic)
        if launch.orphan_timeout_s is not None and launch.duration_s is None and not stop():
            logger.warning(
                "no GCS traffic for %.1f s: exiting (orphan timeout)", launch.orphan_timeout_s
            )
    except OSError as exc:
        print(f"sim-vehicle: error: {exc}", file=sys.stderr)
        return 1
    return 0


def _fly(
    launch: VehicleLaunch,
    host: VehicleHost,
    sockets: list[UdpEndpoint],
    stop: _Stop,
    channel: ChannelEndpoint | None,
    traffic: HostedTraffic | None,
) -> None:
    """The lockstep or real-time loop, until told to stop (or the duration is flown)."""
    if launch.lockstep:
        end_ms = None if launch.duration_s is None else round(launch.duration_s * 1000.0)

        def done() -> bool:
            return stop() or (end_ms is not None and host.time_ms >= end_ms)

        wall = SystemClock()
        spin = spin_wait(launch.spin_us * 1e-6, wall.monotonic_s)
        run_lockstep(
            host,
            sockets,
            should_stop=done,
            wall=wall,
            idle_timeout_s=launch.orphan_timeout_s,
            wait_s=launch.lockstep_wait_s,
            channel=channel,
            traffic=traffic,
            spin=spin,
        )
        if spin is not None:
            r = spin.report()
            logger.info(
                "lockstep waits: %d, spun %d, caught %d; busy looks %d of %d",
                r["waits"],
                r["spun"],
                r["caught"],
                r["busy_looks"],
                r["looks"],
            )
    else:
        run_realtime(
            host,
            sockets,
            should_stop=stop,
            clock=WallClock(),  # simulation time 0 = now
            duration_s=launch.duration_s,
            idle_timeout_s=launch.orphan_timeout_s,
            channel=channel,
        )


def console() -> None:
    """The sim-vehicle program: :func:`main`, then :func:`mavlayer.exiting.exit_now`."""
    exit_now(main())


if __name__ == "__main__":
    console()
