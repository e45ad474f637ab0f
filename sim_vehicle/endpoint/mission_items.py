"""Mission items as the vehicle stores them: one plan per mission type, checked on upload.

A GCS uploads three independent plans through the mission protocol
(:mod:`sim_vehicle.endpoint.mission`): the flight plan
(``MAV_MISSION_TYPE_MISSION``), the geofence (``_FENCE``) and the rally
points (``_RALLY``), docs/mavlink-profile.md "Missions". :class:`MissionItem`
is one MISSION_ITEM_INT as received (degE7 latitude and longitude kept as
the integers they were sent as, so a download returns what was uploaded bit
for bit); :func:`check_item` is the per-item check both dialects apply
(a MAV_MISSION_RESULT, as PX4's and ArduPilot's uploads answer). Pure.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

MISSION: int = mavlink2.MAV_MISSION_TYPE_MISSION
"""The flight plan."""
FENCE: int = mavlink2.MAV_MISSION_TYPE_FENCE
"""The geofence (stored and returned; not enforced by the simulated vehicle)."""
RALLY: int = mavlink2.MAV_MISSION_TYPE_RALLY
"""Rally points (stored and returned; RTL flies home)."""
MISSION_TYPES = (MISSION, FENCE, RALLY)
"""The plan types a vehicle keeps."""
MAX_ITEMS = 500
"""Items per plan at most (a MISSION_COUNT above it is answered MAV_MISSION_NO_SPACE)."""

NAV_WAYPOINT: int = mavlink2.MAV_CMD_NAV_WAYPOINT
NAV_LOITER_UNLIM: int = mavlink2.MAV_CMD_NAV_LOITER_UNLIM
NAV_LOITER_TURNS: int = mavlink2.MAV_CMD_NAV_LOITER_TURNS
NAV_LOITER_TIME: int = mavlink2.MAV_CMD_NAV_LOITER_TIME
NAV_RETURN_TO_LAUNCH: int = mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH
NAV_LAND: int = mavlink2.MAV_CMD_NAV_LAND
NAV_TAKEOFF: int = mavlink2.MAV_CMD_NAV_TAKEOFF
DO_CHANGE_SPEED: int = mavlink2.MAV_CMD_DO_CHANGE_SPEED

POSITION_COMMANDS = frozenset(
    (NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TURNS, NAV_LOITER_TIME, NAV_LAND, NAV_TAKEOFF)
)
"""Flight-plan items flown to a position (x, y = degE7 latitude, longitude)."""
MISSION_COMMANDS = POSITION_COMMANDS | {NAV_RETURN_TO_LAUNCH, DO_CHANGE_SPEED}
"""Flight-plan items the vehicle accepts (any other: MAV_MISSION_UNSUPPORTED)."""
FENCE_COMMANDS = frozenset(
    (
        mavlink2.MAV_CMD_NAV_FENCE_RETURN_POINT,
        mavlink2.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
        mavlink2.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
        mavlink2.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
        mavlink2.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
    )
)
"""Geofence items (all positional)."""
RALLY_COMMANDS = frozenset((mavlink2.MAV_CMD_NAV_RALLY_POINT,))
"""Rally-point items."""
COMMANDS_BY_TYPE: dict[int, frozenset[int]] = {
    MISSION: MISSION_COMMANDS,
    FENCE: FENCE_COMMANDS,
    RALLY: RALLY_COMMANDS,
}
GLOBAL_INT_FRAMES = frozenset(
    (
        mavlink2.MAV_FRAME_GLOBAL_INT,
        mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mavlink2.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    )
)
"""Global frames with the ``_INT`` suffix (deprecated by MAVLink, still what most GCSs send)."""
GLOBAL_FLOAT_FRAMES = frozenset(
    (
        mavlink2.MAV_FRAME_GLOBAL,
        mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        mavlink2.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    )
)
"""The same frames without the suffix (degrees in MISSION_ITEM, degE7 in MISSION_ITEM_INT)."""
GLOBAL_FRAMES = GLOBAL_INT_FRAMES | GLOBAL_FLOAT_FRAMES
"""Frames a positional item may be in."""


@dataclass(frozen=True)
class MissionItem:
    """One stored item: the fields of MISSION_ITEM_INT but the addressing and ``current``."""

    command: int
    """MAV_CMD id."""
    frame: int
    """MAV_FRAME of x, y, z as sent (a global frame for positions; x, y degE7 in any)."""
    params: tuple[float, float, float, float]
    """param1..param4 as sent."""
    x: int
    """Latitude, degE7 (or param5 as an integer)."""
    y: int
    """Longitude, degE7 (or param6)."""
    z: float
    """Altitude, m (frame-relative), or param7."""
    autocontinue: int = 1
    """Continue to the next item once this one completes."""

    @property
    def lat_deg(self) -> float:
        """Latitude, degrees."""
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        """Longitude, degrees."""
        return self.y * 1e-7

    @property
    def positional(self) -> bool:
        """Whether the item is flown to (or marks) a position."""
        return (
            self.command in POSITION_COMMANDS
            or self.command in FENCE_COMMANDS
            or (self.command in RALLY_COMMANDS)
        )


@dataclass
class MissionPlans:
    """A vehicle's three plans and the flight plan's progress (the endpoint's mission state)."""

    plans: dict[int, tuple[MissionItem, ...]] = field(
        default_factory=lambda: {t: () for t in MISSION_TYPES}
    )
    """Stored items by mission type."""
    ids: dict[int, int] = field(default_factory=lambda: {t: 0 for t in MISSION_TYPES})
    """Opaque id of each plan (0: none): bumped on every accepted upload or clear."""
    current: int = 0
    """Sequence number of the flight plan's current item."""
    state: int = mavlink2.MISSION_STATE_NO_MISSION
    """MISSION_CURRENT ``mission_state``."""
    upload: UploadState | None = None
    """The upload in progress, if any (one at a time, as PX4 and ArduPilot do)."""

    def items(self, mission_type: int) -> tuple[MissionItem, ...]:
        """The stored plan of ``mission_type``."""
        return self.plans[mission_type]

    def store(self, mission_type: int, items: tuple[MissionItem, ...]) -> None:
        """Replace a plan (a completed upload, or a clear with no items)."""
        self.plans[mission_type] = items
        self.ids[mission_type] = (self.ids[mission_type] + 1) & 0xFFFFFFFF or 1
        if mission_type == MISSION:
            self.current = 0
            self.state = (
                mavlink2.MISSION_STATE_NOT_STARTED if items else mavlink2.MISSION_STATE_NO_MISSION
            )


@dataclass
class UploadState:
    """An upload in progress: what was announced, what has arrived, when we last asked."""

    mission_type: int
    """The plan being uploaded."""
    count: int
    """MISSION_COUNT's count."""
    peer: tuple[str, int]
    """Where the GCS is (requests go there)."""
    peer_sysid: int
    """The GCS's system id (the requests' target)."""
    peer_compid: int
    """The GCS's component id."""
    started_ms: int
    """Simulation time of the last progress (the protocol timeout runs from it)."""
    requested_ms: int
    """When the expected item was last requested (the retry timeout runs from it)."""
    items: list[MissionItem] = field(default_factory=list)
    """Items received so far, in order."""
    retries: int = 0
    """Requests of the current item resent."""


def check_item(mission_type: int, item: MissionItem) -> int:
    """The MAV_MISSION_RESULT of one uploaded item: ACCEPTED, or why it is refused.

    The command must be one of the type's (:data:`COMMANDS_BY_TYPE`,
    else UNSUPPORTED); a positional item needs a global frame, with or
    without ``_INT`` (else UNSUPPORTED_FRAME) and a latitude and longitude on the globe
    (else INVALID_PARAM5_X / INVALID_PARAM6_Y).
    """
    if item.command not in COMMANDS_BY_TYPE.get(mission_type, frozenset()):
        return int(mavlink2.MAV_MISSION_UNSUPPORTED)
    if not item.positional:
        return int(mavlink2.MAV_MISSION_ACCEPTED)
    if item.frame not in GLOBAL_FRAMES:
        return int(mavlink2.MAV_MISSION_UNSUPPORTED_FRAME)
    if not -900_000_000 <= item.x <= 900_000_000:
        return int(mavlink2.MAV_MISSION_INVALID_PARAM5_X)
    if not -1_800_000_000 <= item.y <= 1_800_000_000:
        return int(mavlink2.MAV_MISSION_INVALID_PARAM6_Y)
    return int(mavlink2.MAV_MISSION_ACCEPTED)


def item_from_message(msg: Any) -> MissionItem:
    """A MISSION_ITEM_INT (or legacy MISSION_ITEM) as a stored item, its frame as sent.

    In MISSION_ITEM_INT x and y are degE7 whatever the global frame (MAVLink
    now deprecates the ``*_INT`` frames, and MAVSDK 4 sends
    MAV_FRAME_GLOBAL_RELATIVE_ALT in it); in the legacy MISSION_ITEM they are
    degrees in any global frame and are stored as degE7 (the specification
    asks both messages to be taken alike).
    """
    frame = int(msg.frame)
    x, y = msg.x, msg.y
    if msg.get_type() == "MISSION_ITEM":
        if frame in GLOBAL_FRAMES:
            x, y = _deg_e7(float(x)), _deg_e7(float(y))
        else:
            x, y = _int_or_zero(float(x)), _int_or_zero(float(y))
    params = tuple(float(getattr(msg, f"param{k}")) for k in range(1, 5))
    return MissionItem(
        int(msg.command),
        frame,
        (params[0], params[1], params[2], params[3]),
        int(x),
        int(y),
        float(msg.z),
        int(msg.autocontinue),
    )


def _deg_e7(deg: float) -> int:
    return round(deg * 1e7) if deg == deg and abs(deg) < 1e3 else 2**31 - 1


def _int_or_zero(value: float) -> int:
    return round(value) if value == value and abs(value) < 2**31 else 0
