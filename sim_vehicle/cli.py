"""``sim-vehicle``: one simulated fixed-wing UAV speaking MAVLink 2 over UDP.

Usable alone with MAVProxy, MAVSDK or QGroundControl::

    sim-vehicle --sysid 1 --out 127.0.0.1:14550          # stream to a GCS, as PX4 SITL
    sim-vehicle --sysid 2 --listen 127.0.0.1:0 --lockstep # a lockstep participant
    sim-vehicle --sysid 1 --listen 0.0.0.0:14540 --allow-remote  # QGroundControl elsewhere

``--listen`` binds a port and answers whoever talks to it; the first line on
stdout is always ``sim-vehicle <sysid> listening on HOST:PORT``. Bad
arguments give one line on stderr and exit code 2; SIGINT/SIGTERM end it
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

from mavform.keyfile import KeyFileError, load_key_file
from mavform.mavlink_codec import MavlinkCodec, signing_timestamp_from_seconds
from mavform.udp import Address, UdpEndpoint, UdpError, is_loopback, parse_host_port
from sim_vehicle import __version__
from sim_vehicle.endpoint import (
    ACTUATOR_NAMES,
    VEHICLE_COMPID,
    VehicleHost,
    VehicleIdentity,
    params_for_config,
    run_lockstep,
    run_realtime,
)
from sim_vehicle.fleet import Fleet, InitialState, VehicleConfig
from sim_vehicle.params import ParamError

logger = logging.getLogger("sim_vehicle")

DEFAULT_HOME = (47.397742, 8.545594, 488.0)
"""PX4 SITL's default home (Zurich), lat deg, lon deg, alt m AMSL."""


class UsageError(Exception):
    """A bad command line or config file; the message is the one line printed."""


