"""The host channel's own block (mavlayer.host_step): one lockstep step for a whole host.

- The block's SYSTEM_TIME(0, T) round-trips; garbage, another message, a
  bad CRC or an ordinary SYSTEM_TIME gives no step and is counted.
- A host of three vehicles steps all of them on one such block, answers
  with one "done at T" for the host, and queues no SYSTEM_TIME of its own
  for any vehicle; the per-vehicle request it replaces gives the same
  physics; a block without a request is counted and steps nothing.
- The tests' tlog helper tells the lockstep frames from the radio's.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mavform.testing.tlog import is_lockstep_frame, radio_records, tlog_records
from mavlayer.codec import MavlinkCodec
from mavlayer.host_step import HOST_COMPID, HOST_SYSID, HostStepCodec
from mavlayer.profile import GCS_COMPID, GCS_SYSID
from sim_vehicle.dynamics.fleet import Fleet, InitialState, VehicleConfig
from sim_vehicle.endpoint.host import VehicleHost
from sim_vehicle.endpoint.param_protocol import params_for_config
from sim_vehicle.endpoint.vehicle_endpoint import VehicleIdentity

PEER = ("127.0.0.1", 40000)
CONFIG = VehicleConfig()


def test_the_step_block_round_trips_and_refuses_anything_else() -> None:
    manager, host = HostStepCodec(GCS_SYSID, GCS_COMPID), HostStepCodec(HOST_SYSID, HOST_COMPID)
    assert host.decode(manager.encode(1234)) == 1234
    assert manager.decode(host.encode(0)) == 0
    assert host.decode(manager.encode(2**32 - 1)) == 2**32 - 1
    with pytest.raises(ValueError):
        manager.encode(-1)
    other = MavlinkCodec(GCS_SYSID, GCS_COMPID)
    refused = host.rejected
    assert host.decode(b"\x00garbage") is None
    assert host.rejected > refused
    assert host.decode(other.encode(other.mav.heartbeat_encode(6, 8, 0, 0, 4))) is None
    assert host.decode(other.encode(other.mav.system_time_encode(1_700_000_000, 50))) is None
    frame = bytearray(manager.encode(50))
    frame[-1] ^= 0xFF  # the CRC
    refused = host.rejected
    assert host.decode(bytes(frame)) is None
    assert host.rejected == refused + 1


def _host(n: int = 3) -> VehicleHost:
    fleet = Fleet(CONFIG, [InitialState(north_m=100.0 * i, heading_rad=0.1 * i) for i in range(n)])
    return VehicleHost(
        fleet,
        [VehicleIdentity(i + 1, 47.0, 8.0, 400.0) for i in range(n)],
        params=[params_for_config(CONFIG) for _ in range(n)],
    )


def _lockstep_times(host: VehicleHost) -> list[int]:
    """The "done at T" each vehicle queued on its own link (drained)."""
    rx = MavlinkCodec(GCS_SYSID, GCS_COMPID)
    out = []
    for ep in host.endpoints:
        for frame, _addr in ep.take_outbox():
            for msg in rx.decode(frame):
                if msg.get_msgId() == mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME:
                    out.append(int(msg.time_boot_ms))
    return out


def test_one_block_steps_every_hosted_vehicle_and_is_answered_once() -> None:
    by_block, by_vehicle = _host(), _host()
    step = HostStepCodec(GCS_SYSID, GCS_COMPID)
    gcs = [MavlinkCodec(GCS_SYSID, GCS_COMPID) for _ in by_vehicle.endpoints]
    reply = HostStepCodec(GCS_SYSID, GCS_COMPID)
    for t_ms in (50, 100, 150):
        assert by_block.handle_host_step(step.encode(t_ms), PEER)
        assert by_block.lockstep_ready()
        assert by_block.finish_lockstep(force=False) == t_ms
        done = by_block.take_host_done()
        assert done is not None and reply.decode(done) == t_ms
        assert by_block.take_host_done() is None  # owed once
        assert _lockstep_times(by_block) == []  # no vehicle answers on its own link
        for i, codec in enumerate(gcs):
            by_vehicle.handle_datagram(codec.encode(codec.mav.system_time_encode(0, t_ms)), PEER, i)
        assert by_vehicle.finish_lockstep(force=False) == t_ms
        assert _lockstep_times(by_vehicle) == [t_ms] * 3
        assert by_vehicle.take_host_done() is None
    assert by_block.time_ms == by_vehicle.time_ms == 150
    for a, b in zip(by_block.endpoints, by_vehicle.endpoints, strict=True):
        assert a.counters.lockstep_steps == b.counters.lockstep_steps == 3
        assert a.peers == b.peers == [PEER]
    assert [by_block.snapshot(i) for i in range(3)] == [by_vehicle.snapshot(i) for i in range(3)]


def test_a_block_without_a_request_is_counted_and_steps_nothing() -> None:
    host = _host()
    gcs = MavlinkCodec(GCS_SYSID, GCS_COMPID)
    assert not host.handle_host_step(b"\xfd\x00\x00", PEER)
    assert not host.handle_host_step(gcs.encode(gcs.mav.heartbeat_encode(6, 8, 0, 0, 4)), PEER)
    assert host.host_step_refused == 2
    assert host.pending_lockstep_ms() is None
    assert host.finish_lockstep() is None and host.time_ms == 0
    assert host.take_host_done() is None


def test_the_tlog_helper_knows_a_lockstep_frame_and_keeps_the_radio(tmp_path: Path) -> None:
    """mavform.testing.tlog: lockstep SYSTEM_TIME frames out (T = 0 too), the rest kept."""
    gcs = MavlinkCodec(GCS_SYSID, GCS_COMPID)
    frames = [
        gcs.encode(gcs.mav.system_time_encode(0, 0)),
        gcs.encode(gcs.mav.heartbeat_encode(6, 8, 0, 0, 4)),
        gcs.encode(gcs.mav.system_time_encode(0, 50)),
        gcs.encode(gcs.mav.system_time_encode(1_700_000_000_000_000, 50)),
    ]
    assert [is_lockstep_frame(f) for f in frames] == [True, False, True, False]
    path = tmp_path / "v.tlog"
    path.write_bytes(b"".join(k.to_bytes(8, "big") + f for k, f in enumerate(frames)))
    assert [r[0] for r in tlog_records(path)] == [0, 1, 2, 3]
    radio = radio_records(path)
    assert [(t, msg_id) for t, _s, _c, msg_id, _p in radio] == [(1, 0), (3, 2)]
    assert all(s == GCS_SYSID and c == GCS_COMPID for _t, s, c, _m, _p in radio)
    path.write_bytes(path.read_bytes()[:-3])
    with pytest.raises(ValueError):
        tlog_records(path)
