"""A formation of real ArduPlane SITL instances: start them, fly them up to GUIDED, stop them.

``mavform run SCENARIO --ardupilot-sitl PATH`` flies the scenario with
ArduPilot's own ArduPlane SITL (its built-in plane physics, ``--model
plane``) instead of the simulated vehicles. For each UAV
:func:`start_instances` starts one ``arduplane`` in its own temporary
directory (its ``eeprom.bin``, ``logs/``, ``terrain/``), with its own ``-I``
(TCP 5760 + 10 I on loopback), ``--sysid`` and ``--home`` (the scenario's
home moved to the UAV's start point, pointing along its start heading) and
the default parameters beside the binary (``plane.parm``).

:class:`Preflight` then walks each through the sequence measured on this
SITL (bounded waits in the vehicle's own time, retries): HEARTBEAT, streams
and TKOFF_ALT; a 3D GPS fix; mode TAKEOFF; arming (retried every 2 s: early
tries are refused while the gyros settle); the climb to 80 % of TKOFF_ALT;
GUIDED; MAV_CMD_DO_REPOSITION to the point one loiter radius to the right
of its start point (seen along its start heading), at the scenario's
altitude, where it circles clockwise at WP_LOITER_RAD: once a lap that
circle passes through the start point on the start heading. When every UAV
circles and the leader passes its start point within
:data:`START_TOLERANCE_DEG` of its heading, the formation starts there: the
leader at its start, each follower somewhere on its own circle (within one
loiter diameter of its start point). The take-off and positioning run at
``preflight_speedup`` (SITL's clock, not ours, so faster is as correct);
then SIM_SPEEDUP is set to the run's speedup for all at once and their TCP
links are handed to the manager,
which flies the formation through the ArduPlane dialect, paced by the
vehicles' own clocks (:mod:`mavform.running.fleet_clock`). The runner stops
every instance at the end (SIGTERM, bounded, then SIGKILL) and removes its
directory. docs/porting.md.
"""

from __future__ import annotations

import enum
import logging
import math
import os
import select
import shutil
import socket
import subprocess
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink2

from mavform.link.session import VehicleSession
from mavform.link.transports import TcpOutTransport
from mavform.running.errors import RunError
from mavform.running.fleet_clock import FleetClock
from mavform.running.processes import Process, RunHandle
from mavform.scenario.loader import Scenario
from mavlayer.clock import SYSTEM_CLOCK, HostClock
from mavlayer.codec import MavlinkCodec, MAVLinkMessage
from mavlayer.geodesy import LocalFrame
from mavlayer.modes import PlaneMode
from mavlayer.profile import GCS_COMPID, GCS_SYSID

log = logging.getLogger(__name__)

BASE_PORT = 5760
"""SITL instance I serves MAVLink on TCP BASE_PORT + 10 I (its SERIAL0)."""
DEFAULT_ALTITUDE_M = 100.0
"""Formation altitude above home when the scenario's starts are at home's height."""
ARM_RETRY_S = 2.0
"""Vehicle time between arming attempts."""
COMMAND_RETRY_S = 1.0
"""Vehicle time between other retried commands (modes, reposition)."""
CLIMB_FRACTION = 0.8
"""GUIDED is asked for above this fraction of TKOFF_ALT."""
ARRIVE_MARGIN_M = 40.0
"""Positioned: within the loiter radius plus this of the start point."""
WP_LOITER_RAD_M = 80.0
"""plane.parm's WP_LOITER_RAD: the circle flown round the start point."""
START_TOLERANCE_DEG = 10.0
"""The leader's course within this of its start heading (at its start point): start."""
STOP_TIMEOUT_S = 5.0
"""Wall time an instance has to exit after SIGTERM."""


@dataclass(frozen=True)
class SitlOptions:
    """How the ArduPlane SITL fleet is run."""

    binary: Path
    """The ``arduplane`` SITL executable."""
    defaults: Path | None = None
    """Its default parameters (None: ``plane.parm`` beside the binary)."""
    speedup: float = 1.0
    """SIM_SPEEDUP while the formation flies (the manager follows the vehicles' clocks)."""
    preflight_speedup: float = 10.0
    """SIM_SPEEDUP during take-off and positioning."""
    preflight_timeout_s: float = 600.0
    """Vehicle time allowed for take-off and positioning of every UAV, s."""

    def defaults_file(self) -> Path:
        """The parameter file given to ``--defaults``."""
        return self.defaults if self.defaults is not None else self.binary.parent / "plane.parm"


