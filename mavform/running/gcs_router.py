"""One GCS port for the whole fleet (``mavform run --gcs-out HOST:PORT``), as mavlink-router does.

:class:`GcsRouter` owns one UDP socket. Every datagram (or stream frame) any
vehicle sends the manager is also sent from it to every ``--gcs-out``
address, so a ground station listening there (QGroundControl, MAVProxy on
14550) sees every sysid on one port, the traffic source's ADS-B included.
What the GCS sends back is cut into frames (ArduPilot's dialect, a superset
of the common one) and routed like mavlink-router routes: to the vehicle its
``target_system`` names, to every vehicle when it names none or 0.

The manager keeps priority: setpoints from the GCS (SET_POSITION_TARGET_*,
SET_ATTITUDE_TARGET, MANUAL_CONTROL, RC_CHANNELS_OVERRIDE) to a vehicle the
manager flies are dropped and counted. A GCS command that changes a
vehicle's mode (DO_SET_MODE, SET_MODE, NAV_RETURN_TO_LAUNCH,
NAV_LOITER_UNLIM, NAV_LAND, MISSION_START, DO_REPOSITION, a disarm) is
forwarded and reported through ``on_mode_command``: the manager logs it and
stops commanding that vehicle until it is resumed (an operator's ``resume``,
or the GCS switching it back to the dialect's control mode, which
:attr:`ModeCommand.to_control` marks). docs/porting.md.
"""

from __future__ import annotations

import logging
import socket
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as apm

from mavform.link.dialects import Dialect, ModeRole
from mavlayer.errors import MavformError
from mavlayer.udp import MAX_DATAGRAM_BYTES, Address

log = logging.getLogger(__name__)

SETPOINT_IDS = frozenset(
    (
        apm.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
        apm.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT,
        apm.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,
        apm.MAVLINK_MSG_ID_MANUAL_CONTROL,
        apm.MAVLINK_MSG_ID_RC_CHANNELS_OVERRIDE,
    )
)
"""GCS messages that would fight the manager's setpoints."""
MODE_COMMANDS: dict[int, str] = {
    apm.MAV_CMD_DO_SET_MODE: "DO_SET_MODE",
    apm.MAV_CMD_NAV_RETURN_TO_LAUNCH: "NAV_RETURN_TO_LAUNCH",
    apm.MAV_CMD_NAV_LOITER_UNLIM: "NAV_LOITER_UNLIM",
    apm.MAV_CMD_NAV_LAND: "NAV_LAND",
    apm.MAV_CMD_MISSION_START: "MISSION_START",
    apm.MAV_CMD_DO_REPOSITION: "DO_REPOSITION",
}
"""GCS commands that take a vehicle out of the manager's hands (with a disarm)."""
MAX_GCS_OUTS = 8
"""``--gcs-out`` addresses at most."""


class RouterError(MavformError):
    """The GCS port cannot be opened."""


@dataclass(frozen=True)
class ModeCommand:
    """A mode-changing command a GCS sent to a vehicle."""

    sysid: int
    """The vehicle it went to."""
    command: str
    """``DO_SET_MODE``, ``SET_MODE``, ``NAV_RETURN_TO_LAUNCH``, ..., ``DISARM``."""
    mode: str | None
    """The mode asked for, in the vehicle's dialect (None: implied by the command)."""
    to_control: bool
    """True when it hands the vehicle back to the manager (OFFBOARD, GUIDED)."""


@dataclass
class RouterCounters:
    """What went through the GCS port."""

    to_gcs: int = 0
    """Datagrams sent to the GCS addresses (all of them count once per address)."""
    from_gcs: int = 0
    """Datagrams received from a GCS."""
    routed: int = 0
    """GCS frames delivered to a vehicle (a broadcast counts once per vehicle)."""
    setpoints_dropped: int = 0
    """GCS setpoints to a vehicle the manager flies: dropped (the manager keeps priority)."""
    unroutable: int = 0
    """GCS frames for a sysid not in the fleet, or that did not parse."""
    mode_commands: int = 0
    """Mode-changing GCS commands seen."""
    per_vehicle: dict[int, int] = field(default_factory=dict)
    """Vehicle datagrams forwarded to the GCS, by sysid."""


Send = Callable[[bytes], bool]
"""Puts bytes on one vehicle's transport."""


