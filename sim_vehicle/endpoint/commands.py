"""COMMAND_LONG and COMMAND_INT: decoding, the command table, COMMAND_ACK.

Every command addressed to a vehicle is answered with one COMMAND_ACK to
its sender, then any follow-up messages the command produced (a
MESSAGE_INTERVAL, a requested message), docs/mavlink-profile.md. COMMAND_INT
carries the same command with ``x``, ``y``, ``z`` in place of param5..7;
both reach the same handler with seven floats. A command not in the table
is answered MAV_RESULT_UNSUPPORTED and counted. The handlers live with the
microservice they belong to (offboard, streams, failures); the table that
names them is :func:`command_table`.
"""

from __future__ import annotations

from collections.abc import Mapping

from pymavlink.dialects.v20 import common as mavlink2

from mavlayer.udp import Address
from sim_vehicle.endpoint import telemetry
from sim_vehicle.endpoint.failures import FailureInjection
from sim_vehicle.endpoint.guided import Guided
from sim_vehicle.endpoint.offboard import Offboard
from sim_vehicle.endpoint.ports import UNSUPPORTED, CommandHandler
from sim_vehicle.endpoint.streams import Streams
from sim_vehicle.endpoint.vehicle_endpoint import Message, VehicleEndpoint


def command_table(
    offboard: Offboard, failures: FailureInjection, streams: Streams
) -> dict[int, CommandHandler]:
    """The MAV_CMD ids a vehicle implements and the service method that handles each."""
    return {
        mavlink2.MAV_CMD_COMPONENT_ARM_DISARM: offboard.cmd_arm,
        mavlink2.MAV_CMD_DO_SET_MODE: offboard.cmd_set_mode,
        mavlink2.MAV_CMD_INJECT_FAILURE: failures.cmd_inject_failure,
        mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL: streams.cmd_set_interval,
        mavlink2.MAV_CMD_GET_MESSAGE_INTERVAL: streams.cmd_get_interval,
        mavlink2.MAV_CMD_REQUEST_MESSAGE: streams.cmd_request_message,
        mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: streams.cmd_capabilities,
        mavlink2.MAV_CMD_DO_CHANGE_SPEED: offboard.cmd_change_speed,
    }


def ardupilot_command_table(
    guided: Guided, failures: FailureInjection, streams: Streams
) -> dict[int, CommandHandler]:
    """The ArduPlane dialect's commands: ArduPlane's GUIDED ones beside the shared services.

    MAV_CMD_INJECT_FAILURE stays (the project's fault path; real ArduPlane
    answers UNSUPPORTED and its SITL injects failures through SIM_* parameters).
    """
    return {
        mavlink2.MAV_CMD_COMPONENT_ARM_DISARM: guided.cmd_arm,
        mavlink2.MAV_CMD_DO_SET_MODE: guided.cmd_set_mode,
        mavlink2.MAV_CMD_DO_CHANGE_SPEED: guided.cmd_change_speed,
        mavlink2.MAV_CMD_GUIDED_CHANGE_SPEED: guided.cmd_guided_change_speed,
        mavlink2.MAV_CMD_GUIDED_CHANGE_HEADING: guided.cmd_guided_change_heading,
        mavlink2.MAV_CMD_GUIDED_CHANGE_ALTITUDE: guided.cmd_guided_change_altitude,
        mavlink2.MAV_CMD_DO_REPOSITION: guided.cmd_reposition,
        mavlink2.MAV_CMD_NAV_LOITER_UNLIM: guided.cmd_loiter_unlimited,
        mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH: guided.cmd_return_to_launch,
        mavlink2.MAV_CMD_INJECT_FAILURE: failures.cmd_inject_failure,
        mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL: streams.cmd_set_interval,
        mavlink2.MAV_CMD_GET_MESSAGE_INTERVAL: streams.cmd_get_interval,
        mavlink2.MAV_CMD_REQUEST_MESSAGE: streams.cmd_request_message,
        mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: streams.cmd_capabilities,
    }


class Commands:
    """Runs COMMAND_LONG/COMMAND_INT through the command table and acknowledges them."""

    def __init__(self, table: Mapping[int, CommandHandler]) -> None:
        self._table = dict(table)

    def on_command(self, ep: VehicleEndpoint, msg: Message, addr: Address) -> None:
        """COMMAND_LONG or COMMAND_INT: run the handler, ACK the result, send follow-ups."""
        ep.counters.commands += 1
        command = int(msg.command)
        params = [float(getattr(msg, f"param{k}")) for k in range(1, 5)]
        if msg.get_type() == "COMMAND_LONG":
            params += [float(msg.param5), float(msg.param6), float(msg.param7)]
        else:
            params += [float(msg.x), float(msg.y), float(msg.z)]
        handler = self._table.get(command)
        followups: list[Message] = []
        result = UNSUPPORTED if handler is None else handler(ep, params, followups)
        if result == UNSUPPORTED:
            ep.counters.unsupported_commands += 1
        ep.send(
            telemetry.command_ack(command, result, msg.get_srcSystem(), msg.get_srcComponent()),
            addr,
        )
        for extra in followups:
            ep.send(extra, addr)