def check_binary(options: SitlOptions) -> None:
    """RunError unless the binary and its parameter file are there and runnable."""
    if not options.binary.is_file() or not os.access(options.binary, os.X_OK):
        raise RunError(f"--ardupilot-sitl {options.binary}: no executable ArduPlane SITL there")
    if not options.defaults_file().is_file():
        raise RunError(f"--ardupilot-sitl: no parameter file {options.defaults_file()}")
    for name, value in (("speedup", options.speedup), ("preflight", options.preflight_speedup)):
        if not (math.isfinite(value) and 0.1 <= value <= 100.0):
            raise RunError(f"ArduPlane SITL {name} speedup {value} outside 0.1..100")


def formation_altitude_m(scenario: Scenario) -> float:
    """The altitude above home the UAVs fly at: the starts' (down_m < 0), else 100 m."""
    heights = {-scenario.start_of(s).down_m for s in scenario.sysids}
    height = max(heights)
    return height if height > 1.0 else DEFAULT_ALTITUDE_M


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind(("0.0.0.0", port))  # SITL listens on every interface
        except OSError:
            return False
    return True


def free_instances(count: int, first: int = 0, last: int = 200) -> list[int]:
    """``count`` SITL instance numbers whose TCP ports (5760..5763 + 10 I) are free."""
    out: list[int] = []
    for i in range(first, last):
        if all(_port_free(BASE_PORT + 10 * i + k) for k in (0, 2, 3)):
            out.append(i)
            if len(out) == count:
                return out
    raise RunError(f"no {count} free ArduPilot SITL instance ports from {BASE_PORT}")


@dataclass
class SitlInstance:
    """One running ``arduplane`` SITL."""

    sysid: int
    instance: int
    """Its ``-I``."""
    workdir: Path
    process: Process

    @property
    def port(self) -> int:
        """Its MAVLink TCP port (SERIAL0)."""
        return BASE_PORT + 10 * self.instance


def sitl_argv(
    options: SitlOptions, instance: int, sysid: int, home: tuple[float, float, float, float]
) -> list[str]:
    """The command line of one instance (``home``: lat, lon, alt, heading)."""
    lat, lon, alt, heading = home
    return [
        str(options.binary.resolve()),
        "--model",
        "plane",
        "--speedup",
        f"{options.preflight_speedup:g}",
        f"-I{instance}",
        "--sysid",
        str(sysid),
        "--home",
        f"{lat:.8f},{lon:.8f},{alt:.2f},{heading % 360.0:.1f}",
        "--defaults",
        str(options.defaults_file().resolve()),
    ]


def start_instances(
    scenario: Scenario,
    sysids: Sequence[int],
    options: SitlOptions,
    out_dir: Path,
    handle: RunHandle,
) -> dict[int, SitlInstance]:
    """One instance per UAV, each in its own temporary directory; all recorded in ``handle``."""
    check_binary(options)
    home = scenario.home
    frame = LocalFrame(home.lat_deg, home.lon_deg, home.alt_m)
    instances: dict[int, SitlInstance] = {}
    for sysid, number in zip(sysids, free_instances(len(sysids)), strict=True):
        start = scenario.start_of(sysid)
        lat, lon, _alt = (float(v) for v in frame.to_geodetic(start.north_m, start.east_m, 0.0))
        workdir = Path(tempfile.mkdtemp(prefix=f"arduplane-{sysid}-"))
        argv = sitl_argv(options, number, sysid, (lat, lon, home.alt_m, start.heading_deg))
        log_path = out_dir / f"arduplane-{sysid}.log"
        with log_path.open("w", encoding="utf-8") as out:
            try:
                popen = subprocess.Popen(
                    argv,
                    cwd=workdir,
                    stdin=subprocess.DEVNULL,
                    stdout=out,
                    stderr=subprocess.STDOUT,
                    text=True,
                    start_new_session=True,
                    # Below the manager: a busy machine slows the simulations (which the
                    # fleet clock follows), not the loop that must refresh their setpoints.
                    preexec_fn=_lower_priority,
                )
            except OSError as exc:
                shutil.rmtree(workdir, ignore_errors=True)
                raise RunError(f"cannot start ArduPlane SITL: {exc}") from exc
        port = BASE_PORT + 10 * number
        process = Process(f"arduplane-{sysid}", popen, "127.0.0.1", port, log_path)
        handle.processes.append(process)
        instances[sysid] = SitlInstance(sysid, number, workdir, process)
        log.info("ArduPlane SITL sysid %d: -I%d in %s", sysid, number, workdir)
    return instances


SITL_NICE = 5
"""Scheduling niceness added to every instance (the manager keeps the CPU it needs)."""


def _lower_priority() -> None:
    os.nice(SITL_NICE)


