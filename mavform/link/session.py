"""The manager's MAVLink 2 session with one vehicle, without a socket (pure).

The manager is a GCS (sysid 255, component 190). A :class:`VehicleSession`
takes the datagrams its transport received (:meth:`VehicleSession.receive_datagram`)
and keeps, from the telemetry it decodes, the vehicle's state, mode and
lockstep progress (:mod:`mavform.link.messages`), its MRAC status and the
ADS-B traffic it relays; it turns the outer loop's (v, omega) (eq 9's v_i,
omega_i) and the manager's commands into datagrams handed to ``send`` (its
transport's send). Each :meth:`VehicleSession.update` sends the GCS heartbeat,
declares the link lost after ``link_timeout_s`` of simulation time without
any frame from the vehicle's autopilot (telemetry that still arrives, late and
thinned by a lossy link, keeps it up; regained when a HEARTBEAT returns),
streams setpoints and drives the
bring-up (:mod:`mavform.link.bring_up`). docs/mavlink-profile.md.

Every outgoing datagram passes through ``tx_filter`` and every incoming one
through ``rx_filter`` (identity by default; :mod:`mavform.link.wire`): the
seam for link impairment (:mod:`mavform.link.impairment`). All timing is
simulation time handed in by the caller (``now_s``); this module never reads
a clock and owns no socket (:mod:`mavform.link.connection` puts a session on
a transport).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

from pymavlink.dialects.v20 import common as mavlink2

from mavform.laws.signals import VehicleState, VelocityCommand
from mavform.link import messages
from mavform.link.bring_up import AckOutcome, BringUp, Phase
from mavform.link.dialects import (
    Dialect,
    ModeRole,
    Profile,
    SetpointWriter,
    VehicleMode,
    dialect_for_autopilot,
    dialect_named,
)
from mavform.link.local_frame import ScenarioFrame
from mavform.link.messages import (
    AUTOPILOT_COMPID,
    DEFAULT_QUIET_STREAMS,
    HANDLED_FIELDS,
    GeodeticToLocal,
    TrafficReport,
    VehicleTelemetry,
)
from mavform.link.wire import (
    DatagramFilter,
    DatagramSend,
    LinkCounters,
    Outbox,
    identity_filter,
)
from mavlayer.codec import FieldDecoder, MavlinkCodec, MAVLinkMessage
from mavlayer.geodesy import Home
from mavlayer.profile import GCS_COMPID, GCS_SYSID, LOCKSTEP_UNIX_USEC

log = logging.getLogger(__name__)


EventSink = Callable[[dict[str, object]], None]
"""Receives the session's events (``time_s``, ``sysid``, ``event``, fields)."""

FrameSink = Callable[[float, bytes], None]
"""Receives every frame sent to and accepted from the vehicle, with its time (the tlog)."""


@dataclass(frozen=True)
class SessionConfig:
    """How the manager talks to one vehicle (the transport's address is not part of it)."""

    sysid: int
    """The vehicle's MAVLink system id."""
    home: Home
    """Origin of the scenario's NED frame."""
    profile: Literal["velocity", "attitude"] = "velocity"
    """Setpoint profile asked for: velocity + yaw rate, or attitude + speed (porting profile);
    the dialect may replace it by one its autopilot accepts (ArduPlane: attitude)."""
    dialect: str | None = None
    """Autopilot dialect (``px4``, ``ardupilot``); None: from the first HEARTBEAT's autopilot."""
    setpoint_rate_hz: float = 20.0
    """How often setpoints are sent, Hz."""
    heartbeat_period_s: float = 1.0
    """GCS heartbeat period, seconds."""
    link_timeout_s: float = 3.0
    """No frame from the autopilot for this long (simulation time): the link is lost.
    Any frame counts, not only HEARTBEAT (1 Hz): under 40 % loss three heartbeats in a
    row go missing every few tens of seconds while the telemetry streams still arrive."""
    command_retry_s: float = 0.5
    """Wait this long for a COMMAND_ACK before resending."""
    command_attempts: int = 6
    """Attempts per command before giving up (then the sequence restarts later)."""
    telemetry_rate_hz: float = 20.0
    """Requested rate of GLOBAL_POSITION_INT and ATTITUDE, Hz."""
    quiet_streams: tuple[int, ...] = DEFAULT_QUIET_STREAMS
    """Streams switched off (interval -1) to keep the lockstep path lean."""
    fly: bool = True
    """Arm and enter OFFBOARD (False: only listen, e.g. for the traffic source)."""
    clock_rate_hz: float = 0.0
    """Also ask for SYSTEM_TIME at this rate (0: not): the clock of a manager paced by the
    vehicles' own time (ArduPilot SITL at any --speedup)."""
    map_vehicle_clock: bool = False
    """Express state times in the manager's clock (real time): ``time_boot_ms`` plus the
    smallest (receive time - vehicle time) seen since the link (re)connected. A vehicle
    started long before this manager (``--attach``) then dead-reckons correctly. False
    (lockstep): the vehicle's time *is* the manager's."""


