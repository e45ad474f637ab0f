"""The simulated vehicles' MAVLink 2 endpoint: one fleet, one endpoint per vehicle.

:class:`VehicleHost` owns a :class:`~sim_vehicle.dynamics.fleet.Fleet` of
n >= 1 vehicles and one :class:`~sim_vehicle.endpoint.vehicle_endpoint.VehicleEndpoint`
per vehicle (its own sysid, codec, parameters, mode, streams and counters),
and composes the microservices that act on them, cut as MAVSDK and Skybrush
cut theirs:

- :mod:`~sim_vehicle.endpoint.dispatch`: datagram -> messages -> handler;
- :mod:`~sim_vehicle.endpoint.commands`: COMMAND_LONG/INT, the command table, COMMAND_ACK;
- :mod:`~sim_vehicle.endpoint.param_protocol`: PARAM_REQUEST_LIST/READ, PARAM_SET;
- :mod:`~sim_vehicle.endpoint.offboard`: arming, modes, setpoints, the failsafe;
- :mod:`~sim_vehicle.endpoint.streams`: telemetry scheduling, message intervals;
- :mod:`~sim_vehicle.endpoint.lockstep`: SYSTEM_TIME step requests and "done at T";
- :mod:`~sim_vehicle.endpoint.failures`: MAV_CMD_INJECT_FAILURE and timed faults;
- :mod:`~sim_vehicle.endpoint.mission`: mission, fence and rally upload/download/clear;
- :mod:`~sim_vehicle.endpoint.navigator`: AUTO (the flight plan) and RTL navigation;
- :mod:`~sim_vehicle.endpoint.battery`: the simulated pack and its failsafe;
- :mod:`~sim_vehicle.endpoint.status`: departure and signing-refusal reports.

It is pure apart from the bytes it queues: :meth:`VehicleHost.handle_datagram`
takes a datagram, and :meth:`VehicleHost.step_to_ms` advances the physics,
with the telemetry that falls due queued per endpoint in ``outbox`` as
``(frame, address | None)`` (None = every peer). The thin loops that move
those bytes over UDP are :mod:`sim_vehicle.endpoint.loops`.

Behaviour is docs/mavlink-profile.md (PX4 modes, the vehicle's messages) and
docs/lockstep.md (lockstep over SYSTEM_TIME). The vehicle is airborne from
the start; arming gates OFFBOARD only (there is no engine or ground model).
It starts in MANUAL (wings level at trim speed), which keeps a scenario's
start geometry until the manager takes over.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import replace

from mavlayer.codec import MavlinkCodec
from mavlayer.geodesy import GeodeticFn, LinearisedGeodetic, wgs84_geodetic
from mavlayer.host_step import HOST_COMPID, HOST_SYSID, HostStepCodec
from mavlayer.profile import MAX_VEHICLE_SYSID, VEHICLE_COMPID
from mavlayer.udp import Address
from sim_vehicle.endpoint.battery import BatteryConfig, BatteryMonitor
from sim_vehicle.endpoint.commands import Commands, ardupilot_command_table, command_table
from sim_vehicle.endpoint.dispatch import Dispatcher, message_handlers
from sim_vehicle.endpoint.errors import EndpointError
from sim_vehicle.endpoint.failures import FailureInjection
from sim_vehicle.endpoint.guided import START_MODE, Guided
from sim_vehicle.endpoint.lockstep import Lockstep
from sim_vehicle.endpoint.mission import MissionProtocol
from sim_vehicle.endpoint.offboard import Offboard
from sim_vehicle.endpoint.param_protocol import ParamProtocol
from sim_vehicle.endpoint.params import ParamTable
from sim_vehicle.endpoint.ports import NEVER_MS, FleetLike, FlightControl
from sim_vehicle.endpoint.status import StatusReports
from sim_vehicle.endpoint.streams import Streams, default_streams
from sim_vehicle.endpoint.telemetry import Snapshot
from sim_vehicle.endpoint.vehicle_endpoint import VehicleEndpoint, VehicleIdentity

logger = logging.getLogger(__name__)

HOUSEKEEPING_MS = 50
"""How often (simulation time) a vehicle's slow work is looked at: the mission upload's
retries and timeout, the battery's next sample. Between, a step costs one comparison."""