class GcsRouter:
    """Fleet <-> GCS forwarding on one UDP socket (see the module docstring)."""

    def __init__(
        self,
        outs: Sequence[Address],
        *,
        bind: Address = ("127.0.0.1", 0),
        on_mode_command: Callable[[ModeCommand], None] | None = None,
    ) -> None:
        if not outs or len(outs) > MAX_GCS_OUTS:
            raise RouterError(f"give 1..{MAX_GCS_OUTS} --gcs-out addresses")
        self.outs = tuple(outs)
        try:
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._sock.bind(bind)
            self._sock.setblocking(False)
        except OSError as exc:
            raise RouterError(f"cannot open the GCS port on {bind[0]}:{bind[1]}: {exc}") from exc
        self.address: Address = (str(self._sock.getsockname()[0]), int(self._sock.getsockname()[1]))
        self.counters = RouterCounters()
        self.on_mode_command = on_mode_command
        self._vehicles: dict[int, Send] = {}
        self._dialects: dict[int, Callable[[], Dialect | None]] = {}
        self._commanded: Callable[[int], bool] = lambda _sysid: True
        self._parser = apm.MAVLink(None)
        self._parser.robust_parsing = True

    def add_vehicle(self, sysid: int, send: Send, dialect: Callable[[], Dialect | None]) -> None:
        """Route GCS frames for ``sysid`` to ``send``; ``dialect()`` names its modes."""
        self._vehicles[sysid] = send
        self._dialects[sysid] = dialect

    def set_commanded(self, commanded: Callable[[int], bool]) -> None:
        """``commanded(sysid)``: whether the manager flies that vehicle now (its setpoints win)."""
        self._commanded = commanded

    def tap(self, sysid: int) -> Callable[[bytes], None]:
        """The function that forwards what vehicle ``sysid`` sends (a connection's tap)."""

        def forward(datagram: bytes) -> None:
            self.counters.per_vehicle[sysid] = self.counters.per_vehicle.get(sysid, 0) + 1
            for out in self.outs:
                try:
                    self._sock.sendto(datagram, out)
                    self.counters.to_gcs += 1
                except OSError:
                    pass  # a GCS that is not up yet (ICMP refused) is not an error

        return forward

    def fileno(self) -> int:
        """The GCS socket's descriptor (for select)."""
        return self._sock.fileno()

    def poll(self) -> int:
        """Route every GCS datagram waiting (no wait); returns how many were read."""
        count = 0
        while True:
            try:
                data, _peer = self._sock.recvfrom(MAX_DATAGRAM_BYTES)
            except (BlockingIOError, InterruptedError):
                return count
            except OSError:
                continue  # ICMP from a GCS port nobody holds
            count += 1
            self.counters.from_gcs += 1
            self._route(data)

    def _route(self, data: bytes) -> None:
        try:
            msgs = self._parser.parse_buffer(data) or []
        except Exception:  # pymavlink may raise on hostile input
            self.counters.unroutable += 1
            self._parser = apm.MAVLink(None)
            self._parser.robust_parsing = True
            return
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.counters.unroutable += 1
                continue
            target = int(getattr(msg, "target_system", 0) or 0)
            if target == 0:
                targets: Sequence[int] = tuple(self._vehicles)
            elif target in self._vehicles:
                targets = (target,)
            else:
                self.counters.unroutable += 1
                continue
            frame = bytes(msg.get_msgbuf())
            for sysid in targets:
                self._deliver(sysid, msg, frame)

    def _deliver(self, sysid: int, msg: apm.MAVLink_message, frame: bytes) -> None:
        msg_id = msg.get_msgId()
        if msg_id in SETPOINT_IDS and self._commanded(sysid):
            self.counters.setpoints_dropped += 1
            return
        mode_command = self._mode_command(sysid, msg)
        self._vehicles[sysid](frame)
        self.counters.routed += 1
        if mode_command is not None:
            self.counters.mode_commands += 1
            log.info("GCS mode command to vehicle %d: %s", sysid, mode_command)
            if self.on_mode_command is not None:
                self.on_mode_command(mode_command)

    def _mode_command(self, sysid: int, msg: apm.MAVLink_message) -> ModeCommand | None:
        msg_id = msg.get_msgId()
        dialect = self._dialects[sysid]()
        if msg_id == apm.MAVLINK_MSG_ID_SET_MODE:
            return self._set_mode(sysid, "SET_MODE", int(msg.custom_mode), dialect)
        if msg_id not in (apm.MAVLINK_MSG_ID_COMMAND_LONG, apm.MAVLINK_MSG_ID_COMMAND_INT):
            return None
        command = int(msg.command)
        if command == apm.MAV_CMD_COMPONENT_ARM_DISARM and float(msg.param1) == 0.0:
            return ModeCommand(sysid, "DISARM", None, False)
        if command == apm.MAV_CMD_DO_SET_MODE:
            custom = _custom_mode(dialect, float(msg.param2), float(msg.param3))
            return self._set_mode(sysid, "DO_SET_MODE", custom, dialect)
        name = MODE_COMMANDS.get(command)
        return None if name is None else ModeCommand(sysid, name, None, False)

    @staticmethod
    def _set_mode(sysid: int, how: str, custom: int, dialect: Dialect | None) -> ModeCommand:
        mode = dialect.mode(custom) if dialect is not None else None
        to_control = mode is not None and mode.role is ModeRole.CONTROL
        return ModeCommand(sysid, how, mode.name if mode is not None else None, to_control)

    def close(self) -> None:
        """Close the GCS socket."""
        self._sock.close()


def _custom_mode(dialect: Dialect | None, param2: float, param3: float) -> int:
    """DO_SET_MODE param2/param3 -> the HEARTBEAT custom mode of the dialect."""
    if dialect is not None and dialect.name == "px4":
        return (int(param2) & 0xFF) << 16 | (int(param3) & 0xFF) << 24
    return int(param2)
