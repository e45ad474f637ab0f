"""A host's telemetry built for the fleet at once equals the per-vehicle telemetry, frame for
frame: same messages, same order, same bytes (with the real Fleet, no sockets)."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mavlayer.codec import MavlinkCodec
from sim_vehicle.dynamics.fleet import Fleet, InitialState, VehicleConfig
from sim_vehicle.endpoint import streams
from sim_vehicle.endpoint.host import VehicleHost
from sim_vehicle.endpoint.param_protocol import params_for_config
from sim_vehicle.endpoint.vehicle_endpoint import VehicleIdentity

ADDR = ("127.0.0.1", 40000)
CONFIG = VehicleConfig()
N = 12


def _host() -> VehicleHost:
    fleet = Fleet(
        CONFIG,
        [InitialState(east_m=120.0 * i, north_m=-40.0 * i, heading_rad=0.3 * i) for i in range(N)],
    )
    idents = [VehicleIdentity(10 + i, 47.0, 8.0, 400.0 + i) for i in range(N)]
    host = VehicleHost(fleet, idents, params=[params_for_config(CONFIG) for _ in range(N)])
    for ep in host.endpoints:
        ep.add_peer(ADDR)
    return host


def _drive(host: VehicleHost) -> list[list[bytes]]:
    """5 s of flight with turns, a fault, an odd stream rate and a request; every frame."""
    gcs = [MavlinkCodec(255, 190) for _ in range(N)]
    out: list[list[bytes]] = []
    host.emit_initial()
    for k in range(1, 101):
        t_ms = 50 * k
        for i, codec in enumerate(gcs):
            rate = 0.05 * math.sin(0.01 * k + i)
            frames = [
                codec.encode(
                    codec.mav.set_position_target_local_ned_encode(
                        t_ms, 10 + i, 1, 8, 1479, 0, 0, 0, 11.0 + i % 3, 0, 0, 0, 0, 0, 0, rate
                    )
                )
            ]
            if k == 10 and i == 3:  # vehicle 3's ATTITUDE at 7 Hz: out of phase with the rest
                frames.append(
                    codec.encode(
                        codec.mav.command_long_encode(
                            13, 1, 511, 0, mavlink2.MAVLINK_MSG_ID_ATTITUDE, 142_857, 0, 0, 0, 0, 0
                        )
                    )
                )
            if k == 30 and i == 5:  # a GLOBAL_POSITION_INT on request, between steps
                frames.append(
                    codec.encode(
                        codec.mav.command_long_encode(
                            15,
                            1,
                            512,
                            0,
                            mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                            0,
                            0,
                            0,
                            0,
                            0,
                            0,
                        )
                    )
                )
            frames.append(codec.encode(codec.mav.system_time_encode(0, t_ms)))
            host.handle_datagram(b"".join(frames), ADDR, i)
        if k == 40:
            host.schedule_fault(2, 0, 20.0, (t_ms + 120) / 1000.0)
        host.finish_lockstep(force=False)
        out.append([frame for ep in host.endpoints for frame, _ in ep.take_outbox()])
    return out


def test_batched_emission_is_the_per_vehicle_emission(monkeypatch: pytest.MonkeyPatch) -> None:
    batched = _drive(_host())
    monkeypatch.setattr(streams, "BATCH_MIN_VEHICLES", 10**6)
    alone = _drive(_host())
    assert sum(len(step) for step in alone) > 100 * N * 2
    assert batched == alone


def test_the_batch_path_is_taken(monkeypatch: pytest.MonkeyPatch) -> None:
    """The comparison above compares two paths: the batched builders do run."""
    calls: list[int] = []
    real = streams.telemetry_batch.attitude_rows

    def counting(cols: streams.telemetry_batch.LinearColumns) -> list[object]:
        calls.append(len(cols.time_boot_ms))
        return real(cols)  # type: ignore[return-value]

    monkeypatch.setattr(streams.telemetry_batch, "attitude_rows", counting)
    _drive(_host())
    assert calls and max(calls) == N
