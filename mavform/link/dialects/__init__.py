"""Autopilot dialects of the manager's link: one module per autopilot family.

- :mod:`~mavform.link.dialects.base`: the :class:`Dialect` interface, mode roles;
- :mod:`~mavform.link.dialects.px4`: PX4 (OFFBOARD, setpoints first; the simulated default);
- :mod:`~mavform.link.dialects.ardupilot`: ArduPlane (GUIDED, forced roll, GUIDED_CHANGE_SPEED).

A session picks its vehicle's dialect from the ``autopilot`` field of the first
HEARTBEAT (:func:`dialect_for_autopilot`) unless the scenario or the command
line names one (:func:`dialect_named`). docs/mavlink-profile.md.
"""

from __future__ import annotations

import logging

from pymavlink.dialects.v20 import common as mavlink2

from mavform.link.dialects.ardupilot import ARDUPLANE, ArduPlaneDialect
from mavform.link.dialects.base import (
    FAILSAFE_ROLES,
    Dialect,
    ModeRole,
    Outgoing,
    Profile,
    SetpointWriter,
    VehicleMode,
)
from mavform.link.dialects.px4 import PX4, Px4Dialect
from mavlayer.errors import MavformError

log = logging.getLogger(__name__)

DIALECTS: dict[str, Dialect] = {PX4.name: PX4, ARDUPLANE.name: ARDUPLANE}
"""Every dialect by its name."""
DIALECT_NAMES: tuple[str, ...] = tuple(DIALECTS)
"""``px4``, ``ardupilot``."""


class DialectError(MavformError, ValueError):
    """An unknown dialect name."""


def dialect_named(name: str) -> Dialect:
    """The dialect called ``name`` (``px4`` or ``ardupilot``)."""
    try:
        return DIALECTS[name]
    except KeyError:
        raise DialectError(
            f"unknown autopilot dialect {name!r} (expected one of {', '.join(DIALECT_NAMES)})"
        ) from None


def dialect_for_autopilot(autopilot: int) -> Dialect:
    """The dialect of a HEARTBEAT's ``autopilot``; PX4's for any other autopilot (logged)."""
    for dialect in DIALECTS.values():
        if dialect.autopilot == autopilot:
            return dialect
    if autopilot != mavlink2.MAV_AUTOPILOT_INVALID:  # not an autopilot (a GCS, ADS-B)
        log.warning("autopilot %d is neither PX4 nor ArduPilot: speaking PX4's", autopilot)
    return PX4


__all__ = [
    "ARDUPLANE",
    "DIALECTS",
    "DIALECT_NAMES",
    "FAILSAFE_ROLES",
    "PX4",
    "ArduPlaneDialect",
    "Dialect",
    "DialectError",
    "ModeRole",
    "Outgoing",
    "Profile",
    "Px4Dialect",
    "SetpointWriter",
    "VehicleMode",
    "dialect_for_autopilot",
    "dialect_named",
]
