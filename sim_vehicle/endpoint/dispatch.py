"""The receive path: a datagram decoded, each message addressed and routed to its handler.

A HEARTBEAT (from any GCS) only makes its sender a telemetry peer. Any
other message whose ``target_system``/``target_component`` names someone
else is counted ``not_for_us``; the rest make the sender a peer and go to
the handler of their type (:func:`message_handlers`), or are counted
``ignored_messages``. Nothing here raises on bad input: the codec counts
what it refuses, and a handler bug is logged and counted rather than
killing the vehicle. Frames refused by signing trigger the (rate-limited)
report of :class:`~sim_vehicle.endpoint.status.StatusReports`.

The messages of every tick (:data:`FIELD_VIEWS`: the setpoint and the lockstep
step request) are read as their fields by the codec's
:class:`~mavlayer.codec.FieldDecoder` and handed on as named tuples, while
signing is off; every other message, and every message with signing on, is
pymavlink's object. Both give a handler the same field values.
"""

from __future__ import annotations

import logging
from collections import namedtuple
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

from pymavlink.dialects.v20 import common as mavlink2

from mavlayer.codec import FieldDecoder, MavlinkCodec
from mavlayer.profile import VEHICLE_COMPID
from mavlayer.udp import Address
from sim_vehicle.endpoint.commands import Commands
from sim_vehicle.endpoint.lockstep import Lockstep
from sim_vehicle.endpoint.mission import MissionProtocol
from sim_vehicle.endpoint.param_protocol import ParamProtocol
from sim_vehicle.endpoint.ports import FlightControl, MessageHandler
from sim_vehicle.endpoint.status import StatusReports
from sim_vehicle.endpoint.streams import Streams
from sim_vehicle.endpoint.vehicle_endpoint import Message, VehicleEndpoint

logger = logging.getLogger(__name__)


class FieldView(NamedTuple):
    """How one message of every tick reaches its handler: as a named tuple of its fields."""

    name: str
    """The message's type name (its handler's key)."""
    names: tuple[str, ...]
    """Its fields' names, in pymavlink's constructor order."""
    fields: type[tuple[Any, ...]]
    """The named tuple of its fields, in pymavlink's constructor order and names."""
    addressed: bool
    """Whether it has a target system and component (checked as for any message)."""

    @classmethod
    def of(cls, msg_class: type[Any]) -> FieldView:
        """The view of pymavlink's ``msg_class``."""
        names = tuple(msg_class.fieldnames)
        fields = namedtuple(msg_class.__name__ + "_fields", names)  # type: ignore[misc]
        addressed = {"target_system", "target_component"} <= set(names)
        return cls(msg_class.msgname, names, fields, addressed)


FIELD_VIEWS: dict[int, FieldView] = {
    msg_class.id: FieldView.of(msg_class)
    for msg_class in (
        mavlink2.MAVLink_set_position_target_local_ned_message,
        mavlink2.MAVLink_system_time_message,
    )
}
"""The messages a vehicle reads every tick (the setpoint, the lockstep step request), by id.
Their handlers read only their fields, which the named tuple has by the same names as
pymavlink's object. A host of 125 taking a tick's datagrams: 3.01 -> 2.08 ms
(``tools/bench_receive.py --side vehicle``, docs/scale-history.md)."""


