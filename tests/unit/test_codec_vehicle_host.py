"""VehicleHost.handle_datagram under hostile input, with the real Fleet (no sockets)."""

from __future__ import annotations

import dataclasses
import logging
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavlayer.codec import MavlinkCodec
from sim_vehicle.dynamics.fleet import Fleet, InitialState, VehicleConfig
from sim_vehicle.endpoint import telemetry
from sim_vehicle.endpoint.host import VehicleHost
from sim_vehicle.endpoint.param_protocol import params_for_config
from sim_vehicle.endpoint.vehicle_endpoint import VehicleIdentity, join_frames

ADDR = ("127.0.0.1", 40000)
CONFIG = VehicleConfig()


def _host(n: int = 1) -> VehicleHost:
    fleet = Fleet(CONFIG, [InitialState(east_m=100.0 * i) for i in range(n)])
    idents = [VehicleIdentity(10 + i, 47.0, 8.0, 400.0) for i in range(n)]
    return VehicleHost(fleet, idents, params=[params_for_config(CONFIG) for _ in range(n)])


FIELDS = st.floats(allow_nan=True, allow_infinity=True, width=32)


@settings(max_examples=50, deadline=None)
@given(
    st.lists(
        st.tuples(st.sampled_from([84, 82, 76, 23, 2]), FIELDS, FIELDS, st.integers(0, 4095)),
        max_size=8,
    ),
    st.binary(max_size=64),
)
def test_hostile_messages_never_crash_and_vehicle_keeps_flying(ops, junk) -> None:  # type: ignore[no-untyped-def]
    host = _host()
    gcs = MavlinkCodec(255, 190)
    for kind, a, b, mask in ops:
        if kind == 84:
            msg = gcs.mav.set_position_target_local_ned_encode(
                0, 10, 1, 8, mask, 0, 0, 0, a, 0, 0, 0, 0, 0, 0, b
            )
        elif kind == 82:
            msg = gcs.mav.set_attitude_target_encode(0, 10, 1, mask & 255, [a, b, 0, 0], 0, 0, 0, 0)
        elif kind == 76:
            msg = gcs.mav.command_long_encode(10, 1, mask, 0, a, b, a, b, a, b, a)
        elif kind == 23:
            msg = gcs.mav.param_set_encode(10, 1, b"FW_R_LIM", a, 9)
        else:
            msg = gcs.mav.system_time_encode(0, mask)
        host.handle_datagram(gcs.encode(msg), ADDR)
        host.handle_datagram(junk, ADDR)
    host.finish_lockstep()
    host.step_to_ms(host.time_ms + 500)
    f = host.fleet
    assert math.isfinite(float(f.north_m[0])) and math.isfinite(float(f.airspeed_mps[0]))
    airspeed_mps = float(f.airspeed_mps[0])
    assert airspeed_mps >= 1.0 and airspeed_mps <= 30.0
    assert host.endpoints[0].outbox, "it still talks"