def remove_workdirs(instances: Mapping[int, SitlInstance]) -> None:
    """Delete every instance's temporary directory (after it stopped)."""
    for inst in instances.values():
        shutil.rmtree(inst.workdir, ignore_errors=True)


# --- take-off and positioning ---------------------------------------------------------


class Stage(enum.Enum):
    """Where one UAV's pre-flight stands."""

    CONNECT = "connect"
    GPS = "gps"
    TAKEOFF_MODE = "takeoff_mode"
    ARM = "arm"
    CLIMB = "climb"
    GUIDED = "guided"
    REPOSITION = "reposition"
    ARRIVE = "arrive"
    READY = "ready"
    """Circling through its start point; waits for the others and the leader's pass."""


@dataclass
class Preflight:
    """One UAV from power-on to circling its start point in GUIDED (pure: vehicle time only).

    :meth:`on_message` takes what the vehicle sent; :meth:`actions` returns
    what to send at the vehicle's time ``now_s`` (commands are retried; each
    stage waits for what the vehicle reports, not for time).
    """

    sysid: int
    target_north_m: float
    target_east_m: float
    altitude_m: float
    frame: LocalFrame
    heading_deg: float = 0.0
    """Its start heading."""
    stage: Stage = Stage.CONNECT
    now_s: float | None = None
    """The vehicle's time (SYSTEM_TIME), s; None before it reported one."""
    armed: bool = False
    mode: int | None = None
    fix_type: int = 0
    relative_alt_m: float = 0.0
    north_m: float = math.nan
    east_m: float = math.nan
    course_rad: float = math.nan
    last_sent_s: float = -1e9
    accepted: set[int] = field(default_factory=set)
    """Commands the vehicle accepted (COMMAND_ACK ACCEPTED)."""
    texts: list[str] = field(default_factory=list)
    """Its STATUSTEXTs (refusals say why)."""

    @property
    def ready(self) -> bool:
        """Circling through its start point in GUIDED."""
        return self.stage is Stage.READY

    @property
    def centre_m(self) -> tuple[float, float]:
        """The loiter centre: one radius to the right of the start point along the heading."""
        right = math.radians(self.heading_deg + 90.0)
        return (
            self.target_north_m + WP_LOITER_RAD_M * math.cos(right),
            self.target_east_m + WP_LOITER_RAD_M * math.sin(right),
        )

    @property
    def at_start(self) -> bool:
        """Passing its start point on its start heading (the formation may start)."""
        error = math.remainder(self.course_rad - math.radians(self.heading_deg), math.tau)
        distance = math.hypot(self.north_m - self.target_north_m, self.east_m - self.target_east_m)
        return (
            self.ready
            and abs(error) <= math.radians(START_TOLERANCE_DEG)
            and distance <= ARRIVE_MARGIN_M
        )

    def on_message(self, msg: MAVLinkMessage) -> None:
        """What the vehicle reported."""
        if msg.get_srcSystem() != self.sysid:
            return
        kind = msg.get_type()
        if kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
            self.armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
            self.mode = int(msg.custom_mode)
        elif kind == "SYSTEM_TIME":
            self.now_s = msg.time_boot_ms / 1000.0
        elif kind == "GPS_RAW_INT":
            self.fix_type = int(msg.fix_type)
        elif kind == "GLOBAL_POSITION_INT":
            self.relative_alt_m = msg.relative_alt / 1000.0
            n, e, _d = self.frame.to_local(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
            self.north_m, self.east_m = float(n), float(e)
            if math.hypot(msg.vx, msg.vy) > 100:  # cm/s: moving
                self.course_rad = math.atan2(msg.vy, msg.vx)
        elif kind == "COMMAND_ACK" and msg.result == mavlink2.MAV_RESULT_ACCEPTED:
            self.accepted.add(int(msg.command))
        elif kind == "STATUSTEXT":
            self.texts.append(str(msg.text))

    def _due(self, retry_s: float) -> bool:
        assert self.now_s is not None
        if self.now_s - self.last_sent_s >= retry_s:
            self.last_sent_s = self.now_s
            return True
        return False

    def _command(self, command: int, *params: float) -> MAVLinkMessage:
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        self.accepted.discard(command)
        msg: MAVLinkMessage = mavlink2.MAVLink_command_long_message(self.sysid, 1, command, 0, *p)
        return msg

    def _set_mode(self, mode: PlaneMode) -> MAVLinkMessage:
        flag = float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        return self._command(mavlink2.MAV_CMD_DO_SET_MODE, flag, float(mode))

    def first_messages(self) -> list[MAVLinkMessage]:
        """On connection: the streams pre-flight reads and the take-off altitude."""
        out: list[MAVLinkMessage] = []
        for msg_id, rate_hz in (
            (mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT, 2.0),
            (mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10.0),
            (mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME, 10.0),
        ):
            out.append(
                self._command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id), 1e6 / rate_hz)
            )
        out.append(
            mavlink2.MAVLink_param_set_message(
                self.sysid, 1, b"TKOFF_ALT", self.altitude_m, mavlink2.MAV_PARAM_TYPE_REAL32
            )
        )
        return out

    def actions(self) -> list[MAVLinkMessage]:
        """What to send now (at the vehicle's time), advancing the stage as reports allow."""
        if self.now_s is None:
            return []
        s = self.stage
        if s is Stage.CONNECT:
            self.stage = Stage.GPS
        if self.stage is Stage.GPS:
            if self.fix_type < 3:
                return []
            self.stage = Stage.TAKEOFF_MODE
        if self.stage is Stage.TAKEOFF_MODE:
            if self.mode == PlaneMode.TAKEOFF:
                self.stage = Stage.ARM
                self.last_sent_s = -1e9
            elif self._due(COMMAND_RETRY_S):
                return [self._set_mode(PlaneMode.TAKEOFF)]
            else:
                return []
        if self.stage is Stage.ARM:
            if self.armed:
                self.stage = Stage.CLIMB
            elif self._due(ARM_RETRY_S):
                return [self._command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)]
            else:
                return []
        if self.stage is Stage.CLIMB:
            if self.relative_alt_m < CLIMB_FRACTION * self.altitude_m:
                return []
            self.stage = Stage.GUIDED
            self.last_sent_s = -1e9
        if self.stage is Stage.GUIDED:
            if self.mode == PlaneMode.GUIDED:
                self.stage = Stage.REPOSITION
                self.last_sent_s = -1e9
            elif self._due(COMMAND_RETRY_S):
                return [self._set_mode(PlaneMode.GUIDED)]
            else:
                return []
        if self.stage is Stage.REPOSITION:
            if mavlink2.MAV_CMD_DO_REPOSITION in self.accepted:
                self.stage = Stage.ARRIVE
            elif self._due(COMMAND_RETRY_S):
                return [self._reposition()]
            else:
                return []
        if self.stage is Stage.ARRIVE:
            cn, ce = self.centre_m
            off_circle = abs(math.hypot(self.north_m - cn, self.east_m - ce) - WP_LOITER_RAD_M)
            if off_circle <= ARRIVE_MARGIN_M:
                self.stage = Stage.READY
        return []

    def _reposition(self) -> MAVLinkMessage:
        self.accepted.discard(mavlink2.MAV_CMD_DO_REPOSITION)
        cn, ce = self.centre_m
        lat, lon, _alt = (float(v) for v in self.frame.to_geodetic(cn, ce, 0.0))
        msg: MAVLinkMessage = mavlink2.MAVLink_command_int_message(
            self.sysid,
            1,
            mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            mavlink2.MAV_CMD_DO_REPOSITION,
            0,
            0,
            -1.0,  # ground speed: default
            float(mavlink2.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE),
            WP_LOITER_RAD_M,
            0.0,  # clockwise
            round(lat * 1e7),
            round(lon * 1e7),
            self.altitude_m,
        )
        return msg


