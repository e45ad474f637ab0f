"""The hot telemetry of many vehicles at once: ATTITUDE, GLOBAL_POSITION_INT,
LOCAL_POSITION_NED and VFR_HUD fields for a list of snapshots, as numpy columns.

Each builder here returns, for every snapshot, exactly the ``(class, values)``
of its per-vehicle twin in :mod:`sim_vehicle.endpoint.telemetry`
(:func:`~sim_vehicle.endpoint.telemetry.attitude_fields`, ...), value for value
and so byte for byte on the wire: the columns use only operations that numpy
computes exactly as Python does (IEEE +, -, *, /, comparisons, ``fmod``, and
``rint``, which rounds half to even as ``round`` does); the cosine and sine
of the course are Python's ``math`` per vehicle, because numpy's may differ in
the last bit. tests/unit/test_telemetry_batch.py checks the equality over
random, huge, infinite and NaN states.

Only snapshots of the paper's linear airframe (eq 1: no wind, the body yaw
is the course; ``ground_velocity_mps`` and ``yaw_rad`` None) are batched; a
JSBSim vehicle's snapshot goes through the per-vehicle builders. Pure.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, TypeVar, cast

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink2

from sim_vehicle.endpoint.telemetry import FLOAT32_MAX, Fields, Snapshot

RAD_TO_DEG = 180.0 / math.pi
"""``math.degrees``'s factor (CPython multiplies by 180 / pi, rounded once)."""
I32 = (-(2**31), 2**31 - 1)
I16 = (-(2**15), 2**15 - 1)

Array = NDArray[np.float64]


def finite_col(values: Array) -> Array:
    """:func:`~sim_vehicle.endpoint.telemetry.finite` of every element."""
    out: Array = np.where(np.isfinite(values), np.clip(values, -FLOAT32_MAX, FLOAT32_MAX), 0.0)
    return out


def wrap_2pi_col(angle_rad: Array) -> Array:
    """:func:`~sim_vehicle.endpoint.telemetry.wrap_2pi` of every element."""
    out: Array = np.fmod(np.fmod(finite_col(angle_rad), math.tau) + math.tau, math.tau)
    return out


def wrap_pi_col(angle_rad: Array) -> Array:
    """:func:`~sim_vehicle.endpoint.telemetry.wrap_pi` of every element."""
    out: Array = wrap_2pi_col(angle_rad + math.pi) - math.pi
    return out


def clamp_int_col(values: Array, lo: int, hi: int) -> list[int]:
    """:func:`~sim_vehicle.endpoint.telemetry.clamp_int` of every element, as Python ints."""
    nan_value = 0 if lo <= 0 <= hi else lo
    with np.errstate(invalid="ignore"):
        rounded = np.where(values >= hi, hi, np.where(values <= lo, lo, np.rint(values)))
    rounded = np.where(np.isnan(values), nan_value, rounded)
    out: list[int] = rounded.astype(np.int64).tolist()
    return out


SNAPSHOT_COLUMNS = (
    "north_m",
    "east_m",
    "down_m",
    "lat_deg",
    "lon_deg",
    "alt_amsl_m",
    "heading_rad",
    "airspeed_mps",
    "bank_rad",
    "pitch_rad",
    "roll_rate_rps",
    "pitch_rate_rps",
    "yaw_rate_rps",
    "climb_mps",
)
"""The :class:`~sim_vehicle.endpoint.telemetry.Snapshot` fields the hot messages read."""


class LinearColumns:
    """Vehicles' snapshot values as columns (linear airframe: no wind, body yaw = course).

    ``values`` maps each name of :data:`SNAPSHOT_COLUMNS` to one value per
    vehicle, as the vehicles' snapshots would hold them (:meth:`of_snapshots`).
    """

    def __init__(self, time_boot_ms: Sequence[int], values: Mapping[str, Sequence[float]]) -> None:
        self.time_boot_ms = list(time_boot_ms)
        self._values = values
        with np.errstate(all="ignore"):
            self.heading = self.column("heading_rad")
            self.airspeed = finite_col(self.column("airspeed_mps"))
            # eq 1's velocity: finite(v) * cos(finite(psi)), with Python's cos and sin.
            course = finite_col(self.heading).tolist()
            speed = self.airspeed.tolist()
            self.north_mps = [v * math.cos(h) for v, h in zip(speed, course, strict=True)]
            self.east_mps = [v * math.sin(h) for v, h in zip(speed, course, strict=True)]
            self.heading_deg = wrap_2pi_col(self.heading) * RAD_TO_DEG

    @classmethod
    def of_snapshots(cls, snaps: Sequence[Snapshot]) -> LinearColumns:
        """The columns of these snapshots."""
        values = {name: [getattr(s, name) for s in snaps] for name in SNAPSHOT_COLUMNS}
        return cls([s.time_boot_ms for s in snaps], values)

    def column(self, name: str) -> Array:
        """One snapshot field of every vehicle, as float64."""
        return np.array(self._values[name], dtype=np.float64)