class VehicleHost:
    """n simulated vehicles (one Fleet) and their MAVLink endpoints.

    ``endpoints[i]`` speaks for ``fleet`` vehicle i. Time is kept as integer
    milliseconds (``time_ms``) so that lockstep is exact; the fleet's inner
    step must be a whole number of milliseconds. The host keeps the clock
    and the order of every inner step; the microservices keep the rules.
    """

    def __init__(
        self,
        fleet: FleetLike,
        identities: Sequence[VehicleIdentity],
        *,
        params: Sequence[ParamTable] | None = None,
        geodetic: Sequence[GeodeticFn] | None = None,
        codecs: Sequence[MavlinkCodec] | None = None,
        speed_bounds_mps: tuple[float, float] = (0.0, math.inf),
        max_bank_rad: float = math.radians(80.0),
        adopt_first_lockstep: bool = False,
        autopilot: str = "px4",
        gcs_streams: bool = True,
        battery: BatteryConfig | None = None,
    ) -> None:
        if len(identities) != fleet.n or fleet.n < 1:
            raise EndpointError("one identity per fleet vehicle is needed")
        sysids = [ident.sysid for ident in identities]
        if len(set(sysids)) != len(sysids) or not all(1 <= s <= MAX_VEHICLE_SYSID for s in sysids):
            raise EndpointError(f"sysids must be unique and in 1..{MAX_VEHICLE_SYSID}: {sysids}")
        dt_ms = fleet.dt_s * 1000.0
        if dt_ms < 1.0 or abs(dt_ms - round(dt_ms)) > 1e-9:
            raise EndpointError(f"inner step must be a whole number of ms, got {fleet.dt_s} s")
        self.fleet = fleet
        self.dt_ms = round(dt_ms)
        self.time_ms = 0
        self._checks_due_ms = -1
        """The earliest step at which a vehicle's check can act (:meth:`_check_vehicles`)."""
        self._telemetry_due_ms = -1
        """The earliest step at which a vehicle's telemetry falls due (:meth:`Streams.emit_all`)."""
        self.started = False
        """True once the physics has advanced or a lockstep request was accepted."""
        if autopilot not in ("px4", "ardupilot"):
            raise EndpointError(f"unknown autopilot dialect {autopilot!r}")
        self.autopilot = autopilot
        """The dialect every hosted vehicle speaks: ``px4`` or ``ardupilot``."""
        self.gcs_streams = gcs_streams
        """Whether GPS_RAW_INT, BATTERY_STATUS, EXTENDED_SYS_STATE, MISSION_CURRENT stream by
        default (real time: yes; lockstep: off, so that runs keep their bytes)."""
        self.endpoints: list[VehicleEndpoint] = []
        self.streams = Streams(self, self.endpoints)
        self.missions = MissionProtocol(self, autopilot)
        self.streams.mission_current = self.missions.current_fields
        guided: Guided | None = None
        offboard: Offboard | None = None
        flight: FlightControl
        if autopilot == "ardupilot":
            flight = guided = Guided(self, self.missions)
            rtl = guided.return_to_launch
        else:
            flight = offboard = Offboard(self, self.missions)
            rtl = offboard.return_to_launch
        self.offboard = flight
        """The flight-control service of the dialect (PX4's Offboard, ArduPlane's Guided)."""
        battery_config = battery if battery is not None else BatteryConfig()
        self.streams.battery_config = battery_config
        self.battery = BatteryMonitor(self, self.endpoints, battery_config, autopilot, rtl)
        """The simulated packs and the dialect's low-battery failsafe."""
        self.failures = FailureInjection(self, self.endpoints)
        self.param_protocol = ParamProtocol(
            self,
            self.offboard,
            self.streams,
            speed_bounds_mps=speed_bounds_mps,
            max_bank_rad=max_bank_rad,
        )
        self.lockstep = Lockstep(self, self.endpoints, adopt_first=adopt_first_lockstep)
        self._host_step = HostStepCodec(HOST_SYSID, HOST_COMPID)
        self.host_step_refused = 0
        """Host channel blocks of the host's own (sysid 0) without a lockstep request."""
        self.status = StatusReports(self, self.endpoints, self.streams)
        if guided is not None:
            table = ardupilot_command_table(guided, self.failures, self.streams, self.missions)
        else:
            assert offboard is not None
            table = command_table(offboard, self.failures, self.streams, self.missions)
        self.commands = Commands(table)
        self.dispatcher = Dispatcher(
            self.endpoints,
            message_handlers(
                self.commands,
                self.offboard,
                self.param_protocol,
                self.lockstep,
                self.streams,
                self.missions,
            ),
            self.status,
            flight=guided,
        )
        for i, ident in enumerate(identities):
            params_table = params[i] if params is not None else ParamTable()
            geo = (
                geodetic[i]
                if geodetic is not None
                else LinearisedGeodetic(
                    wgs84_geodetic(ident.home_lat_deg, ident.home_lon_deg, ident.home_alt_m)
                )
            )
            codec = codecs[i] if codecs is not None else MavlinkCodec(ident.sysid, VEHICLE_COMPID)
            ep = VehicleEndpoint(i, ident, codec, params_table, geo)
            if guided is not None:
                ep.mode = START_MODE
            default_streams(ep, gcs_streams)
            self.endpoints.append(ep)
            fleet.set_adaptive(i, params_table.get("FTC_MRAC_EN") >= 0.5)
            self.offboard.command_for_mode(ep)

    # ----------------------------------------------------------------- time

    def step_to_ms(self, t_ms: int) -> int:
        """Step the physics while the next inner step is not past ``t_ms``; returns steps.

        At every inner step: timed faults, setpoint timeouts, the fleet step,
        then the telemetry that fell due, stamped with that step's time.
        After the last: departures, then the signing reports that are due.
        """
        steps = 0
        # What happened since the last call (datagrams handled, a test's hand) may have
        # moved any vehicle's schedule: the first step looks at every vehicle.
        self._checks_due_ms = self._telemetry_due_ms = -1
        while self.time_ms + self.dt_ms <= t_ms:
            self._step_once()
            steps += 1
        if steps:
            self.started = True
            self.status.check_departures()
            self.status.report_signing_due()
        return steps

    def step_to(self, t_s: float) -> int:
        """:meth:`step_to_ms` with a time in seconds (floored to whole ms)."""
        return self.step_to_ms(math.floor(t_s * 1000.0 + 1e-6))

    def _step_once(self) -> None:
        """One inner step: the vehicles' checks when one can act, the fleet, due telemetry.

        Within one :meth:`step_to_ms` nothing but the step's own work changes a
        vehicle's schedules (timed faults, housekeeping, the dialect's setpoint
        checks, the streams), so the host keeps the earliest time at which any of
        them can act and skips the per-vehicle loops before it: the same actions
        at the same steps, one comparison on the steps between (four in five at
        a 20 Hz tick).
        """
        now = self.time_ms
        if now >= self._checks_due_ms:
            self._checks_due_ms = self._check_vehicles(now)
        self.fleet.step()
        self.time_ms = now + self.dt_ms
        if self.time_ms >= self._telemetry_due_ms:
            self._telemetry_due_ms = self.streams.emit_all(self.time_ms)

    def _check_vehicles(self, now: int) -> int:
        """Timed faults, housekeeping and the setpoint checks at ``now``; returns the next
        time at which one of them can act (a lower bound, never later)."""
        failures, flight, missions = self.failures, self.offboard, self.missions
        battery = self.battery
        next_ms = NEVER_MS
        for ep in self.endpoints:
            if ep.faults:  # most vehicles have no timed fault: skip the call
                failures.run_timed(ep, now)
                for fault in ep.faults:
                    if not fault.done and fault.at_ms < next_ms:
                        next_ms = fault.at_ms
            if now >= ep.next_housekeeping_ms:
                ep.next_housekeeping_ms = now + HOUSEKEEPING_MS
                if ep.mission.upload is not None:
                    missions.check_timeouts(ep, now)
                if now >= ep.battery.next_ms:
                    battery.update(ep, now)
            flight.check_setpoint_timeout(ep, now)
            due = flight.next_check_ms(ep, now)
            if ep.next_housekeeping_ms < due:
                due = ep.next_housekeeping_ms
            if due < next_ms:
                next_ms = due
        return next_ms

    def emit_initial(self) -> None:
        """Queue a first HEARTBEAT and every stream at time 0 (a GCS sees us at once)."""
        self.streams.emit_all(self.time_ms)

    def adopt_start_ms(self, t_ms: int) -> None:
        """Start the clock at ``t_ms`` (floored to the inner step) without computing physics.

        For a lockstep participant that has never been stepped: the state it
        was started with is its state at ``t_ms``. Every schedule kept in
        simulation time (heartbeat, streams, text rate limits, the last
        setpoint's arrival) moves along; timed faults keep their absolute
        times. Raises :class:`EndpointError` once the physics has advanced.
        """
        if self.started:
            raise EndpointError("the start time can only be set before the first step")
        start = t_ms - t_ms % self.dt_ms
        shift = start - self.time_ms
        if shift <= 0:
            return
        self.time_ms = start
        self.started = True
        self.streams.clear_snapshots()
        for ep in self.endpoints:
            ep.next_heartbeat_ms += shift
            ep.next_housekeeping_ms += shift
            ep.battery.next_ms += shift
            ep.next_stream_ms = 0
            for stream in ep.streams.values():
                stream.next_ms += shift
            ep.last_reject_text_ms += shift
            ep.last_signing_text_ms += shift
            if ep.setpoint is not None:
                ep.setpoint = replace(ep.setpoint, time_ms=ep.setpoint.time_ms + shift)
        logger.info("lockstep start adopted at %d ms", start)

    # ----------------------------------------------------------- datagrams

    def handle_datagram(self, data: bytes, addr: Address, vehicle: int = 0) -> None:
        """Decode one datagram for ``endpoints[vehicle]`` and act on every valid message.

        Never raises on bad input: it is counted in the codec's stats or the
        endpoint's counters. A SYSTEM_TIME lockstep request is only noted
        here; :meth:`finish_lockstep` steps and answers it.
        """
        self.dispatcher.handle_datagram(data, addr, vehicle)

    def handle_host_step(self, data: bytes, peer: Address) -> bool:
        """The host channel's own block from ``peer``: a step request for every hosted vehicle.

        Each vehicle notes it as if it had come in its own block (the peer
        becomes its telemetry peer); :meth:`take_host_done` gives the one
        "done at T" owed for it. A block without a lockstep ``SYSTEM_TIME``
        is counted in ``host_step_refused`` and ignored; returns whether one was.
        """
        target = self._host_step.decode(data)
        if target is None:
            self.host_step_refused += 1
            return False
        for ep in self.endpoints:
            ep.add_peer(peer)
        self.lockstep.on_host_step(target)
        return True

    def take_host_done(self) -> bytes | None:
        """The frame of the host-wide "done at T" owed since the last call, or None."""
        done_ms = self.lockstep.take_host_done()
        return None if done_ms is None else self._host_step.encode(done_ms)

    # ------------------------------------------------------------ lockstep

    def pending_lockstep_ms(self) -> int | None:
        """The latest lockstep time requested (by any vehicle) since its answer, if any."""
        return self.lockstep.pending_ms()

    def discard_lockstep(self) -> None:
        """Forget lockstep requests (a real-time vehicle does not follow them)."""
        self.lockstep.discard()

    def lockstep_ready(self) -> bool:
        """True when :meth:`finish_lockstep` can answer without waiting (see Lockstep.ready)."""
        return self.lockstep.ready()

    def finish_lockstep(self, *, force: bool = True) -> int | None:
        """Step to the earliest requested time and queue each "done at T" (Lockstep.finish)."""
        return self.lockstep.finish(force=force)

    # -------------------------------------------------------------- others

    def schedule_fault(self, vehicle: int, actuator: int, stuck_deg: float, at_s: float) -> None:
        """Inject an eq 5 stuck fault at simulation time ``at_s`` (``--fault``)."""
        self.failures.schedule(vehicle, actuator, stuck_deg, at_s)

    def snapshot(self, i: int) -> Snapshot:
        """Vehicle i's telemetry state now (built once per vehicle and inner step)."""
        return self.streams.snapshot(i)
