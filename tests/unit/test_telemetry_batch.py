"""The fleet-wide hot telemetry builders equal the per-vehicle ones, value for value and byte
for byte, over random, huge, infinite, NaN and round-half states."""

from __future__ import annotations

import math
import random
import struct

import pytest

from mavlayer.codec import MavlinkCodec
from sim_vehicle.endpoint import telemetry, telemetry_batch
from sim_vehicle.endpoint.telemetry import Snapshot

SPECIAL = (
    0.0,
    -0.0,
    math.inf,
    -math.inf,
    math.nan,
    1e40,
    -1e40,
    1e300,
    -1e300,
    3.4028235e38,
    5e-324,
    0.0625,  # x 1000 = 62.5 exactly: rounds half to even
    0.125,  # x 100 = 12.5
    2.5,
    -2.5,
    math.pi,
    -math.pi,
    math.tau,
    7.0,
    -13.0,
    2**31 / 1e7,
    -(2**31) / 1e7,
    327.67,
    -327.68,
)


def _value(rng: random.Random, scale: float) -> float:
    pick = rng.random()
    if pick < 0.25:
        return rng.choice(SPECIAL)
    if pick < 0.35:
        return float(rng.randint(-1000, 1000)) / 8.0  # exact halves and quarters
    return rng.uniform(-scale, scale)


def _snapshot(rng: random.Random) -> Snapshot:
    return Snapshot(
        time_boot_ms=rng.randint(0, 2**32 - 1),
        north_m=_value(rng, 5e4),
        east_m=_value(rng, 5e4),
        down_m=_value(rng, 500.0),
        lat_deg=_value(rng, 90.0),
        lon_deg=_value(rng, 180.0),
        alt_amsl_m=_value(rng, 3000.0),
        heading_rad=_value(rng, 20.0),
        airspeed_mps=_value(rng, 400.0),
        bank_rad=_value(rng, 2.0),
        pitch_rad=_value(rng, 2.0),
        roll_rate_rps=_value(rng, 5.0),
        pitch_rate_rps=_value(rng, 5.0),
        yaw_rate_rps=_value(rng, 5.0),
        turn_rate_rps=_value(rng, 1.0),
        climb_mps=rng.choice((0.0, _value(rng, 30.0))),
    )


def _same(a: tuple[object, ...], b: tuple[object, ...]) -> bool:
    """Equal values of equal types, NaN equal to NaN and -0.0 apart from 0.0."""
    if len(a) != len(b):
        return False
    for x, y in zip(a, b, strict=True):
        if type(x) is not type(y):
            return False
        if isinstance(x, float) and isinstance(y, float):
            if struct.pack("<d", x) != struct.pack("<d", y):
                return False
        elif x != y:
            return False
    return True


@pytest.mark.parametrize("seed", range(8))
def test_batch_rows_equal_the_per_vehicle_fields(seed: int) -> None:
    rng = random.Random(seed)
    snaps = [_snapshot(rng) for _ in range(500)]
    homes = [_value(rng, 3000.0) for _ in snaps]
    throttles = [rng.choice((rng.random(), _value(rng, 2.0))) for _ in snaps]
    cols = telemetry_batch.LinearColumns.of_snapshots(snaps)
    expected = {
        "attitude": [telemetry.attitude_fields(s) for s in snaps],
        "gpi": [
            telemetry.global_position_int_fields(s, h) for s, h in zip(snaps, homes, strict=True)
        ],
        "lpn": [telemetry.local_position_ned_fields(s) for s in snaps],
        "vfr": [telemetry.vfr_hud_fields(s, t) for s, t in zip(snaps, throttles, strict=True)],
    }
    got = {
        "attitude": telemetry_batch.attitude_rows(cols),
        "gpi": telemetry_batch.global_position_int_rows(cols, homes),
        "lpn": telemetry_batch.local_position_ned_rows(cols),
        "vfr": telemetry_batch.vfr_hud_rows(cols, throttles),
    }
    for name, rows in expected.items():
        assert len(got[name]) == len(rows)
        for k, ((cls_e, vals_e), (cls_g, vals_g)) in enumerate(zip(rows, got[name], strict=True)):
            assert cls_g is cls_e, name
            assert _same(vals_g, vals_e), (name, k, vals_e, vals_g, snaps[k])


def test_batch_rows_encode_to_the_same_bytes() -> None:
    """The frames on the wire, sequence numbers and all, from both builders."""
    rng = random.Random(99)
    snaps = [_snapshot(rng) for _ in range(300)]
    cols = telemetry_batch.LinearColumns.of_snapshots(snaps)
    a, b = MavlinkCodec(7, 1), MavlinkCodec(7, 1)
    for s, row in zip(
        snaps, telemetry_batch.global_position_int_rows(cols, [0.0] * len(snaps)), strict=True
    ):
        assert a.encode_fields(*telemetry.global_position_int_fields(s, 0.0)) == b.encode_fields(
            *row
        )
    for s, row in zip(snaps, telemetry_batch.attitude_rows(cols), strict=True):
        assert a.encode_fields(*telemetry.attitude_fields(s)) == b.encode_fields(*row)


def test_a_different_row_is_seen() -> None:
    """The comparison can fail: one changed value is told apart (and -0.0 from 0.0)."""
    assert not _same((1, 0.0), (1, -0.0))
    assert not _same((1, 2.0), (1, 2))
    assert _same((1, math.nan), (1, math.nan))
