"""Telemetry builders: scalings, clamping, NaN safety, AETR PWM (pure)."""

from __future__ import annotations

import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mavlayer.codec import MavlinkCodec
from mavlayer.modes import FlightMode
from sim_vehicle.endpoint import telemetry


def _snap(**kw: float) -> telemetry.Snapshot:
    base = dict(
        time_boot_ms=1234,
        north_m=100.0,
        east_m=-50.0,
        down_m=-20.0,
        lat_deg=47.4,
        lon_deg=8.5,
        alt_amsl_m=508.0,
        heading_rad=math.radians(90.0),
        airspeed_mps=10.0,
        bank_rad=0.1,
        pitch_rad=0.0,
        roll_rate_rps=0.0,
        pitch_rate_rps=0.0,
        yaw_rate_rps=0.0,
        turn_rate_rps=0.0,
    )
    base.update(kw)
    return telemetry.Snapshot(**base)  # type: ignore[arg-type]


def _round_trip(msg):  # type: ignore[no-untyped-def]
    tx, rx = MavlinkCodec(1, 1), MavlinkCodec(255, 190)
    (out,) = rx.decode(tx.encode(msg))
    return out


def test_heartbeat_encodes_px4_mode_and_armed() -> None:
    hb = _round_trip(telemetry.heartbeat(FlightMode.OFFBOARD, armed=True))
    assert FlightMode.from_custom_mode(hb.custom_mode) is FlightMode.OFFBOARD
    assert hb.base_mode & 128 and hb.base_mode & 1
    hb = _round_trip(telemetry.heartbeat(FlightMode.LOITER, armed=False))
    assert not hb.base_mode & 128


def test_global_position_scalings() -> None:
    g = _round_trip(telemetry.global_position_int(_snap(), home_alt_m=488.0))
    assert g.lat == 474_000_000 and g.lon == 85_000_000
    assert g.alt == 508_000 and g.relative_alt == 20_000
    assert g.hdg == 9000 and abs(g.vy - 1000) <= 1 and abs(g.vx) <= 1


def test_servo_pwm_shows_a_stuck_surface_in_aetr_order() -> None:
    s = _round_trip(
        telemetry.servo_output_raw(
            10, (0.0, 0.0, math.radians(20), -math.radians(50)), math.radians(25), 0.5
        )
    )
    assert (s.servo1_raw, s.servo2_raw, s.servo3_raw, s.servo4_raw) == (1900, 1500, 1500, 1000)


ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True)  # 64-bit: beyond float32 too


@settings(
    max_examples=100,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(ANY_FLOAT, ANY_FLOAT)
def test_any_float_state_still_packs(x: float, y: float) -> None:
    """Bounded (100 fixed examples, no deadline): NaN, inf and 1e308 never raise (e.g. the
    OverflowError of packing a double beyond float32 range) and decode to finite numbers."""
    snap = _snap(
        north_m=x,
        east_m=y,
        lat_deg=x,
        lon_deg=y,
        heading_rad=x,
        airspeed_mps=y,
        alt_amsl_m=x,
        bank_rad=y,
    )
    fields = (
        telemetry.global_position_int_fields(snap, 0.0),
        telemetry.local_position_ned_fields(snap),
        telemetry.attitude_fields(snap),
        telemetry.vfr_hud_fields(snap, y),
        telemetry.servo_output_raw_fields(0, (x, y, x, y), 0.4, 0.5),
        telemetry.sys_status_fields(rejected=10**9, faulted=True, departed=True),
        telemetry.named_value_float_fields(0, "MRAC_DEV", x),
    )
    rx = MavlinkCodec(255, 190)
    fast = MavlinkCodec(1, 1)
    for f in fields:
        slow = _round_trip(telemetry.build(f))
        (decoded,) = rx.decode(fast.encode_fields(*f))
        for name in decoded.get_fieldnames():
            value = getattr(decoded, name)
            if isinstance(value, float):
                assert math.isfinite(value), name
            assert value == getattr(slow, name), name  # the fast path packs the same bytes


def test_statustext_and_done_marker() -> None:
    t = _round_trip(telemetry.statustext(4, "x" * 80))
    assert len(t.text) == 50
    d = _round_trip(telemetry.system_time_done(5000))
    assert d.time_unix_usec == 0 and d.time_boot_ms == 5000
