"""The receive path: a datagram decoded, each message addressed and routed to its handler.

A HEARTBEAT (from any GCS) only makes its sender a telemetry peer. Any
other message whose ``target_system``/``target_component`` names someone
else is counted ``not_for_us``; the rest make the sender a peer and go to
the handler of their type (:func:`message_handlers`), or are counted
``ignored_messages``. Nothing here raises on bad input: the codec counts
what it refuses, and a handler bug is logged and counted rather than
killing the vehicle. Frames refused by signing trigger the (rate-limited)
report of :class:`~sim_vehicle.endpoint.status.StatusReports`.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence

from mavlayer.profile import VEHICLE_COMPID
from mavlayer.udp import Address
from sim_vehicle.endpoint.commands import Commands
from sim_vehicle.endpoint.lockstep import Lockstep
from sim_vehicle.endpoint.param_protocol import ParamProtocol
from sim_vehicle.endpoint.ports import FlightControl, MessageHandler
from sim_vehicle.endpoint.status import StatusReports
from sim_vehicle.endpoint.streams import Streams
from sim_vehicle.endpoint.vehicle_endpoint import Message, VehicleEndpoint

logger = logging.getLogger(__name__)


def message_handlers(
    commands: Commands,
    offboard: FlightControl,
    params: ParamProtocol,
    lockstep: Lockstep,
    streams: Streams,
) -> dict[str, MessageHandler]:
    """The message types a vehicle acts on and the service method that handles each."""
    return {
        "COMMAND_LONG": commands.on_command,
        "COMMAND_INT": commands.on_command,
        "SET_POSITION_TARGET_LOCAL_NED": offboard.on_position_target,
        "SET_ATTITUDE_TARGET": offboard.on_attitude_target,
        "PARAM_REQUEST_LIST": params.on_param_request_list,
        "PARAM_REQUEST_READ": params.on_param_request_read,
        "PARAM_SET": params.on_param_set,
        "SYSTEM_TIME": lockstep.on_system_time,
        "REQUEST_DATA_STREAM": streams.on_request_data_stream,
    }


class Dispatcher:
    """Decodes each vehicle's datagrams and hands every valid message to its handler."""

    def __init__(
        self,
        endpoints: Sequence[VehicleEndpoint],
        handlers: Mapping[str, MessageHandler],
        status: StatusReports,
        flight: FlightControl | None = None,
    ) -> None:
        self._endpoints = endpoints
        self._handlers = dict(handlers)
        self._status = status
        self._flight = flight

    def handle_datagram(self, data: bytes, addr: Address, vehicle: int = 0) -> None:
        """Decode one datagram for ``endpoints[vehicle]`` and act on every valid message."""
        ep = self._endpoints[vehicle]
        stats = ep.codec.stats
        refused = stats.signature_rejected
        msgs = ep.codec.decode(data)
        if stats.signature_rejected != refused:
            ep.signing_report_due = True
            self._status.report_signing(ep)
        for msg in msgs:
            try:
                self._handle_message(ep, msg, addr)
            except Exception:  # a handler bug must not kill the vehicle
                logger.exception("error handling %s", msg.get_type())
                ep.counters.ignored_messages += 1

    def _handle_message(self, ep: VehicleEndpoint, msg: Message, addr: Address) -> None:
        msg_type = msg.get_type()
        if msg_type == "HEARTBEAT":
            ep.add_peer(addr)
            if self._flight is not None:
                self._flight.on_gcs_heartbeat(ep, msg)
            return
        target_sys = getattr(msg, "target_system", None)
        if target_sys is not None and target_sys not in (0, ep.sysid):
            ep.counters.not_for_us += 1
            return
        target_comp = getattr(msg, "target_component", None)
        if target_comp is not None and target_comp not in (0, VEHICLE_COMPID):
            ep.counters.not_for_us += 1
            return
        ep.add_peer(addr)
        handler = self._handlers.get(msg_type)
        if handler is None:
            ep.counters.ignored_messages += 1
            return
        handler(ep, msg, addr)