@dataclass(frozen=True)
class FaultSpec:
    """A timed stuck-actuator fault (eq 5): ``ACTUATOR:STUCK_DEG@T_S``."""

    actuator: int
    """0..3 = elevator, throttle, aileron, rudder."""
    stuck_deg: float
    """Stuck value, degrees; NaN = the surface's position at injection."""
    at_s: float
    """Simulation time of injection, s."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> Any:  # one line, no usage dump
        raise UsageError(message)


def build_parser() -> argparse.ArgumentParser:
    """The ``sim-vehicle`` argument parser."""
    p = _Parser(prog="sim-vehicle", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"sim-vehicle {__version__}")
    p.add_argument("--sysid", type=int, required=True, help="MAVLink system id, 1..250")
    p.add_argument("--listen", default="127.0.0.1:0", help="HOST:PORT to bind (port 0 = free)")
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
        "--fault", action="append", default=[], help="ACTUATOR:STUCK_DEG@T_S, e.g. aileron:20@60"
    )
    p.add_argument("--config", default=None, help="TOML: [vehicle], [params], [[fault]]")
    p.add_argument("--duration", type=float, default=None, help="stop after S simulated s")
    p.add_argument(
        "--orphan-timeout",
        type=float,
        default=None,
        metavar="S",
        help="exit 0 after S s of wall time without any GCS datagram (default: never)",
    )
    p.add_argument("-v", "--verbose", action="count", default=0, help="log more (repeatable)")
    return p


def parse_fault(text: str) -> FaultSpec:
    """Parse ``ACTUATOR:STUCK_DEG@T_S``; STUCK_DEG may be ``current`` (= NaN)."""
    try:
        name, rest = text.split(":", 1)
        stuck_text, at_text = rest.split("@", 1)
    except ValueError:
        raise UsageError(f"--fault {text!r}: expected ACTUATOR:STUCK_DEG@T_S") from None
    return _fault(name.strip().lower(), stuck_text.strip(), at_text.strip(), f"--fault {text!r}")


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


def parse_home(text: str) -> tuple[float, float, float]:
    """Parse ``LAT,LON,ALT`` (degrees, degrees, metres)."""
    parts = text.split(",")
    try:
        lat, lon, alt = (float(v) for v in parts)
    except ValueError:
        raise UsageError(f"--home {text!r}: expected LAT,LON,ALT") from None
    if not (-90.0 < lat < 90.0 and -180.0 <= lon <= 180.0 and math.isfinite(alt)):
        raise UsageError(f"--home {text!r}: latitude/longitude out of range")
    return lat, lon, alt


@dataclass(frozen=True)
class FileConfig:
    """What ``--config FILE.toml`` may set."""

    vehicle: dict[str, Any]
    """VehicleConfig fields (SI units, radians), checked by VehicleConfig."""
    params: dict[str, float]
    """Initial parameter values, by MAVLink name."""
    faults: tuple[FaultSpec, ...]
    """Timed faults."""


def load_config(path: str) -> FileConfig:
    """Load and strictly check a vehicle config file (unknown keys are errors)."""
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise UsageError(f"--config {path}: {exc.strerror}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise UsageError(f"--config {path}: not valid TOML: {exc}") from None
    unknown = set(data) - {"vehicle", "params", "fault"}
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
        if not isinstance(entry, dict) or set(entry) - {"actuator", "stuck_deg", "at_s"}:
            raise UsageError(f"{where}: keys are actuator, stuck_deg, at_s")
        stuck = entry.get("stuck_deg", "current")
        faults.append(_fault(str(entry.get("actuator", "")), stuck, entry.get("at_s"), where))
    return FileConfig(dict(vehicle), {k: float(v) for k, v in params.items()}, tuple(faults))


@dataclass
class _Stop:
    requested: bool = False

    def __call__(self) -> bool:
        return self.requested

    def handle(self, _signum: int, _frame: FrameType | None) -> None:
        self.requested = True


def _setup(args: argparse.Namespace) -> tuple[VehicleHost, UdpEndpoint, list[Address]]:
    if not 1 <= args.sysid <= 250:
        raise UsageError("--sysid must be in 1..250")
    orphan = args.orphan_timeout
    if orphan is not None and not (math.isfinite(orphan) and orphan > 0.0):
        raise UsageError("--orphan-timeout must be a positive number of seconds")
    home = parse_home(args.home) if args.home else DEFAULT_HOME
    try:
        listen = parse_host_port(args.listen)
        outs = [parse_host_port(o) for o in args.out]
    except UdpError as exc:
        raise UsageError(str(exc)) from None
    if not args.allow_remote:
        for name, (addr_host, _port) in [("--listen", listen)] + [("--out", o) for o in outs]:
            if not is_loopback(addr_host):
                raise UsageError(f"{name} {addr_host} is not loopback (add --allow-remote)")
    faults = [parse_fault(f) for f in args.fault]
    file_cfg = load_config(args.config) if args.config else FileConfig({}, {}, ())
    try:
        config = replace(VehicleConfig(), **file_cfg.vehicle)
        if args.no_ftc:
            config = replace(config, adaptive=False)
    except (TypeError, ValueError) as exc:
        raise UsageError(f"vehicle config: {exc}") from None
    for name, value in (
        ("--north", args.north),
        ("--east", args.east),
        ("--heading", args.heading),
    ):
        if not math.isfinite(value):
            raise UsageError(f"{name} must be finite")
    lo, hi = config.min_speed_factor, config.max_speed_factor
    if args.speed is not None and not (
        lo * config.trim_speed_mps <= args.speed <= hi * config.trim_speed_mps
    ):
        raise UsageError(f"--speed must be within the airframe's {lo:g}..{hi:g} x trim speed")
    initial = InitialState(
        north_m=args.north,
        east_m=args.east,
        heading_rad=math.radians(args.heading),
        speed_mps=args.speed,
    )
    overrides = dict(file_cfg.params)
    if args.no_ftc:
        overrides["FTC_MRAC_EN"] = 0.0
    try:
        params = params_for_config(config, overrides)
        fleet = Fleet(config, [initial])
    except (ParamError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    host_holder: list[VehicleHost] = []

    def sim_seconds() -> float:
        return host_holder[0].time_ms / 1000.0 if host_holder else 0.0

    codec = MavlinkCodec(
        args.sysid,
        VEHICLE_COMPID,
        timestamp_fn=signing_timestamp_from_seconds(sim_seconds) if args.lockstep else None,
    )
    if args.signing_key_file:
        try:
            key = load_key_file(args.signing_key_file)
        except KeyFileError as exc:
            raise UsageError(str(exc)) from None
        # DESIGN.md: heartbeats may pass unsigned; everything else must be signed.
        codec.setup_signing(
            key.reveal(),
            sign_outgoing=True,
            allow_unsigned_callback=lambda msgid: msgid == mavlink2.MAVLINK_MSG_ID_HEARTBEAT,
        )
        logger.info("signing on, key %s", key.fingerprint)
    ident = VehicleIdentity(args.sysid, *home)
    host = VehicleHost(
        fleet,
        [ident],
        params=[params],
        codecs=[codec],
        speed_bounds_mps=(lo * config.trim_speed_mps, hi * config.trim_speed_mps),
        max_bank_rad=config.max_bank_rad,
        adopt_first_lockstep=True,  # a restarted vehicle rejoins its run at the run's time
    )
    host_holder.append(host)
    for fault in [*file_cfg.faults, *faults]:
        host.schedule_fault(0, fault.actuator, fault.stuck_deg, fault.at_s)
    try:
        sock = UdpEndpoint(*listen, allow_remote=args.allow_remote)
    except UdpError as exc:
        raise UsageError(str(exc)) from None
    for out in outs:
        host.links[0].add_peer(out)
    return host, sock, outs


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code (0 ok, 2 bad usage, 1 runtime failure)."""
    try:
        args = build_parser().parse_args(argv)
    except UsageError as exc:
        print(f"sim-vehicle: error: {exc}", file=sys.stderr)
        return 2
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
        stream=sys.stderr,
    )
    try:
        host, sock, _outs = _setup(args)
    except UsageError as exc:
        print(f"sim-vehicle: error: {exc}", file=sys.stderr)
        return 2
    stop = _Stop()
    signal.signal(signal.SIGINT, stop.handle)
    signal.signal(signal.SIGTERM, stop.handle)
    host_addr, port = sock.address
    print(f"sim-vehicle {args.sysid} listening on {host_addr}:{port}", flush=True)
    if args.allow_remote:
        logger.warning("--allow-remote: accepting MAVLink from any host that reaches %s", port)
    try:
        if args.lockstep:
            end_ms = None if args.duration is None else round(args.duration * 1000.0)

            def done() -> bool:
                return stop() or (end_ms is not None and host.time_ms >= end_ms)

            run_lockstep(host, [sock], should_stop=done, idle_timeout_s=args.orphan_timeout)
        else:
            run_realtime(
                host,
                [sock],
                should_stop=stop,
                duration_s=args.duration,
                idle_timeout_s=args.orphan_timeout,
            )
        if args.orphan_timeout is not None and args.duration is None and not stop():
            logger.warning(
                "no GCS traffic for %.1f s: exiting (orphan timeout)", args.orphan_timeout
            )
    except OSError as exc:
        print(f"sim-vehicle: error: {exc}", file=sys.stderr)
        return 1
    finally:
        sock.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