def preflights(scenario: Scenario, sysids: Sequence[int]) -> dict[int, Preflight]:
    """One :class:`Preflight` per UAV, each toward its start point at the formation altitude."""
    home = scenario.home
    frame = LocalFrame(home.lat_deg, home.lon_deg, home.alt_m)
    altitude = formation_altitude_m(scenario)
    out: dict[int, Preflight] = {}
    for sysid in sysids:
        start = scenario.start_of(sysid)
        out[sysid] = Preflight(
            sysid, start.north_m, start.east_m, altitude, frame, start.heading_deg
        )
    return out


def fly_up(
    instances: Mapping[int, SitlInstance],
    scenario: Scenario,
    options: SitlOptions,
    *,
    clock: HostClock = SYSTEM_CLOCK,
) -> dict[int, TcpOutTransport]:
    """Connect to every instance, take each off and position it; the links for the manager.

    Bounded: ``preflight_timeout_s`` of vehicle time, as wall time at the
    pre-flight speedup plus a minute. On success SIM_SPEEDUP becomes the run's
    speedup on every instance at once.
    """
    plans = preflights(scenario, list(instances))
    links = {
        sid: TcpOutTransport("127.0.0.1", inst.port, clock=clock) for sid, inst in instances.items()
    }
    codecs = {sid: MavlinkCodec(GCS_SYSID, GCS_COMPID) for sid in instances}
    started: set[int] = set()
    wall_budget = options.preflight_timeout_s / options.preflight_speedup + 60.0
    deadline = clock.monotonic_s() + wall_budget
    next_heartbeat = 0.0
    try:
        leader = plans[scenario.leader.sysid]
        while not (all(p.ready for p in plans.values()) and leader.at_start):
            now = clock.monotonic_s()
            if now > deadline:
                raise RunError(_preflight_report(plans, wall_budget))
            for sid, inst in instances.items():
                if inst.process.popen.poll() is not None:
                    raise RunError(f"ArduPlane SITL {sid} exited ({inst.process.stderr_path})")
            if now >= next_heartbeat:
                next_heartbeat = now + 0.5
                for sid, link in links.items():
                    beat = mavlink2.MAVLink_heartbeat_message(
                        mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3
                    )
                    link.send(codecs[sid].encode(beat))
            try:
                select.select(list(links.values()), [], [], 0.05)
            except InterruptedError:
                continue
            for sid, link in links.items():
                plan = plans[sid]
                while (frame := link.receive()) is not None:
                    for msg in codecs[sid].decode(frame):
                        plan.on_message(msg)
                        if sid not in started and msg.get_type() == "HEARTBEAT":
                            started.add(sid)
                            for first in plan.first_messages():
                                link.send(codecs[sid].encode(first))
                for out in plan.actions():
                    link.send(codecs[sid].encode(out))
        for sid, link in links.items():
            speed = mavlink2.MAVLink_param_set_message(
                sid, 1, b"SIM_SPEEDUP", options.speedup, mavlink2.MAV_PARAM_TYPE_REAL32
            )
            link.send(codecs[sid].encode(speed))
        log.info("ArduPlane SITL fleet in GUIDED at its start points: %s", sorted(links))
        return links
    except BaseException:
        for link in links.values():
            link.close()
        raise