def test_many_vehicles_each_answer_for_their_own_sysid() -> None:
    host = _host(3)
    gcs = MavlinkCodec(255, 190)
    rx = MavlinkCodec(255, 190)
    for i in range(3):
        cmd = gcs.mav.command_long_encode(10 + i, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        host.handle_datagram(gcs.encode(cmd), ADDR, vehicle=i)
        wrong = gcs.mav.command_long_encode(99, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        host.handle_datagram(gcs.encode(wrong), ADDR, vehicle=i)
    for i, link in enumerate(host.endpoints):
        acks = [
            x for f, _ in link.take_outbox() for x in rx.decode(f) if x.get_type() == "COMMAND_ACK"
        ]
        assert len(acks) == 1 and acks[0].get_srcSystem() == 10 + i
        assert link.armed and link.counters.not_for_us == 1
    host.step_to_ms(2000)
    assert len({round(float(e)) for e in host.fleet.east_m}) == 3


def test_lockstep_request_far_ahead_is_refused_and_counted() -> None:
    host = _host()
    gcs = MavlinkCodec(255, 190)
    link = host.endpoints[0]
    hours_ms = 3 * 3600 * 1000
    host.handle_datagram(gcs.encode(gcs.mav.system_time_encode(0, hours_ms)), ADDR)
    assert host.pending_lockstep_ms() is None
    assert host.finish_lockstep() is None and host.time_ms == 0
    assert link.counters.lockstep_refused == 1 and link.rejected >= 1
    # an honest step right after is still followed
    host.handle_datagram(gcs.encode(gcs.mav.system_time_encode(0, 50)), ADDR)
    assert host.finish_lockstep() == 50 and host.time_ms == 50
    assert link.counters.lockstep_steps == 1


def test_lockstep_step_answers_with_one_datagram_ending_in_done() -> None:
    host = _host()
    gcs = MavlinkCodec(255, 190)
    rx = MavlinkCodec(255, 190)
    link = host.endpoints[0]
    host.emit_initial()
    link.take_outbox()
    other = ("127.0.0.1", 40001)
    link.add_peer(other)
    for t_ms in (50, 100, 150, 200):
        setpoint = gcs.mav.set_position_target_local_ned_encode(
            t_ms, 10, 1, 8, 1479, 0, 0, 0, 11.0, 0, 0, 0, 0, 0, 0, 0.02
        )
        step = gcs.mav.system_time_encode(0, t_ms)
        host.handle_datagram(gcs.encode(setpoint) + gcs.encode(step), ADDR)
        host.finish_lockstep()
        datagrams = link.take_datagrams()
        to_manager = [d for d, a in datagrams if a == ADDR]
        assert len(to_manager) == 1, "telemetry and done travel together"
        msgs = rx.decode(to_manager[0])
        assert msgs[-1].get_type() == "SYSTEM_TIME" and msgs[-1].time_boot_ms == t_ms
        assert all(m.get_type() != "SYSTEM_TIME" for m in msgs[:-1])
        to_other = [rx.decode(d) for d, a in datagrams if a == other]
        assert all(m.get_type() != "SYSTEM_TIME" for ms in to_other for m in ms)
    assert link.counters.setpoints_accepted == 4


def test_take_datagrams_keeps_order_and_size_bound() -> None:
    host = _host()
    link = host.endpoints[0]
    rx = MavlinkCodec(255, 190)
    for k in range(40):
        link.send(telemetry.statustext(6, f"message {k:02d} " + "x" * 30), ADDR)
    datagrams = link.take_datagrams(max_bytes=300)
    assert len(datagrams) > 1 and all(len(d) <= 300 for d, _ in datagrams)
    texts = [m.text for d, _ in datagrams for m in rx.decode(d)]
    assert texts == [f"message {k:02d} " + "x" * 30 for k in range(40)]
    assert not link.outbox


def test_join_frames_cuts_before_the_bound_and_keeps_every_byte() -> None:
    frames = [bytes([k]) * n for k, n in enumerate((100, 150, 60, 300, 10, 10))]
    datagrams = join_frames(frames, 250)
    # 100+150 fit; 60 opens the next; 300 is over the bound and goes alone; 10+10 close.
    assert [len(d) for d in datagrams] == [250, 60, 300, 20]
    assert b"".join(datagrams) == b"".join(frames)
    assert join_frames([], 250) == []


def _messages(host: VehicleHost, rx: MavlinkCodec) -> list:  # type: ignore[type-arg]
    return [m for f, _ in host.endpoints[0].take_outbox() for m in rx.decode(f)]


def _named(msgs: list, name: str) -> list[float]:  # type: ignore[type-arg]
    return [m.value for m in msgs if m.get_type() == "NAMED_VALUE_FLOAT" and m.name == name]


def test_mrac_status_streams_at_2_hz_and_shows_adaptation_after_a_fault() -> None:
    host = _host()
    link = host.endpoints[0]
    link.add_peer(ADDR)
    rx = MavlinkCodec(255, 190)
    host.step_to_ms(2000)
    msgs = _messages(host, rx)
    dev, err = _named(msgs, "MRAC_DEV"), _named(msgs, "MRAC_ERR")
    assert len(dev) == len(err) == 5  # 2 Hz over 2 s, from the first step
    assert all(math.isfinite(v) and v >= 0.0 for v in dev + err)
    assert max(dev) < 1e-6, "a healthy trimmed vehicle stays on its nominal gains"
    host.schedule_fault(0, 2, 20.0, 2.0)  # aileron stuck at 20 deg (eq 5)
    host.step_to_ms(12_000)
    msgs = _messages(host, rx)
    dev = _named(msgs, "MRAC_DEV")
    assert len(dev) == 20 and dev[-1] > 1e-3, "the MRAC adapts away from nominal"
    gcs = MavlinkCodec(255, 190)
    set_10hz = gcs.mav.command_long_encode(10, 1, 511, 0, 251, 100_000, 0, 0, 0, 0, 0)
    host.handle_datagram(gcs.encode(set_10hz), ADDR)
    host.step_to_ms(13_000)
    assert len(_named(_messages(host, rx), "MRAC_ERR")) == 10
    off = gcs.mav.command_long_encode(10, 1, 511, 0, 251, -1, 0, 0, 0, 0, 0)
    host.handle_datagram(gcs.encode(off), ADDR)
    host.step_to_ms(14_000)
    assert not _named(_messages(host, rx), "MRAC_ERR")


def test_departure_is_announced_once_and_clears_control_health_bits() -> None:
    config = VehicleConfig(departure_rate_rps=0.05)
    fleet = Fleet(config, [InitialState()])
    host = VehicleHost(fleet, [VehicleIdentity(10, 47.0, 8.0, 400.0)])
    link = host.endpoints[0]
    link.add_peer(ADDR)
    rx = MavlinkCodec(255, 190)
    host.schedule_fault(0, 0, 10.0, 0.1)  # elevator stuck: the rates leave the small envelope
    texts, status = [], []
    for t_ms in range(50, 10_001, 50):
        host.step_to_ms(t_ms)
        msgs = _messages(host, rx)
        texts += [m.text for m in msgs if m.get_type() == "STATUSTEXT" and m.severity == 2]
        status += [m for m in msgs if m.get_type() == "SYS_STATUS"]
    assert bool(fleet.departed[0])
    assert texts.count("departed: outside the linear model's envelope") == 1
    assert link.counters.departures == 1
    last = status[-1]
    assert not last.onboard_control_sensors_health & telemetry.DEPARTED_UNHEALTHY
    assert last.onboard_control_sensors_present & telemetry.DEPARTED_UNHEALTHY
    assert status[0].onboard_control_sensors_health & telemetry.DEPARTED_UNHEALTHY


def _endpoint_outcome(host: VehicleHost) -> tuple[object, ...]:
    """What a datagram can change in a host of one vehicle."""
    ep = host.endpoints[0]
    f = host.fleet
    return (
        dataclasses.astuple(ep.counters),
        dataclasses.astuple(ep.codec.stats),
        ep.setpoint,
        ep.mode,
        ep.armed,
        ep.lockstep_target_ms,
        list(ep.lockstep_replies),
        list(ep.peers),
        [frame for frame, _addr in ep.outbox],
        f._r_cmd.tobytes(),
        f._r_cmd_in.tobytes(),
    )


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.sampled_from([84, 2, 0, 21, 76]),
            FIELDS,
            FIELDS,
            st.integers(0, 4095),
            st.sampled_from([0, 10, 11]),  # target system: all, this vehicle, another
            st.booleans(),  # a payload byte flipped: bad CRC
            st.sampled_from(["clean", "junk before", "cut tail"]),
        ),
        max_size=10,
    ),
)
def test_fields_and_objects_give_the_same_vehicle(ops) -> None:  # type: ignore[no-untyped-def]
    """The messages of every tick read as their fields (dispatch.FIELD_VIEWS) leave a
    vehicle exactly as pymavlink's objects do: counters, codec stats, setpoint, mode,
    lockstep request, peers, replies queued and the fleet's command."""
    hosts = [_host(), _host()]
    hosts[1].dispatcher.read_fields = False
    gcs = [MavlinkCodec(255, 190), MavlinkCodec(255, 190)]
    for kind, a, b, mask, target, corrupt, wrap in ops:
        frames = []
        for codec in gcs:
            mav = codec.mav
            if kind == 84:
                msg = mav.set_position_target_local_ned_encode(
                    0, target, 1, (1, 8, 12)[mask % 3], mask, 0, 0, a, a, b, 0, 0, 0, 0, 0, b
                )
            elif kind == 2:
                msg = mav.system_time_encode(0 if mask % 2 else mask, mask)
            elif kind == 0:
                msg = mav.heartbeat_encode(6, 8, 0, 0, 0)
            elif kind == 21:
                msg = mav.param_request_list_encode(target, 1)
            else:
                msg = mav.command_long_encode(target, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)
            frame = bytearray(codec.encode(msg))
            if corrupt:
                frame[-3] ^= 0x5A
            data = bytes(frame) + codec.encode(mav.system_time_encode(0, 50))
            if wrap == "junk before":  # the checked parser, inside the decoder's datagram
                data = b"junk" + data
            elif wrap == "cut tail":
                data += data[:7]
            frames.append(data)
        for host, data in zip(hosts, frames, strict=True):
            host.handle_datagram(data, ADDR)
        assert _endpoint_outcome(hosts[0]) == _endpoint_outcome(hosts[1])


