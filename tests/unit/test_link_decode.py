"""The manager's session decoding datagrams (no socket): the codec's fast receive path.

The fast path (frame split, CRC, unpack only the handled fields) must see
exactly what pymavlink's checked parser sees; MRAC status and the vehicle's
signing/departure texts reach the session's state and events.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mavform.link.local_frame import ScenarioFrame
from mavform.link.messages import resolve_positions
from mavform.link.session import SessionConfig, VehicleSession
from mavlayer.codec import MavlinkCodec
from mavlayer.geodesy import Home

HOME = Home(47.397742, 8.545594, 488.0)


def _session(events: list[dict[str, object]]) -> VehicleSession:
    return VehicleSession(SessionConfig(2, HOME), lambda _datagram: True, event_sink=events.append)


@pytest.fixture
def link_and_events() -> Iterator[tuple[VehicleSession, list[dict[str, object]]]]:
    events: list[dict[str, object]] = []
    yield _session(events), events


def _telemetry(codec: MavlinkCodec, t_ms: int) -> bytes:
    msgs = [
        mavlink2.MAVLink_heartbeat_message(1, 12, 129, 6 << 16, 4, 3),
        mavlink2.MAVLink_global_position_int_message(
            t_ms, 473977420 + t_ms, 85455940, 588000, 100000, 1000, -20, 0, 9000
        ),
        mavlink2.MAVLink_attitude_message(t_ms, 0.1, 0.02, 0.5, 0.01, 0.0, -0.01),
        mavlink2.MAVLink_named_value_float_message(t_ms, b"MRAC_DEV", 0.31),
        mavlink2.MAVLink_named_value_float_message(t_ms, b"MRAC_ERR", 0.02),
        mavlink2.MAVLink_command_ack_message(400, 0, 0, 0, 255, 190),
        mavlink2.MAVLink_system_time_message(0, t_ms),
    ]
    return b"".join(codec.encode(m) for m in msgs)


def test_fast_path_matches_pymavlink_path(link_and_events) -> None:
    link, _ = link_and_events
    events: list[dict[str, object]] = []
    slow = _session(events)
    codec = MavlinkCodec(2, 1)
    data = _telemetry(codec, 1500)
    link.receive_datagram(data, 1.5)
    for msg in slow.codec.decode(data):  # pymavlink's parser, message objects
        slow.handle_message(msg, 1.5)
    assert link.state == slow.state and link.state is not None
    assert (link.done_ms, link.armed, link.mode) == (slow.done_ms, slow.armed, slow.mode)
    assert link.acks == slow.acks == [(400, 0)]
    assert link.mrac_gain_norm == pytest.approx(0.31)
    assert slow.mrac_gain_norm == pytest.approx(0.31)
    assert link.mrac_error_norm == pytest.approx(0.02)
    assert link.counters.rx_messages == 7 and link.counters.rx_bad == 0
    # The pymavlink path counts each message as the fast one does (it sees no datagram).
    assert dataclasses.replace(slow.counters, rx_datagrams=1) == link.counters


def test_bad_crc_and_garbage_are_counted_not_applied(link_and_events) -> None:
    link, _ = link_and_events
    codec = MavlinkCodec(2, 1)
    frame = bytearray(codec.encode(mavlink2.MAVLink_system_time_message(0, 500)))
    frame[12] ^= 0xFF  # payload byte flipped: CRC mismatch
    link.receive_datagram(bytes(frame), 0.5)
    assert link.done_ms is None and link.counters.rx_bad == 1
    link.receive_datagram(b"\xfd\x09garbage", 0.5)
    assert link.counters.rx_bad == 2
    nan = codec.encode(mavlink2.MAVLink_named_value_float_message(1, b"MRAC_DEV", float("nan")))
    link.receive_datagram(nan, 0.5)
    assert link.mrac_gain_norm is None and link.counters.rx_rejected == 1


def test_signing_and_departure_texts_become_events(link_and_events) -> None:
    link, events = link_and_events
    codec = MavlinkCodec(2, 1)
    texts = [
        (4, b"Sig refused: unsigned 3 bad 1 replay 0"),
        (2, b"departed: outside the linear model's envelope"),
        (6, b"an ordinary message"),
    ]
    data = b"".join(codec.encode(mavlink2.MAVLink_statustext_message(s, t)) for s, t in texts)
    link.receive_datagram(data, 2.0)
    forwarded = [e for e in events if e["event"] in ("signing_refused", "departed")]
    assert [e["event"] for e in forwarded] == ["signing_refused", "departed"]
    assert "unsigned 3" in str(forwarded[0]["text"])
    assert all(e["sysid"] == 2 and e["time_s"] == 2.0 for e in forwarded)


def test_a_ticks_positions_resolved_at_once_are_each_vehicles_own() -> None:
    # 12 sessions sharing one frame (the manager's), each vehicle somewhere else: the
    # states after one batched conversion are bit for bit those read one by one.
    frame = ScenarioFrame(HOME)
    batched = [
        VehicleSession(SessionConfig(s, HOME), lambda _d: True, frame=frame) for s in range(2, 14)
    ]
    alone = [VehicleSession(SessionConfig(s, HOME), lambda _d: True) for s in range(2, 14)]
    for k, (a, b) in enumerate(zip(batched, alone, strict=True)):
        codec = MavlinkCodec(a.config.sysid, 1)
        data = b"".join(
            codec.encode(m)
            for m in (
                mavlink2.MAVLink_global_position_int_message(
                    1500,
                    473977420 + 9013 * k,
                    85455940 - 7717 * k,
                    588000 + 3001 * k,
                    100000,
                    1000 - 37 * k,
                    -20 * k,
                    0,
                    9000,
                ),
                mavlink2.MAVLink_attitude_message(1500, 0.1, 0.02, 0.5, 0.01, 0.0, -0.01),
            )
        )
        a.receive_datagram(data, 1.5)
        b.receive_datagram(data, 1.5)
    assert all(s.telemetry.pending_position for s in batched)
    resolve_positions(s.telemetry for s in batched)
    assert not any(s.telemetry.pending_position for s in batched)
    assert [s.state for s in batched] == [s.state for s in alone]
    assert len({s.state.north_m for s in batched if s.state is not None}) == 12


def test_a_latitude_off_the_earth_is_refused_and_the_last_position_kept(link_and_events) -> None:
    link, _ = link_and_events
    codec = MavlinkCodec(2, 1)
    link.receive_datagram(_telemetry(codec, 1500), 1.5)
    before = link.state
    off = mavlink2.MAVLink_global_position_int_message(1550, 900000001, 85455940, 0, 0, 0, 0, 0, 0)
    link.receive_datagram(codec.encode(off), 1.55)
    assert link.counters.rx_rejected == 1
    assert link.state == before and before is not None
    edge = mavlink2.MAVLink_global_position_int_message(1600, 900000000, 85455940, 0, 0, 0, 0, 0, 0)
    link.receive_datagram(codec.encode(edge), 1.6)  # the pole itself converts (finite)
    assert link.counters.rx_rejected == 1 and link.state is not None
    assert link.state.time_s == 1.6