def _preflight_report(plans: Mapping[int, Preflight], budget_s: float) -> str:
    where = ", ".join(
        f"{sid}: {p.stage.value}" + (f" ({p.texts[-1]})" if p.texts else "")
        for sid, p in sorted(plans.items())
        if not p.ready
    )
    return f"ArduPlane SITL pre-flight not done after {budget_s:.0f} s of wall time: {where}"


class SpeedupGovernor:
    """Keeps independent SITL clocks together by each instance's SIM_SPEEDUP (pure).

    Every instance runs its own simulation as fast as it can up to its
    speedup; on a loaded machine they fall behind unequally and drift apart,
    and the manager, paced by the slowest, would command the faster ones
    later and later. Each tick (called by the manager with its
    :class:`~mavform.running.fleet_clock.FleetClock`), an instance ahead of
    the fleet's time by ``a`` seconds is slowed to ``speedup max(floor, 1 -
    a / tau_s)`` (an instance ``tau_s`` ahead almost waits); a change under 5 %
    is not sent, and one instance is told at most every ``min_interval_s`` of
    fleet time.
    """

    def __init__(
        self,
        speedup: float,
        tau_s: float = 0.5,
        min_interval_s: float = 0.25,
        floor: float = 0.1,
    ) -> None:
        self.floor = floor
        self.speedup = speedup
        self.tau_s = tau_s
        self.min_interval_s = min_interval_s
        self._sent: dict[int, tuple[float, float]] = {}
        """sysid -> (speedup sent, fleet time it was sent)."""
        self.changes = 0
        """SIM_SPEEDUP sets sent."""

    def target(self, ahead_s: float) -> float:
        """The speedup for an instance ``ahead_s`` ahead of the fleet."""
        factor = max(self.floor, 1.0 - max(0.0, ahead_s) / self.tau_s)
        return self.speedup * factor

    def __call__(self, fleet: FleetClock, sessions: Mapping[int, VehicleSession]) -> None:
        now = fleet.now_s()
        for sid, session in sessions.items():
            want = self.target(fleet.ahead_s(sid))
            last, when = self._sent.get(sid, (self.speedup, -1e9))
            if abs(want - last) < 0.05 * self.speedup or now - when < self.min_interval_s:
                continue
            session.send_param_set("SIM_SPEEDUP", want)
            self._sent[sid] = (want, now)
            self.changes += 1


def stop_instance(inst: SitlInstance) -> None:
    """SIGTERM, a bounded wait, SIGKILL (the runner's stop_all does the same for all)."""
    popen = inst.process.popen
    if popen.poll() is None:
        popen.terminate()
        try:
            popen.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            popen.kill()
            popen.wait(timeout=STOP_TIMEOUT_S)
