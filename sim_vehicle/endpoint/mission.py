"""The mission protocol: upload, download and clear of missions, fences and rally points.

The vehicle side of the MAVLink mission service (docs/mavlink-profile.md
"Missions"), as PX4 and ArduPilot implement it:

- upload: MISSION_COUNT -> MISSION_REQUEST_INT (seq 0) -> MISSION_ITEM_INT ...
  -> MISSION_ACK (ACCEPTED, or the first refused item's MAV_MISSION_RESULT);
  an out-of-order item is dropped and the expected one requested again; a
  request unanswered for the dialect's retry time is resent, and an upload
  without progress for its protocol timeout is cancelled (MISSION_ACK
  OPERATION_CANCELLED and a STATUSTEXT). PX4 retries every 250 ms and gives
  up after 5 s (mavlink_mission.h); ArduPilot every 1 s, after 8 s
  (MissionItemProtocol). A plan is replaced only when its upload completes;
  a count of 0 clears it. The legacy MISSION_ITEM is taken like
  MISSION_ITEM_INT (degrees to degE7);
- download: MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT (or the
  legacy MISSION_REQUEST) -> MISSION_ITEM_INT; the GCS's final MISSION_ACK
  closes it (nothing to keep: the vehicle answers each request as it comes);
- MISSION_CLEAR_ALL (one type, or MAV_MISSION_TYPE_ALL) -> MISSION_ACK;
  ArduPilot refuses to clear the flight plan while flying it in AUTO (DENIED);
- MISSION_SET_CURRENT and MAV_CMD_DO_SET_MISSION_CURRENT select the current
  item; MISSION_CURRENT is broadcast at every change (and streamed).

In the ArduPlane dialect item 0 of the flight plan is home, as ArduPilot
keeps it: a download always starts with the home position, an upload's item
0 is stored but never flown. Flying the plan is
:mod:`sim_vehicle.endpoint.navigator`. Pure: simulation time only.
"""

from __future__ import annotations

import logging
import math

from pymavlink.dialects.v20 import common as mavlink2

from mavlayer.udp import Address
from sim_vehicle.endpoint import telemetry
from sim_vehicle.endpoint.mission_items import (
    MAX_ITEMS,
    MISSION,
    MISSION_TYPES,
    NAV_WAYPOINT,
    MissionItem,
    UploadState,
    check_item,
    item_from_message,
)
from sim_vehicle.endpoint.ports import ACCEPTED, DENIED, HostView
from sim_vehicle.endpoint.vehicle_endpoint import Message, VehicleEndpoint

logger = logging.getLogger(__name__)

RETRY_MS = {"px4": 250, "ardupilot": 1000}
"""Resend an unanswered MISSION_REQUEST_INT after this much simulation time, by dialect."""
PROTOCOL_TIMEOUT_MS = {"px4": 5000, "ardupilot": 8000}
"""Cancel an upload without progress for this long, by dialect."""


def home_item(ep: VehicleEndpoint) -> MissionItem:
    """ArduPilot's item 0: a waypoint at home (absolute altitude)."""
    ident = ep.identity
    return MissionItem(
        NAV_WAYPOINT,
        mavlink2.MAV_FRAME_GLOBAL_INT,
        (0.0, 0.0, 0.0, 0.0),
        round(ident.home_lat_deg * 1e7),
        round(ident.home_lon_deg * 1e7),
        float(ident.home_alt_m),
    )


