"""Integration: one GCS port for the fleet (``--gcs-out``), with pymavlink as the GCS.

A formation runs (real sim-vehicle processes, the traffic source, the
manager) with ``gcs_out`` pointing at a pymavlink-codec client on loopback.
The client must see every sysid (the three vehicles and the traffic source)
on its one port; a DO_SET_MODE LOITER it sends to vehicle 3 must reach the
vehicle (its HEARTBEATs show LOITER), be reported as a ``gcs_mode_change``
event and be obeyed: the manager stops commanding vehicle 3 and does not take
it back into its control mode; the other two keep formation. Both dialects.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mavform.link.dialects import dialect_named
from mavform.link.dialects.base import ModeRole
from mavform.outputs.files import read_timeseries
from mavform.running.options import RunOptions
from mavform.running.runner import run_scenario
from mavform.scenario.loader import load_scenario
from mavlayer.clock import wall_s
from mavlayer.codec import MavlinkCodec
from mavlayer.udp import UdpEndpoint

DEADLINE_S = 60.0


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_gcs_sees_the_fleet_and_its_mode_change_is_obeyed(autopilot: str, tmp_path: Path) -> None:
    gcs = UdpEndpoint("127.0.0.1", 0)
    codec = MavlinkCodec(255, 190)
    out = tmp_path / "run"
    result: dict[str, Any] = {}
    options = RunOptions(
        duration_s=150.0, make_plots=False, gcs_out=(gcs.address,), autopilot=autopilot
    )

    def fly() -> None:
        try:
            result["metrics"] = run_scenario(load_scenario("paper-s1"), out, options)
        except BaseException as exc:  # reported by the main thread
            result["error"] = exc

    run = threading.Thread(target=fly, daemon=True)
    run.start()
    seen: set[int] = set()
    router: tuple[str, int] | None = None
    loiter_seen = False
    sent = False
    hold = dialect_named(autopilot).set_mode_params(ModeRole.HOLD)
    hold_mode = dialect_named(autopilot).mode
    deadline = wall_s() + DEADLINE_S
    try:
        while wall_s() < deadline and not loiter_seen and run.is_alive():
            for data, addr in gcs.receive(0.2):
                router = addr
                for msg in codec.decode(data):
                    seen.add(msg.get_srcSystem())
                    if msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == 3 and sent:
                        mode = hold_mode(int(msg.custom_mode))
                        loiter_seen = mode is not None and mode.role is ModeRole.HOLD
            if not sent and {1, 2, 3, 254} <= seen and router is not None:
                cmd = mavlink2.MAVLink_command_long_message(
                    3, 1, mavlink2.MAV_CMD_DO_SET_MODE, 0, *hold, 0, 0, 0, 0
                )
                gcs.send_to(codec.encode(cmd), router)
                sent = True
    finally:
        run.join(timeout=300)
        gcs.close()
    assert "error" not in result, result.get("error")
    assert {1, 2, 3, 254} <= seen, seen  # every sysid on one port
    assert loiter_seen, "vehicle 3 obeyed the GCS (its heartbeats show the hold mode)"
    events = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]
    (change,) = [e for e in events if e["event"] == "gcs_mode_change"]
    assert change["sysid"] == 3 and change["command"] == "DO_SET_MODE"
    assert change["mode"] == "LOITER"
    control_event = "offboard" if autopilot == "px4" else "guided"
    retaken = [
        e
        for e in events
        if e["event"] == control_event and e["sysid"] == 3 and e["time_s"] > change["time_s"]
    ]
    assert retaken == []  # the manager left vehicle 3 to the GCS
    rows = [r for r in read_timeseries(out / "timeseries.csv") if r["sysid"] == 3]
    assert rows[-1]["mode"] == "LOITER"
    followers = result["metrics"]["followers"]
    assert abs(followers["2"]["final_e_f_m"]) < 2.0 and abs(followers["2"]["final_e_l_m"]) < 2.0