F = TypeVar("F", bound=Callable[..., list[Fields]])


def _quiet(builder: F) -> F:
    """Run ``builder`` with numpy's float warnings off: inf - inf is NaN, as in Python."""

    @functools.wraps(builder)
    def quiet(*args: Any) -> list[Fields]:
        with np.errstate(all="ignore"):
            return builder(*args)

    return cast(F, quiet)


def _rows(msg_class: type[Any], columns: Sequence[Sequence[Any]]) -> list[Fields]:
    return [(msg_class, values) for values in zip(*columns, strict=True)]


@_quiet
def attitude_rows(c: LinearColumns) -> list[Fields]:
    """:func:`~sim_vehicle.endpoint.telemetry.attitude_fields` of every snapshot."""
    return _rows(
        mavlink2.MAVLink_attitude_message,
        (
            c.time_boot_ms,
            finite_col(c.column("bank_rad")).tolist(),
            finite_col(c.column("pitch_rad")).tolist(),
            wrap_pi_col(c.heading).tolist(),
            finite_col(c.column("roll_rate_rps")).tolist(),
            finite_col(c.column("pitch_rate_rps")).tolist(),
            finite_col(c.column("yaw_rate_rps")).tolist(),
        ),
    )


@_quiet
def global_position_int_rows(c: LinearColumns, home_alt_m: Sequence[float]) -> list[Fields]:
    """:func:`~sim_vehicle.endpoint.telemetry.global_position_int_fields` of every snapshot."""
    alt = c.column("alt_amsl_m")
    return _rows(
        mavlink2.MAVLink_global_position_int_message,
        (
            c.time_boot_ms,
            clamp_int_col(c.column("lat_deg") * 1e7, *I32),
            clamp_int_col(c.column("lon_deg") * 1e7, *I32),
            clamp_int_col(alt * 1000.0, *I32),
            clamp_int_col((alt - np.array(home_alt_m, dtype=np.float64)) * 1000.0, *I32),
            clamp_int_col(np.array(c.north_mps, dtype=np.float64) * 100.0, *I16),
            clamp_int_col(np.array(c.east_mps, dtype=np.float64) * 100.0, *I16),
            clamp_int_col(-c.column("climb_mps") * 100.0, *I16),
            clamp_int_col(c.heading_deg * 100.0, 0, 35_999),
        ),
    )


@_quiet
def local_position_ned_rows(c: LinearColumns) -> list[Fields]:
    """:func:`~sim_vehicle.endpoint.telemetry.local_position_ned_fields` of every snapshot."""
    return _rows(
        mavlink2.MAVLink_local_position_ned_message,
        (
            c.time_boot_ms,
            finite_col(c.column("north_m")).tolist(),
            finite_col(c.column("east_m")).tolist(),
            finite_col(c.column("down_m")).tolist(),
            c.north_mps,
            c.east_mps,
            (-finite_col(c.column("climb_mps"))).tolist(),
        ),
    )


@_quiet
def vfr_hud_rows(c: LinearColumns, throttle_frac: Sequence[float]) -> list[Fields]:
    """:func:`~sim_vehicle.endpoint.telemetry.vfr_hud_fields` of every snapshot."""
    airspeed = c.airspeed.tolist()
    return _rows(
        mavlink2.MAVLink_vfr_hud_message,
        (
            airspeed,
            airspeed,  # ground speed: finite(airspeed) without wind
            clamp_int_col(c.heading_deg, 0, 359),
            clamp_int_col(np.array(throttle_frac, dtype=np.float64) * 100.0, 0, 100),
            finite_col(c.column("alt_amsl_m")).tolist(),
            finite_col(c.column("climb_mps")).tolist(),
        ),
    )