class MissionProtocol:
    """Every hosted vehicle's mission transfers (see the module docstring)."""

    def __init__(self, host: HostView, autopilot: str = "px4") -> None:
        self._host = host
        self.autopilot = autopilot
        self._retry_ms = RETRY_MS[autopilot]
        self._timeout_ms = PROTOCOL_TIMEOUT_MS[autopilot]

    # --------------------------------------------------------------- helpers

    def _ack(
        self, ep: VehicleEndpoint, msg: Message, addr: Address, result: int, kind: int
    ) -> None:
        ep.send(
            mavlink2.MAVLink_mission_ack_message(
                msg.get_srcSystem(), msg.get_srcComponent(), result, kind
            ),
            addr,
        )

    def stored(self, ep: VehicleEndpoint, mission_type: int) -> tuple[MissionItem, ...]:
        """The plan as a download returns it (ArduPlane: home first)."""
        items = ep.mission.items(mission_type)
        if mission_type == MISSION and self.autopilot == "ardupilot":
            return (home_item(ep), *items[1:])
        return items

    def flown_from(self) -> int:
        """The first flight-plan item that is flown (ArduPlane's 0 is home)."""
        return 1 if self.autopilot == "ardupilot" else 0

    def send_current(self, ep: VehicleEndpoint, addr: Address | None = None) -> None:
        """Broadcast MISSION_CURRENT (the flight plan's current item and state)."""
        ep.send_fields(self.current_fields(ep), addr)

    def current_fields(self, ep: VehicleEndpoint) -> telemetry.Fields:
        """MISSION_CURRENT of ``ep`` now."""
        plans = ep.mission
        total = len(plans.items(MISSION)) - self.flown_from()
        in_auto = ep.mode.name in ("MISSION", "AUTO")
        return telemetry.mission_current_fields(
            plans.current, max(total, 0) if plans.items(MISSION) else 65_535, plans.state, in_auto
        )

    # ---------------------------------------------------------------- upload

    def on_mission_count(self, ep: VehicleEndpoint, msg: Message, addr: Address) -> None:
        """MISSION_COUNT: start an upload (0 items: clear the plan at once)."""
        kind, count = int(msg.mission_type), int(msg.count)
        if kind not in MISSION_TYPES:
            self._ack(ep, msg, addr, mavlink2.MAV_MISSION_UNSUPPORTED, kind)
            return
        if count > MAX_ITEMS:
            self._ack(ep, msg, addr, mavlink2.MAV_MISSION_NO_SPACE, kind)
            return
        if count == 0:
            self._store(ep, kind, ())
            self._ack(ep, msg, addr, mavlink2.MAV_MISSION_ACCEPTED, kind)
            return
        now = self._host.time_ms
        ep.mission.upload = UploadState(
            kind, count, addr, msg.get_srcSystem(), msg.get_srcComponent(), now, now
        )
        self._request(ep, ep.mission.upload)

    def _request(self, ep: VehicleEndpoint, up: UploadState) -> None:
        up.requested_ms = self._host.time_ms
        ep.send(
            mavlink2.MAVLink_mission_request_int_message(
                up.peer_sysid, up.peer_compid, len(up.items), up.mission_type
            ),
            up.peer,
        )

    def on_mission_item(self, ep: VehicleEndpoint, msg: Message, addr: Address) -> None:
        """MISSION_ITEM_INT (or MISSION_ITEM): the next item of the upload in progress."""
        up = ep.mission.upload
        kind, seq = int(msg.mission_type), int(msg.seq)
        if up is None or kind != up.mission_type:
            stored = ep.mission.items(kind) if kind in MISSION_TYPES else ()
            if up is None and stored and seq == len(stored) - 1:
                # Our ACK of a finished upload was lost and the GCS sent the last item again.
                self._ack(ep, msg, addr, mavlink2.MAV_MISSION_ACCEPTED, kind)
            else:
                ep.counters.ignored_messages += 1
            return
        if seq != len(up.items):
            self._request(ep, up)  # out of order: dropped, the expected one asked again
            return
        try:
            item = item_from_message(msg)
        except (ValueError, OverflowError):
            item = None
        result = mavlink2.MAV_MISSION_ERROR if item is None else check_item(kind, item)
        if result != mavlink2.MAV_MISSION_ACCEPTED or item is None:
            ep.mission.upload = None
            logger.info("vehicle %d: mission item %s refused (%d)", ep.sysid, item, result)
            ep.send_text(mavlink2.MAV_SEVERITY_WARNING, f"Mission item {seq} refused ({result})")
            self._ack(ep, msg, addr, result, kind)
            return
        up.items.append(item)
        up.started_ms = self._host.time_ms
        up.retries = 0
        if len(up.items) < up.count:
            self._request(ep, up)
            return
        ep.mission.upload = None
        self._store(ep, kind, tuple(up.items))
        self._ack(ep, msg, addr, mavlink2.MAV_MISSION_ACCEPTED, kind)

    def _store(self, ep: VehicleEndpoint, kind: int, items: tuple[MissionItem, ...]) -> None:
        ep.mission.store(kind, items)
        if kind == MISSION:
            ep.mission.current = self.flown_from() if items else 0
            ep.nav.plan_id = -1  # the navigator re-reads the plan
            self.send_current(ep)
        logger.info("vehicle %d: plan type %d of %d items", ep.sysid, kind, len(items))

    def check_timeouts(self, ep: VehicleEndpoint, now_ms: int) -> None:
        """Every inner step with an upload in progress: resend the request, or cancel."""
        up = ep.mission.upload
        if up is None:
            return
        if now_ms - up.started_ms >= self._timeout_ms:
            ep.mission.upload = None
            ep.send_text(mavlink2.MAV_SEVERITY_WARNING, "Mission upload timed out")
            ep.send(
                mavlink2.MAVLink_mission_ack_message(
                    up.peer_sysid,
                    up.peer_compid,
                    mavlink2.MAV_MISSION_OPERATION_CANCELLED,
                    up.mission_type,
                ),
                up.peer,
            )
            return
        if now_ms - up.requested_ms >= self._retry_ms:
            up.retries += 1
            self._request(ep, up)

    # -------------------------------------------------------------- download

    def on_request_list(self, ep: VehicleEndpoint, msg: Message, addr: Address) -> None:
        """MISSION_REQUEST_LIST: MISSION_COUNT of the plan (with its opaque id)."""
        kind = int(msg.mission_type)
        if kind not in MISSION_TYPES:
            self._ack(ep, msg, addr, mavlink2.MAV_MISSION_UNSUPPORTED, kind)
            return
        count = len(self.stored(ep, kind))
        ep.send(
            mavlink2.MAVLink_mission_count_message(
                msg.get_srcSystem(), msg.get_srcComponent(), count, kind
            ),
            addr,
        )

    def on_request_item(self, ep: VehicleEndpoint, msg: Message, addr: Address) -> None:
        """MISSION_REQUEST_INT or MISSION_REQUEST: answered with MISSION_ITEM_INT."""
        kind, seq = int(msg.mission_type), int(msg.seq)
        if kind not in MISSION_TYPES:
            self._ack(ep, msg, addr, mavlink2.MAV_MISSION_UNSUPPORTED, kind)
            return
        items = self.stored(ep, kind)
        if not 0 <= seq < len(items):
            self._ack(ep, msg, addr, mavlink2.MAV_MISSION_INVALID_SEQUENCE, kind)
            return
        item = items[seq]
        current = int(kind == MISSION and seq == ep.mission.current)
        ep.send(
            mavlink2.MAVLink_mission_item_int_message(
                msg.get_srcSystem(),
                msg.get_srcComponent(),
                seq,
                item.frame,
                item.command,
                current,
                item.autocontinue,
                *item.params,
                item.x,
                item.y,
                item.z,
                kind,
            ),
            addr,
        )

    def on_mission_ack(self, ep: VehicleEndpoint, msg: Message, _addr: Address) -> None:
        """MISSION_ACK from the GCS: a download finished (or the GCS cancelled an upload)."""
        up = ep.mission.upload
        if (
            up is not None
            and int(msg.mission_type) == up.mission_type
            and int(msg.type) == mavlink2.MAV_MISSION_OPERATION_CANCELLED
        ):
            ep.mission.upload = None

    # ----------------------------------------------------------------- clear

    def on_clear_all(self, ep: VehicleEndpoint, msg: Message, addr: Address) -> None:
        """MISSION_CLEAR_ALL of one plan type or all (MAV_MISSION_TYPE_ALL)."""
        kind = int(msg.mission_type)
        if kind == mavlink2.MAV_MISSION_TYPE_ALL:
            kinds: tuple[int, ...] = MISSION_TYPES
        elif kind in MISSION_TYPES:
            kinds = (kind,)
        else:
            self._ack(ep, msg, addr, mavlink2.MAV_MISSION_UNSUPPORTED, kind)
            return
        if MISSION in kinds and self.autopilot == "ardupilot" and ep.mode.name == "AUTO":
            self._ack(ep, msg, addr, mavlink2.MAV_MISSION_DENIED, kind)
            return
        for k in kinds:
            self._store(ep, k, ())
        self._ack(ep, msg, addr, mavlink2.MAV_MISSION_ACCEPTED, kind)

    # --------------------------------------------------------------- current

    def set_current(self, ep: VehicleEndpoint, seq: int) -> bool:
        """Make flight-plan item ``seq`` current (False: no such item; a STATUSTEXT says so)."""
        items = ep.mission.items(MISSION)
        if not self.flown_from() <= seq < len(items):
            ep.send_text(mavlink2.MAV_SEVERITY_WARNING, f"Mission item {seq} does not exist")
            return False
        ep.mission.current = seq
        ep.nav.leg_start_m = None  # fly the new leg from where it is
        if ep.mission.state == mavlink2.MISSION_STATE_COMPLETE:
            ep.mission.state = mavlink2.MISSION_STATE_ACTIVE
        self.send_current(ep)
        return True

    def on_set_current(self, ep: VehicleEndpoint, msg: Message, _addr: Address) -> None:
        """MISSION_SET_CURRENT (deprecated, still sent by GCSs)."""
        self.set_current(ep, int(msg.seq))

    def cmd_set_mission_current(
        self, ep: VehicleEndpoint, p: list[float], _out: list[Message]
    ) -> int:
        """MAV_CMD_DO_SET_MISSION_CURRENT: param1 the item (-1: keep), param2 1 = reset."""
        if not math.isfinite(p[0]):
            return DENIED
        seq = int(p[0])
        if seq == -1:
            return ACCEPTED
        return ACCEPTED if self.set_current(ep, seq) else DENIED