Handler = Callable[[float, int, tuple[Any, ...]], None]
"""(now_s, source component, the handled fields' values in HANDLED_FIELDS order)."""

_REJECTED = (ValueError, OverflowError, AttributeError, TypeError)
"""What a message handler raises for a message it cannot use (counted, not fatal)."""


def _lockstep_marker(msg_id: int, values: tuple[Any, ...] | None) -> bool:
    """SYSTEM_TIME with the lockstep marker (``time_unix_usec`` 0): "done at T"."""
    return (
        msg_id == mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME
        and values is not None
        and values[0] == LOCKSTEP_UNIX_USEC
    )


class VehicleSession:
    """The manager's MAVLink session with one vehicle: datagrams in and out, no socket.

    Why 34 methods in one class: it holds one piece of state, the link as the
    manager and supervision see it (link up, armed, mode, last heartbeat,
    acks, traffic), and every method reads or moves that state: 8 read-only
    properties, 6 on the receive side (datagram -> dispatch -> heartbeat, ack,
    text handlers), 10 on the send side (the six commands the manager sends
    and the frame path under them), the per-tick :meth:`update` and its
    event. The jobs beside it are cut out: the message mapping and telemetry
    (:class:`mavform.link.messages.VehicleTelemetry`), the bring-up decisions
    (:class:`mavform.link.bring_up.BringUp`), frames to datagrams
    (:class:`mavform.link.wire.Outbox`), the codec's fast decode
    (:class:`mavlayer.codec.FieldDecoder`) and the socket
    (:mod:`mavform.link.transport`).
    """

    def __init__(
        self,
        config: SessionConfig,
        send: DatagramSend,
        *,
        tx_filter: DatagramFilter = identity_filter,
        rx_filter: DatagramFilter = identity_filter,
        frame_sink: FrameSink | None = None,
        event_sink: EventSink | None = None,
        codec: MavlinkCodec | None = None,
        frame: GeodeticToLocal | None = None,
    ) -> None:
        self.config = config
        self.frame = frame if frame is not None else ScenarioFrame(config.home)
        """The scenario's NED frame (geodetic -> local); one may be shared by every session."""
        self.counters = LinkCounters()
        self.outbox = Outbox(send, self.counters, tx_filter)
        """Frames to datagrams: batched per tick, or one per frame through ``tx_filter``."""
        self._rx_filter = rx_filter
        self._rx_identity = rx_filter is identity_filter
        self._frame_sink = frame_sink
        self._event_sink = event_sink
        self.codec = codec or MavlinkCodec(GCS_SYSID, GCS_COMPID)
        self._decoder = FieldDecoder(self.codec, HANDLED_FIELDS)
        self.telemetry = VehicleTelemetry(
            config.sysid,
            self.frame,
            map_vehicle_clock=config.map_vehicle_clock,
            clock_jump_s=config.link_timeout_s,
        )
        self.bring_up = BringUp(config.command_retry_s, config.command_attempts)
        self.dialect: Dialect | None = None
        """How this vehicle's autopilot is flown (None until its first HEARTBEAT says)."""
        self._writer: SetpointWriter | None = None
        if config.dialect is not None:
            self._set_dialect(dialect_named(config.dialect))
        t = self.telemetry
        self._handlers: dict[int, Handler] = {
            mavlink2.MAVLINK_MSG_ID_HEARTBEAT: self._on_heartbeat,
            mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME: lambda _t, _c, v: t.on_system_time(*v),
            mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: lambda now, _c, v: t.on_position(now, *v),
            mavlink2.MAVLINK_MSG_ID_ATTITUDE: lambda _t, _c, v: t.on_attitude(*v),
            mavlink2.MAVLINK_MSG_ID_COMMAND_ACK: self._on_ack,
            mavlink2.MAVLINK_MSG_ID_STATUSTEXT: self._on_statustext,
            mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: lambda _t, _c, v: t.on_named_value(
                str(v[0]), v[1]
            ),
        }
        """Message id -> handler(now_s, source component, the handled fields' values)."""
        self.link_ok = False
        self.ever_connected = False
        self.armed = False
        self.mode: VehicleMode | None = None
        """The mode of the last HEARTBEAT, in the dialect's names (None: unknown)."""
        self.last_heartbeat_s: float | None = None
        self.last_rx_s: float | None = None
        """When the last frame of the vehicle's autopilot arrived (simulation time)."""
        self._last_heartbeat_tx_s: float | None = None
        self._last_setpoint_s: float | None = None
        self._streams_requested = False
        self._command: VelocityCommand | None = None
        self._now_s = 0.0
        self.released = False
        """A GCS took the vehicle (a mode command through the router): no setpoints, no
        bring-up, until :meth:`resume`."""
        self.acks: list[tuple[int, int]] = []
        """(command, result) of every COMMAND_ACK received, in order."""
        self.traffic: list[TrafficReport] = []
        """ADSB_VEHICLE reports received since the caller last cleared this list."""

    # --- the vehicle as the manager sees it ---------------------------------

    @property
    def sysid(self) -> int:
        """The vehicle's system id."""
        return self.config.sysid

    @property
    def phase(self) -> Phase:
        """Where the bring-up sequence stands."""
        return self.bring_up.phase

    @property
    def done_ms(self) -> int | None:
        """Time of the vehicle's last lockstep "done at T", ms (None before the first)."""
        return self.telemetry.done_ms

    @property
    def state(self) -> VehicleState | None:
        """The latest decoded state, or None before position and attitude arrived."""
        return self.telemetry.state

    @property
    def mrac_gain_norm(self) -> float | None:
        """The vehicle's latest MRAC_DEV (adaptive gains' distance from nominal), or None."""
        return self.telemetry.mrac_gain_norm

    @property
    def mrac_error_norm(self) -> float | None:
        """The vehicle's latest MRAC_ERR (reference-model tracking error, eq 14), or None."""
        return self.telemetry.mrac_error_norm

    @property
    def flying(self) -> bool:
        """Armed, in the dialect's control mode (OFFBOARD, GUIDED), link up."""
        return self.link_ok and self.bring_up.phase is Phase.FLYING

    @property
    def profile(self) -> Profile:
        """The setpoint profile in use (the dialect's choice for the one asked for)."""
        if self.dialect is None:
            return self.config.profile
        return self.dialect.profile(self.config.profile)

    @property
    def delays(self) -> bool:
        """Whether a filter holds datagrams back (then :meth:`poll_filters` every tick)."""
        return self.outbox.delays or hasattr(self._rx_filter, "poll")

    # --- receiving ----------------------------------------------------------

    def set_now(self, now_s: float) -> None:
        """The caller's simulation time is ``now_s``: what is sent or logged next carries it."""
        self._now_s = now_s

    def receive_datagram(self, datagram: bytes, now_s: float) -> None:
        """One datagram from the transport, through ``rx_filter``, decoded at ``now_s``."""
        if self._rx_identity:
            self.counters.rx_datagrams += 1
            self._decode(datagram, now_s)
            return
        for delivered in self._rx_filter(datagram):
            self.counters.rx_datagrams += 1
            self._decode(delivered, now_s)

    def poll_filters(self, now_s: float) -> None:
        """Release what delaying filters hold (filters with a ``poll()`` method)."""
        self._now_s = now_s
        self.outbox.release()
        rx_poll = getattr(self._rx_filter, "poll", None)
        if rx_poll is not None:
            for datagram in rx_poll():
                self.counters.rx_datagrams += 1
                self._decode(datagram, now_s)

    def _decode(self, datagram: bytes, now_s: float) -> None:
        self._now_s = now_s
        stats = self.codec.stats
        bad_before = stats.rejected
        self._decoder.decode(datagram, self._on_message)
        self.counters.rx_bad += stats.rejected - bad_before

    def _on_message(
        self,
        msg_id: int,
        src_system: int,
        src_component: int,
        values: tuple[Any, ...] | None,
        frame: bytes | bytearray,
    ) -> None:
        """One checked message (the decoder's handler) at ``_now_s``: counted, applied.

        Traffic (ADSB_VEHICLE) is taken from anyone, the rest only from our
        vehicle; a value the handler refuses is counted ``rx_rejected``.
        """
        self.counters.rx_messages += 1
        now_s = self._now_s
        try:
            if msg_id == mavlink2.MAVLINK_MSG_ID_ADSB_VEHICLE:
                if values is not None:
                    report = messages.traffic_report(self.frame, now_s, *values)
                    if report is not None:
                        self.counters.adsb += 1
                        self.traffic.append(report)
                return
            if src_system != self.config.sysid:
                self.counters.rx_foreign += 1
                return
            if self._frame_sink is not None:
                self._frame_sink(now_s, bytes(frame))
            if src_component == AUTOPILOT_COMPID and not _lockstep_marker(msg_id, values):
                # Liveness: any frame of the autopilot but the lockstep "done at T", which is
                # the simulation's clock, not the link (an outage passes it:
                # docs/reliability.md).
                self.last_rx_s = now_s
            if not self.ever_connected and src_component == AUTOPILOT_COMPID:
                # First contact on any frame of the autopilot.
                self.last_heartbeat_s = now_s
                self._connect()
            if values is not None:
                handler = self._handlers.get(msg_id)
                if handler is not None:
                    handler(now_s, src_component, values)
        except _REJECTED:
            self.counters.rx_rejected += 1

    def on_host_done(self, done_ms: int, now_s: float) -> None:
        """The vehicle's host said "done at ``done_ms``" for all its vehicles (its channel's block).

        What the vehicle's own "done at T" from its autopilot would do, at
        ``now_s``: first contact if the link never came up, then the lockstep
        time (:mod:`mavlayer.host_step`). Not liveness, as the vehicle's own is not.
        """
        self.counters.rx_messages += 1
        if not self.ever_connected:
            self.last_heartbeat_s = now_s
            self._connect()
        self.telemetry.on_system_time(LOCKSTEP_UNIX_USEC, done_ms)

    def handle_message(self, msg: MAVLinkMessage, now_s: float) -> None:
        """Apply one decoded (pymavlink) message to the session's view of the vehicle."""
        msg_id = msg.get_msgId()
        names = HANDLED_FIELDS.get(msg_id)
        values = tuple(getattr(msg, n) for n in names) if names is not None else None
        self._now_s = now_s
        self._on_message(
            msg_id, msg.get_srcSystem(), msg.get_srcComponent(), values, msg.get_msgbuf()
        )

    def _on_statustext(self, _now_s: float, _component: int, values: tuple[Any, ...]) -> None:
        """Forward the vehicle's signing-refusal and departure texts as events."""
        severity, text = values[0], str(values[1])
        kind = messages.statustext_event(text)
        if kind is not None:
            self._event(kind, text=text, severity=int(severity))

    def _set_dialect(self, dialect: Dialect) -> None:
        self.dialect = dialect
        self.bring_up.configure(dialect.set_mode_params(ModeRole.CONTROL), dialect.setpoints_first)
        profile = dialect.profile(self.config.profile)
        self._writer = dialect.setpoint_writer(self.config.sysid, profile)

    def _on_heartbeat(self, now_s: float, component: int, values: tuple[Any, ...]) -> None:
        mav_type, base_mode, custom_mode, autopilot = values
        if component != AUTOPILOT_COMPID and mav_type == mavlink2.MAV_TYPE_GCS:
            return  # another GCS component of the vehicle's system, not its autopilot
        if self.dialect is None:
            self._set_dialect(dialect_for_autopilot(int(autopilot)))
        dialect = self.dialect
        assert dialect is not None
        self.counters.heartbeats += 1
        self.last_heartbeat_s = now_s
        self.armed = bool(base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
        previous = self.mode
        self.mode = dialect.mode(int(custom_mode))
        if not self.link_ok:
            self._connect()
        in_control = self.mode is not None and self.mode.role is ModeRole.CONTROL
        if self.bring_up.on_heartbeat(self.armed, in_control) and not self.released:
            # Failsafe (loiter) or a disarm: bring it back.
            self._event(dialect.left_control_event, mode=self.mode.name if self.mode else "unknown")
        elif (
            previous is not None
            and self.mode is not None
            and self.mode != previous
            and self.mode.role is not ModeRole.CONTROL
        ):
            # A mode the manager did not ask for (a GCS's RTL or LOITER, a mission's end,
            # a battery failsafe): reported; entering control has its own event.
            self._event("mode_changed", mode=self.mode.name, previous=previous.name)

    def _on_ack(self, _now_s: float, _component: int, values: tuple[Any, ...]) -> None:
        command, result = values
        self.acks.append((int(command), int(result)))
        outcome = self.bring_up.on_ack(int(command), int(result))
        if outcome is None or outcome is AckOutcome.IN_PROGRESS:
            return
        if outcome is AckOutcome.REFUSED:
            self.counters.commands_refused += 1
            return
        self.counters.commands_acked += 1
        if outcome is AckOutcome.ARMED:
            self.armed = True
        elif outcome is AckOutcome.OFFBOARD and self.dialect is not None:
            self.mode = self.dialect.control_mode
            self._event(self.dialect.control_event)

    def _connect(self) -> None:
        self.link_ok = True
        self.telemetry.restart_clock()  # the vehicle may have restarted its clock
        if self.ever_connected:
            self.counters.regains += 1
            self._event("link_regained")
        self.ever_connected = True
        self._streams_requested = False

    # --- sending ------------------------------------------------------------

    def set_command(self, command: VelocityCommand | None) -> None:
        """The setpoint to stream from now on (None: stop streaming)."""
        if command is not None and not (
            math.isfinite(command.speed_mps) and math.isfinite(command.turn_rate_rps)
        ):
            raise ValueError(f"non-finite command for sysid {command.sysid}")
        self._command = command

    def send_system_time(self, t_ms: int, sent_ms: int | None = None) -> None:
        """Lockstep clock master: ask the vehicle to step to ``t_ms`` (time_unix_usec 0).

        Sent last, after every frame batched this tick, then flushed; logged at
        T, or at ``sent_ms`` when it is sent earlier (pipelined lockstep).
        """
        self._now_s = (t_ms if sent_ms is None else sent_ms) / 1000.0
        self._send_fields(mavlink2.MAVLink_system_time_message, 0, int(t_ms))
        self.flush()

    def send_heartbeat(self) -> None:
        """One GCS HEARTBEAT."""
        self._send_fields(mavlink2.MAVLink_heartbeat_message, *messages.GCS_HEARTBEAT_FIELDS)

    def send_param_set(self, name: str, value: float) -> None:
        """PARAM_SET of a REAL32 parameter on the vehicle's autopilot component."""
        self._send(messages.param_set(self.config.sysid, name, value))

    def send_command_long(self, command: int, *params: float) -> None:
        """A fire-and-forget COMMAND_LONG (its ACK lands in :attr:`acks`)."""
        self.counters.commands_sent += 1
        self._send(messages.command_long(self.config.sysid, command, params))

    def release(self) -> None:
        """Stop commanding the vehicle (a GCS changed its mode): no setpoints, no bring-up."""
        self.released = True
        self._command = None
        self.bring_up.pending = None

    def resume(self) -> None:
        """Command the vehicle again after :meth:`release` (bring-up retakes control)."""
        self.released = False

    def request_mode(self, role: ModeRole) -> bool:
        """DO_SET_MODE to the dialect's mode for ``role``; False while the dialect is unknown."""
        if self.dialect is None:
            return False
        self.send_command_long(mavlink2.MAV_CMD_DO_SET_MODE, *self.dialect.set_mode_params(role))
        return True

    def inject_failure(self, instance: int, stuck: bool) -> None:
        """Servo MAV_CMD_INJECT_FAILURE; instance 1..4 = elevator, throttle, aileron, rudder."""
        self.send_command_long(
            mavlink2.MAV_CMD_INJECT_FAILURE, *messages.inject_failure_params(instance, stuck)
        )

    def flush(self) -> None:
        """Send the frames batched since the last flush as one datagram."""
        self.outbox.flush()

    def _send(self, msg: MAVLinkMessage) -> None:
        self._send_frame(self.codec.encode(msg))

    def _send_fields(self, msg_class: type[Any], *fields: Any) -> None:
        """Send ``msg_class(*fields)`` packed by the codec's struct path (same bytes)."""
        self._send_frame(self.codec.encode_fields(msg_class, fields))

    def _send_frame(self, frame: bytes) -> None:
        if self._frame_sink is not None:
            self._frame_sink(self._now_s, frame)
        self.outbox.put(frame)

    def _send_setpoint(self, now_s: float) -> None:
        cmd = self._command
        writer = self._writer
        if cmd is None or writer is None:
            return
        for out in writer.frames(now_s, round(now_s * 1000.0), cmd):
            if isinstance(out, tuple):
                self._send_fields(out[0], *out[1])
            else:
                self._send(out)
        self.counters.setpoints += 1

    def _request_streams(self) -> None:
        cfg = self.config
        for msg_id, interval_us in messages.stream_requests(
            cfg.telemetry_rate_hz, cfg.quiet_streams, cfg.clock_rate_hz
        ):
            self.send_command_long(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)
        self._streams_requested = True

    # --- the per-tick state machine ----------------------------------------

    def update(self, now_s: float) -> None:
        """Heartbeat, loss detection, bring-up sequence and setpoints at ``now_s``."""
        self._now_s = now_s
        cfg = self.config
        if (
            self._last_heartbeat_tx_s is None
            or now_s - self._last_heartbeat_tx_s >= cfg.heartbeat_period_s - 1e-9
        ):
            self.send_heartbeat()
            self._last_heartbeat_tx_s = now_s
        heard_s = self.last_rx_s if self.last_rx_s is not None else self.last_heartbeat_s
        if self.link_ok and heard_s is not None and now_s - heard_s > cfg.link_timeout_s:
            self.link_ok = False
            self.counters.losses += 1
            self.bring_up.lost()
            self._event("link_lost")
        if not self.link_ok:
            return
        if not self._streams_requested:
            self._request_streams()
        if not cfg.fly or self.dialect is None or self.released:
            return
        self.bring_up.begin(self.armed)
        # Setpoints flow before OFFBOARD is asked for (PX4 needs them first).
        period = 1.0 / cfg.setpoint_rate_hz
        if self._last_setpoint_s is None or now_s - self._last_setpoint_s >= period - 1e-9:
            self._send_setpoint(now_s)
            self._last_setpoint_s = now_s
        step = self.bring_up.next_step(now_s, streaming=self._command is not None)
        if step is None:
            return
        if step.give_up:
            self.counters.commands_timed_out += 1
            self._event("command_failed", command=step.command)
        else:
            self.send_command_long(step.command, *step.params)

    def _event(self, kind: str, **fields: object) -> None:
        log.info("vehicle %d: %s %s", self.config.sysid, kind, fields or "")
        if self._event_sink is not None:
            self._event_sink(
                {"time_s": self._now_s, "sysid": self.config.sysid, "event": kind, **fields}
            )