def message_handlers(
    commands: Commands,
    offboard: FlightControl,
    params: ParamProtocol,
    lockstep: Lockstep,
    streams: Streams,
    missions: MissionProtocol,
) -> dict[str, MessageHandler]:
    """The message types a vehicle acts on and the service method that handles each."""
    return {
        "MISSION_COUNT": missions.on_mission_count,
        "MISSION_ITEM_INT": missions.on_mission_item,
        "MISSION_ITEM": missions.on_mission_item,
        "MISSION_REQUEST_LIST": missions.on_request_list,
        "MISSION_REQUEST_INT": missions.on_request_item,
        "MISSION_REQUEST": missions.on_request_item,
        "MISSION_ACK": missions.on_mission_ack,
        "MISSION_CLEAR_ALL": missions.on_clear_all,
        "MISSION_SET_CURRENT": missions.on_set_current,
        "TIMESYNC": streams.on_timesync,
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

    read_fields = True
    """Read the messages of :data:`FIELD_VIEWS` as their fields while signing is off;
    False: every message as pymavlink's object (the same outcome, tested)."""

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
        self._decoders: dict[int, FieldDecoder] = {}
        self._ep = endpoints[0] if endpoints else None
        self._addr: Address = ("", 0)

    def handle_datagram(self, data: bytes, addr: Address, vehicle: int = 0) -> None:
        """Decode one datagram for ``endpoints[vehicle]`` and act on every valid message."""
        ep = self._endpoints[vehicle]
        codec = ep.codec
        if self.read_fields and not codec.signing_enabled:
            self._ep, self._addr = ep, addr
            self._decoder(vehicle, codec).decode(data, self._on_fields)
            return
        stats = codec.stats
        refused = stats.signature_rejected
        msgs = codec.decode(data)
        if stats.signature_rejected != refused:
            ep.signing_report_due = True
            self._status.report_signing(ep)
        for msg in msgs:
            try:
                self._handle_message(ep, msg, addr)
            except Exception:  # a handler bug must not kill the vehicle
                logger.exception("error handling %s", msg.get_type())
                ep.counters.ignored_messages += 1

    def _decoder(self, vehicle: int, codec: MavlinkCodec) -> FieldDecoder:
        decoder = self._decoders.get(vehicle)
        if decoder is None or decoder.codec is not codec:
            fields = {msg_id: view.names for msg_id, view in FIELD_VIEWS.items()}
            decoder = self._decoders[vehicle] = FieldDecoder(codec, fields)
        return decoder

    def _on_fields(
        self,
        msg_id: int,
        _src_system: int,
        _src_component: int,
        values: tuple[Any, ...] | None,
        frame: bytes | bytearray,
    ) -> None:
        """One message of the datagram :meth:`handle_datagram` is decoding (its fields for
        the ids of :data:`FIELD_VIEWS`, else its frame); must not raise."""
        ep, addr = self._ep, self._addr
        assert ep is not None
        try:
            if values is None:
                msg = ep.codec.message_of(frame)
                if msg is not None:
                    self._handle_message(ep, msg, addr)
            else:
                view = FIELD_VIEWS[msg_id]
                self._handle_fields(ep, view, tuple.__new__(view.fields, values), addr)
        except Exception:  # a handler bug must not kill the vehicle
            msg_class = mavlink2.mavlink_map.get(msg_id)
            logger.exception("error handling %s", getattr(msg_class, "msgname", msg_id))
            ep.counters.ignored_messages += 1

    def _handle_fields(self, ep: VehicleEndpoint, view: FieldView, msg: Any, addr: Address) -> None:
        """:meth:`_handle_message` for a message of :data:`FIELD_VIEWS` (none a HEARTBEAT)."""
        for_us = not view.addressed or (
            msg.target_system in (0, ep.sysid) and msg.target_component in (0, VEHICLE_COMPID)
        )
        self._route(ep, view.name, msg, addr, for_us)

    def _handle_message(self, ep: VehicleEndpoint, msg: Message, addr: Address) -> None:
        msg_type = msg.get_type()
        if msg_type == "HEARTBEAT":
            ep.add_peer(addr)
            if self._flight is not None:
                self._flight.on_gcs_heartbeat(ep, msg)
            return
        target_sys = getattr(msg, "target_system", None)
        target_comp = getattr(msg, "target_component", None)
        for_us = (target_sys is None or target_sys in (0, ep.sysid)) and (
            target_comp is None or target_comp in (0, VEHICLE_COMPID)
        )
        self._route(ep, msg_type, msg, addr, for_us)

    def _route(self, ep: VehicleEndpoint, name: str, msg: Any, addr: Address, for_us: bool) -> None:
        """A message addressed to ``ep`` (``for_us``) makes its sender a peer and goes to the
        handler of its type ``name``; one for someone else is only counted."""
        if not for_us:
            ep.counters.not_for_us += 1
            return
        ep.add_peer(addr)
        handler = self._handlers.get(name)
        if handler is None:
            ep.counters.ignored_messages += 1
            return
        handler(ep, msg, addr)
