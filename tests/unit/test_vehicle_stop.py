"""A stop signal that lands inside a message handler stops the host, silently.

The dispatcher keeps a vehicle alive through a handler's bug (``except
Exception``: logged, counted, ignored). SIGTERM's handler raises to break out
of a waiting ``poll``; should the signal arrive while a handler runs, that
raise must leave the dispatcher, not be logged as a handler's error.
"""

from __future__ import annotations

import logging
import signal

import pytest

from mavlayer.codec import MavlinkCodec
from sim_vehicle import cli
from sim_vehicle.dynamics.fleet import Fleet, InitialState, VehicleConfig
from sim_vehicle.endpoint.dispatch import Dispatcher
from sim_vehicle.endpoint.host import VehicleHost
from sim_vehicle.endpoint.param_protocol import params_for_config
from sim_vehicle.endpoint.vehicle_endpoint import VehicleIdentity

ADDR = ("127.0.0.1", 40000)


def _host() -> VehicleHost:
    config = VehicleConfig()
    return VehicleHost(
        Fleet(config, [InitialState()]),
        [VehicleIdentity(7, 47.0, 8.0, 400.0)],
        params=[params_for_config(config)],
    )


@pytest.mark.parametrize("read_as", ["fields", "object"])
def test_stop_inside_a_handler_leaves_the_dispatcher_unlogged(
    read_as: str, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    host = _host()
    stop = cli._Stop()

    def handler_hit_by_sigterm(*_args: object) -> None:
        stop.handle(signal.SIGTERM, None)  # what the signal does mid-handler

    monkeypatch.setattr(Dispatcher, "_handle_message", handler_hit_by_sigterm)
    monkeypatch.setattr(Dispatcher, "_handle_fields", handler_hit_by_sigterm)
    gcs = MavlinkCodec(255, 190)
    if read_as == "fields":  # a message of every tick: its fields (dispatch.FIELD_VIEWS)
        datagram = gcs.encode(gcs.mav.system_time_encode(0, 50))
    else:
        datagram = gcs.encode(gcs.mav.param_request_list_encode(7, 1))
    with caplog.at_level(logging.DEBUG), pytest.raises(cli._StopRequestedError):
        host.handle_datagram(datagram, ADDR)
    assert stop.requested
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert host.endpoints[0].counters.ignored_messages == 0
