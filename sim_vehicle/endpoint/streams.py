"""Telemetry streams: the schedule, message intervals, REQUEST_DATA_STREAM, REQUEST_MESSAGE.

Each vehicle streams the messages of :data:`mavlayer.profile.STREAM_IDS` at
the rates of its ``SR_*`` parameters (docs/mavlink-profile.md), plus a
HEARTBEAT every second. A GCS changes a rate with
MAV_CMD_SET_MESSAGE_INTERVAL (or the legacy REQUEST_DATA_STREAM, grouped as
ArduPilot does) and asks for one message with MAV_CMD_REQUEST_MESSAGE. The
messages themselves are built by :mod:`sim_vehicle.endpoint.telemetry` from
a per-step :class:`~sim_vehicle.endpoint.telemetry.Snapshot` of the fleet;
this module decides when, and for whom. Pure: simulation time only.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

from pymavlink.dialects.v20 import common as mavlink2

from mavlayer.profile import GCS_STREAM_RATES_HZ, MRAC_DEVIATION_NAME, MRAC_ERROR_NAME, STREAM_IDS
from mavlayer.udp import Address
from sim_vehicle.endpoint import battery, telemetry, telemetry_batch
from sim_vehicle.endpoint.fleet_frame import FleetFrame
from sim_vehicle.endpoint.params import STREAM_PARAMS
from sim_vehicle.endpoint.ports import ACCEPTED, DENIED, HostView
from sim_vehicle.endpoint.vehicle_endpoint import Message, Stream, VehicleEndpoint

HEARTBEAT_INTERVAL_MS = 1000
"""A HEARTBEAT per second of simulation time, whatever the streams."""
BATCH_MIN_VEHICLES = 8
"""From this many linear vehicles due a hot message in one step, build them at once."""
THROTTLE_PWM_LIMIT = 0.5
"""Throttle perturbation shown as full PWM swing in SERVO_OUTPUT_RAW."""

HOT_SNAPSHOT_IDS = frozenset(
    (
        mavlink2.MAVLINK_MSG_ID_ATTITUDE,
        mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        mavlink2.MAVLINK_MSG_ID_VFR_HUD,
    )
)
"""Streams built from the per-step :class:`~sim_vehicle.endpoint.telemetry.Snapshot`."""

LEGACY_STREAMS: dict[int, tuple[str, ...]] = {
    mavlink2.MAV_DATA_STREAM_EXTENDED_STATUS: (
        "SYS_STATUS",
        "GPS_RAW_INT",
        "MISSION_CURRENT",
        "EXTENDED_SYS_STATE",
    ),
    mavlink2.MAV_DATA_STREAM_RC_CHANNELS: ("SERVO_OUTPUT_RAW",),
    mavlink2.MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),
    mavlink2.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",),
    mavlink2.MAV_DATA_STREAM_EXTRA2: ("VFR_HUD",),
    mavlink2.MAV_DATA_STREAM_EXTRA3: ("BATTERY_STATUS",),
}
"""REQUEST_DATA_STREAM groups (ArduPilot's grouping) -> our streams."""


def interval_ms(rate_hz: float) -> int:
    """A stream's interval for a rate in Hz; 0 (off) for a rate that is not positive."""
    if not (math.isfinite(rate_hz) and rate_hz > 0.0):
        return 0
    return max(1, round(1000.0 / rate_hz))


def stream_name(msg_id: float) -> str | None:
    """The stream of message id ``msg_id`` (a command parameter), None if not streamable."""
    if not math.isfinite(msg_id):
        return None
    for name, mid in STREAM_IDS.items():
        if mid == int(msg_id):
            return name
    return None


def default_streams(ep: VehicleEndpoint, gcs_streams: bool = True) -> None:
    """Give ``ep`` every stream at the rate of its ``SR_*`` parameter, and the ground-station
    streams (:data:`mavlayer.profile.GCS_STREAM_RATES_HZ`) on or off (a GCS may turn them on)."""
    for pname, msg_name in STREAM_PARAMS.items():
        ep.streams[msg_name] = Stream(interval_ms(ep.params.get(pname)))
    for msg_name, rate_hz in GCS_STREAM_RATES_HZ.items():
        ep.streams[msg_name] = Stream(interval_ms(rate_hz) if gcs_streams else 0)


def default_interval_ms(ep: VehicleEndpoint, name: str) -> int:
    """The default interval of stream ``name`` (its ``SR_*`` parameter's, or the GCS rate)."""
    rate_hz = GCS_STREAM_RATES_HZ.get(name)
    if rate_hz is not None:
        return interval_ms(rate_hz)
    pname = next(k for k, v in STREAM_PARAMS.items() if v == name)
    return interval_ms(ep.params.get(pname))


class Streams:
    """Builds each vehicle's telemetry and queues what falls due at every inner step."""

    def __init__(self, host: HostView, endpoints: Sequence[VehicleEndpoint]) -> None:
        self._host = host
        self._endpoints = endpoints
        self._snapshots: dict[int, telemetry.Snapshot] = {}
        self._geodetics: dict[int, tuple[int, tuple[float, float, float]]] = {}
        """Per vehicle: (time_ms, its geodetic position then), shared by snapshot and batch."""
        self._frame: FleetFrame | None = None
        """The fleet's state for the emission in progress (:meth:`emit_all`), else None."""
        self._linear: dict[int, bool] = {}
        """Per vehicle: True on the paper's linear airframe (telemetry from eq 1 as always)."""
        self.battery_config = battery.BatteryConfig()
        """The packs' configuration (BATTERY_STATUS); set by the host."""
        self.mission_current: Callable[[VehicleEndpoint], telemetry.Fields] | None = None
        """MISSION_CURRENT's builder (the mission protocol's); set by the host."""

    def _is_linear(self, i: int) -> bool:
        linear = self._linear.get(i)
        if linear is None:
            linear = self._linear[i] = self._host.fleet.airframe_of(i) == "linear"
        return linear

    # ------------------------------------------------------------ building

    def clear_snapshots(self) -> None:
        """Forget the cached snapshots (the clock jumped)."""
        self._snapshots.clear()
        self._geodetics.clear()

    def _fleet_frame(self) -> FleetFrame:
        """The open emission's frame, or a fresh one (a request between steps)."""
        frame = self._frame
        return frame if frame is not None else FleetFrame(self._host.fleet)

    def snapshot(self, i: int) -> telemetry.Snapshot:
        """Vehicle i's telemetry state now (built once per vehicle and inner step)."""
        cached = self._snapshots.get(i)
        if cached is not None and cached.time_boot_ms == self._host.time_ms:
            return cached
        snap = self._make_snapshot(i, self._fleet_frame())
        self._snapshots[i] = snap
        return snap

    def _geodetic(
        self, i: int, north_m: float, east_m: float, down_m: float
    ) -> tuple[float, float, float]:
        """Vehicle i's (lat, lon, alt) now: its conversion runs once per inner step."""
        now_ms = self._host.time_ms
        cached = self._geodetics.get(i)
        if cached is not None and cached[0] == now_ms:
            return cached[1]
        lla = self._endpoints[i].to_geodetic(north_m, east_m, down_m)
        self._geodetics[i] = (now_ms, lla)
        return lla

    def _make_snapshot(self, i: int, frame: FleetFrame) -> telemetry.Snapshot:
        north_l, east_l, down_l, heading, speed, bank, pitch, p, q, r, turn = frame.kinematic()
        north, east, down = north_l[i], east_l[i], down_l[i]
        lat, lon, alt = self._geodetic(i, north, east, down)
        snap = telemetry.Snapshot(
            time_boot_ms=self._host.time_ms,
            north_m=north,
            east_m=east,
            down_m=down,
            lat_deg=lat,
            lon_deg=lon,
            alt_amsl_m=alt,
            heading_rad=heading[i],
            airspeed_mps=speed[i],
            bank_rad=bank[i],
            pitch_rad=pitch[i],
            roll_rate_rps=p[i],
            pitch_rate_rps=q[i],
            yaw_rate_rps=r[i],
            turn_rate_rps=turn[i],
        )
        if self._is_linear(i):
            return snap  # eq 1's velocity and climb, as always
        # A JSBSim vehicle: ground velocity and climb from the airframe, body yaw apart
        # from the course, pitch absolute (the linear airframe's telemetry stays eq 1's).
        climb, v_north, v_east, yaw, _ = frame.nonlinear()
        return dataclasses.replace(
            snap,
            climb_mps=climb[i],
            ground_velocity_mps=(v_north[i], v_east[i]),
            yaw_rad=yaw[i],
        )

    def build(self, ep: VehicleEndpoint, msg_id: int) -> Message | None:
        """Build message ``msg_id`` for ``ep`` now; None if we cannot produce it."""
        ident = ep.identity
        if msg_id == mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return telemetry.autopilot_version(ep.sysid)
        if msg_id == mavlink2.MAVLINK_MSG_ID_HOME_POSITION:
            return telemetry.home_position(
                ident.home_lat_deg, ident.home_lon_deg, ident.home_alt_m, self._host.time_ms
            )
        fields = self.build_fields(ep, msg_id)
        if fields is not None:
            return telemetry.build(fields)
        if msg_id == mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS:
            cfg, state = self.battery_config, ep.battery
            voltage = state.voltage_v
            if not math.isfinite(voltage):
                voltage = cfg.cells * cfg.cell_full_v
            return telemetry.build(
                telemetry.battery_status_fields(
                    cells=cfg.cells,
                    voltage_v=voltage,
                    current_a=state.current_a,
                    consumed_mah=state.consumed_mah,
                    remaining_frac=battery.remaining(cfg, state),
                    charge_state=battery.charge_state(cfg, state),
                )
            )
        return None

    def build_fields(self, ep: VehicleEndpoint, msg_id: int) -> telemetry.Fields | None:
        """The hot messages as ``(class, values)``; None for the others."""
        i = ep.index
        if msg_id == mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
            return telemetry.heartbeat_fields(ep.mode, ep.armed)
        frame = self._fleet_frame()
        if msg_id == mavlink2.MAVLINK_MSG_ID_SYS_STATUS:
            faulted = frame.faulted(i)
            departed = bool(ep.counters.departures)
            return telemetry.sys_status_fields(
                rejected=ep.rejected, faulted=faulted, departed=departed
            )
        if msg_id == mavlink2.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW:
            e, t, a, r = frame.actuator_rad(i)
            limit = math.radians(ep.params.get("FW_SURF_LIM"))
            return telemetry.servo_output_raw_fields(
                self._host.time_ms, (e, t, a, r), limit, THROTTLE_PWM_LIMIT
            )
        if msg_id not in HOT_SNAPSHOT_IDS:
            return self._gcs_fields(ep, msg_id)
        snap = self.snapshot(i)
        if msg_id == mavlink2.MAVLINK_MSG_ID_ATTITUDE:
            return telemetry.attitude_fields(snap)
        if msg_id == mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            return telemetry.global_position_int_fields(snap, ep.identity.home_alt_m)
        if msg_id == mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return telemetry.local_position_ned_fields(snap)
        if not self._is_linear(i):
            return telemetry.vfr_hud_fields(snap, frame.nonlinear()[4][i])
        throttle = 0.5 + 0.5 * frame.actuator_rad(i)[1] / THROTTLE_PWM_LIMIT
        return telemetry.vfr_hud_fields(snap, min(max(throttle, 0.0), 1.0))

    def _gcs_fields(self, ep: VehicleEndpoint, msg_id: int) -> telemetry.Fields | None:
        """GPS_RAW_INT, EXTENDED_SYS_STATE, MISSION_CURRENT; None for others (BATTERY_STATUS
        has numeric arrays, which the fast path does not pack: :meth:`build` builds it)."""
        fleet, i = self._host.fleet, ep.index
        if msg_id == mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT:
            return telemetry.gps_raw_int_fields(self.snapshot(i), bool(fleet.crashed[i]))
        if msg_id == mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return telemetry.extended_sys_state_fields(not bool(fleet.crashed[i]))
        if msg_id == mavlink2.MAVLINK_MSG_ID_MISSION_CURRENT and self.mission_current is not None:
            return self.mission_current(ep)
        return None

    def mrac_fields(self, ep: VehicleEndpoint) -> tuple[telemetry.Fields, telemetry.Fields]:
        """The MRAC status pair: MRAC_DEV (gains from nominal) and MRAC_ERR (eq 14 error)."""
        now_ms = self._host.time_ms
        gain_norm, error_norm = self._fleet_frame().mrac_norms(ep.index)
        return (
            telemetry.named_value_float_fields(now_ms, MRAC_DEVIATION_NAME, gain_norm),
            telemetry.named_value_float_fields(now_ms, MRAC_ERROR_NAME, error_norm),
        )

    # ---------------------------------------------------------- scheduling

    def emit_all(self, now_ms: int) -> int:
        """:meth:`emit_due` for every vehicle, reading the fleet once (:class:`FleetFrame`).

        First each vehicle's due messages are listed (its schedule moves on as in
        :meth:`emit_due`); with at least :data:`BATCH_MIN_VEHICLES` linear vehicles
        due a hot message, those messages are built for all of them at once
        (:mod:`~sim_vehicle.endpoint.telemetry_batch`: the same values); then each
        vehicle's messages are queued in its order. Returns the earliest time at
        which a vehicle's next message falls due, as the schedules stand then.
        """
        self._frame = FleetFrame(self._host.fleet)
        try:
            due = [
                (ep, ids)
                for ep in self._endpoints
                # Most inner steps nothing is due: two comparisons, no call.
                if (now_ms >= ep.next_heartbeat_ms or now_ms >= ep.next_stream_ms)
                and (ids := self._due_ids(ep, now_ms))
            ]
            rows = self._batch_rows(due)
            for ep, ids in due:
                self._send_due(ep, ids, rows)
        finally:
            self._frame = None
        return min(min(ep.next_heartbeat_ms, ep.next_stream_ms) for ep in self._endpoints)

    def emit_due(self, ep: VehicleEndpoint, now_ms: int) -> None:
        """Queue the HEARTBEAT and every stream that fell due at ``now_ms``."""
        ids = self._due_ids(ep, now_ms)
        if ids:
            self._send_due(ep, ids, {})

    def _due_ids(self, ep: VehicleEndpoint, now_ms: int) -> list[int]:
        """The ids of ``ep``'s messages due at ``now_ms`` in queue order; moves the schedule."""
        ids: list[int] = []
        if now_ms >= ep.next_heartbeat_ms:
            ids.append(mavlink2.MAVLINK_MSG_ID_HEARTBEAT)
            ep.next_heartbeat_ms = now_ms + HEARTBEAT_INTERVAL_MS
        if now_ms < ep.next_stream_ms:
            return ids  # nothing due: most inner steps end here
        next_ms = now_ms + 10**9
        for name, stream in ep.streams.items():
            if stream.interval_ms <= 0:
                continue
            if now_ms >= stream.next_ms:
                ids.append(STREAM_IDS[name])
                # Keep the phase; if we fell far behind, restart from now.
                stream.next_ms += stream.interval_ms
                if stream.next_ms <= now_ms:
                    stream.next_ms = now_ms + stream.interval_ms
            next_ms = min(next_ms, stream.next_ms)
        ep.next_stream_ms = next_ms
        return ids

    def _send_due(
        self, ep: VehicleEndpoint, ids: list[int], rows: dict[int, dict[int, telemetry.Fields]]
    ) -> None:
        """Queue ``ep``'s due messages (``rows``: what was built for the fleet at once)."""
        for msg_id in ids:
            if msg_id == mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT:
                for pair in self.mrac_fields(ep):
                    ep.send_fields(pair)
            elif (batch := rows.get(msg_id)) is not None and ep.index in batch:
                ep.send_fields(batch[ep.index])
            elif (fields := self.build_fields(ep, msg_id)) is not None:
                ep.send_fields(fields)
            elif (msg := self.build(ep, msg_id)) is not None:
                ep.send(msg)

    def _linear_columns(self, eps: list[VehicleEndpoint]) -> telemetry_batch.LinearColumns:
        """The snapshot values of ``eps`` as columns, without building their snapshots."""
        north, east, down, heading, speed, bank, pitch, p, q, r, _ = self._fleet_frame().kinematic()
        idx = [ep.index for ep in eps]
        geo = [self._geodetic(i, north[i], east[i], down[i]) for i in idx]
        values = {
            "north_m": [north[i] for i in idx],
            "east_m": [east[i] for i in idx],
            "down_m": [down[i] for i in idx],
            "lat_deg": [g[0] for g in geo],
            "lon_deg": [g[1] for g in geo],
            "alt_amsl_m": [g[2] for g in geo],
            "heading_rad": [heading[i] for i in idx],
            "airspeed_mps": [speed[i] for i in idx],
            "bank_rad": [bank[i] for i in idx],
            "pitch_rad": [pitch[i] for i in idx],
            "roll_rate_rps": [p[i] for i in idx],
            "pitch_rate_rps": [q[i] for i in idx],
            "yaw_rate_rps": [r[i] for i in idx],
            "climb_mps": [0.0] * len(idx),  # the linear airframe's (Snapshot's default)
        }
        return telemetry_batch.LinearColumns([self._host.time_ms] * len(idx), values)

    def _batch_rows(
        self, due: list[tuple[VehicleEndpoint, list[int]]]
    ) -> dict[int, dict[int, telemetry.Fields]]:
        """The hot messages of the linear vehicles due one, built at once: id -> index -> fields.

        Empty below :data:`BATCH_MIN_VEHICLES` (numpy's per-call cost would exceed
        the per-vehicle builders'). Each vehicle's snapshot is its own
        (:meth:`snapshot`), so its geodetic conversion runs as it would alone.
        """
        wanted = [
            (ep, hot)
            for ep, ids in due
            if (hot := HOT_SNAPSHOT_IDS.intersection(ids)) and self._is_linear(ep.index)
        ]
        if len(wanted) < BATCH_MIN_VEHICLES:
            return {}
        eps = [ep for ep, _ in wanted]
        cols = self._linear_columns(eps)
        needed = set().union(*(hot for _, hot in wanted))
        built: dict[int, list[telemetry.Fields]] = {}
        if mavlink2.MAVLINK_MSG_ID_ATTITUDE in needed:
            built[mavlink2.MAVLINK_MSG_ID_ATTITUDE] = telemetry_batch.attitude_rows(cols)
        if mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT in needed:
            homes = [ep.identity.home_alt_m for ep in eps]
            built[mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT] = (
                telemetry_batch.global_position_int_rows(cols, homes)
            )
        if mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED in needed:
            built[mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED] = (
                telemetry_batch.local_position_ned_rows(cols)
            )
        if mavlink2.MAVLINK_MSG_ID_VFR_HUD in needed:
            frame = self._fleet_frame()
            throttle = [
                min(max(0.5 + 0.5 * frame.actuator_rad(ep.index)[1] / THROTTLE_PWM_LIMIT, 0.0), 1.0)
                for ep in eps
            ]
            built[mavlink2.MAVLINK_MSG_ID_VFR_HUD] = telemetry_batch.vfr_hud_rows(cols, throttle)
        indices = [ep.index for ep in eps]
        return {msg_id: dict(zip(indices, fields, strict=True)) for msg_id, fields in built.items()}

    def set_rate_param(self, ep: VehicleEndpoint, name: str) -> None:
        """Restart the stream of ``SR_*`` parameter ``name`` at its (new) rate."""
        stream = ep.streams[STREAM_PARAMS[name]]
        stream.interval_ms = interval_ms(ep.params.get(name))
        stream.next_ms = self._host.time_ms + stream.interval_ms
        ep.next_stream_ms = 0  # rescan the streams at the next step

    # ------------------------------------------------------------ messages

    def on_request_data_stream(self, ep: VehicleEndpoint, msg: Message, _addr: Address) -> None:
        """REQUEST_DATA_STREAM: start or stop a legacy group (or all) at a rate."""
        stream_id = int(msg.req_stream_id)
        rate_hz = float(msg.req_message_rate)
        names: tuple[str, ...]
        if stream_id == mavlink2.MAV_DATA_STREAM_ALL:
            names = tuple(ep.streams)
        else:
            names = LEGACY_STREAMS.get(stream_id, ())
        if not names:
            ep.counters.ignored_messages += 1
            return
        for name in names:
            stream = ep.streams[name]
            on = int(msg.start_stop) != 0 and rate_hz > 0
            stream.interval_ms = max(self._host.dt_ms, round(1000.0 / rate_hz)) if on else 0
            stream.next_ms = self._host.time_ms + stream.interval_ms
            ep.next_stream_ms = 0  # rescan the streams at the next step

    # ------------------------------------------------------------ commands

    def cmd_set_interval(self, ep: VehicleEndpoint, p: list[float], _out: list[Message]) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: param1 message id, param2 us (-1 off, 0 default)."""
        name = stream_name(p[0])
        if name is None or not math.isfinite(p[1]):
            return DENIED
        interval_us = p[1]
        stream = ep.streams[name]
        if interval_us == -1.0:
            stream.interval_ms = 0
        elif interval_us == 0.0:
            stream.interval_ms = default_interval_ms(ep, name)
        elif interval_us > 0.0:
            stream.interval_ms = max(self._host.dt_ms, round(interval_us / 1000.0))
        else:
            return DENIED
        stream.next_ms = self._host.time_ms + stream.interval_ms
        ep.next_stream_ms = 0  # rescan the streams at the next step
        return ACCEPTED

    def cmd_get_interval(self, ep: VehicleEndpoint, p: list[float], out: list[Message]) -> int:
        """MAV_CMD_GET_MESSAGE_INTERVAL: answered with MESSAGE_INTERVAL (-1 us = off)."""
        name = stream_name(p[0])
        if name is None:
            return DENIED
        interval = ep.streams[name].interval_ms
        interval_us = interval * 1000 if interval > 0 else -1
        out.append(mavlink2.MAVLink_message_interval_message(STREAM_IDS[name], interval_us))
        return ACCEPTED

    def cmd_request_message(self, ep: VehicleEndpoint, p: list[float], out: list[Message]) -> int:
        """MAV_CMD_REQUEST_MESSAGE: one message now (NAMED_VALUE_FLOAT = the MRAC pair)."""
        if not math.isfinite(p[0]):
            return DENIED
        msg_id = int(p[0])
        if msg_id == mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT:
            out.extend(telemetry.build(f) for f in self.mrac_fields(ep))
            return ACCEPTED
        msg = self.build(ep, msg_id)
        if msg is None:
            return DENIED
        out.append(msg)
        return ACCEPTED

    def cmd_capabilities(self, ep: VehicleEndpoint, _p: list[float], out: list[Message]) -> int:
        """MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: answered with AUTOPILOT_VERSION."""
        out.append(telemetry.autopilot_version(ep.sysid))
        return ACCEPTED

    def cmd_protocol_version(
        self, _ep: VehicleEndpoint, _p: list[float], out: list[Message]
    ) -> int:
        """MAV_CMD_REQUEST_PROTOCOL_VERSION: answered with PROTOCOL_VERSION (MAVLink 2)."""
        out.append(telemetry.ProtocolVersionMessage())
        return ACCEPTED

    def on_timesync(self, ep: VehicleEndpoint, msg: Message, addr: Address) -> None:
        """TIMESYNC: a request (``tc1`` 0) is answered with our time in ``tc1``, ns.

        Our time is the simulation's (``time_boot_ms``), as PX4 answers with its
        boot time; a reply to someone else's request (``tc1`` set) is ignored.
        """
        if int(msg.tc1) != 0:
            ep.counters.ignored_messages += 1
            return
        ep.send(telemetry.timesync_reply(self._host.time_ms * 1_000_000, int(msg.ts1)), addr)