@pytest.mark.parametrize("read_fields", [True, False])
def test_a_handler_bug_is_counted_and_the_datagram_goes_on(
    read_fields: bool, caplog: pytest.LogCaptureFixture
) -> None:
    """A handler that raises (here the lockstep's, on a step request read as fields or as
    an object) is logged and counted; the setpoint after it in the datagram still lands."""
    host = _host()
    host.dispatcher.read_fields = read_fields

    def broken(*_args: object) -> None:
        raise RuntimeError("a handler bug")

    host.dispatcher._handlers["SYSTEM_TIME"] = broken
    gcs = MavlinkCodec(255, 190)
    setpoint = gcs.mav.set_position_target_local_ned_encode(
        0, 10, 1, 8, 0b0000010111000111, 0, 0, 0, 14.0, 0, 0, 0, 0, 0, 0, 0.01
    )
    data = gcs.encode(gcs.mav.system_time_encode(0, 50)) + gcs.encode(setpoint)
    with caplog.at_level(logging.ERROR):
        host.handle_datagram(data, ADDR)
    ep = host.endpoints[0]
    assert ep.counters.ignored_messages == 1
    assert ep.counters.setpoints_accepted == 1 and ep.setpoint is not None
    assert [r.getMessage() for r in caplog.records] == ["error handling SYSTEM_TIME"]
