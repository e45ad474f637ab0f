"""Integration: a GCS's RTL and LOITER buttons, through the fleet's GCS port, in the events.

A formation runs in real time (real sim-vehicle processes, the manager) with
``gcs_out`` pointing at a pymavlink-codec client on loopback. The client sends
MAV_CMD_NAV_RETURN_TO_LAUNCH to vehicle 3 and MAV_CMD_NAV_LOITER_UNLIM to
vehicle 2 (what QGroundControl's RTL and hold buttons send; before issue 14
the PX4-dialect vehicle answered RTL UNSUPPORTED). Both must reach the
vehicles (COMMAND_ACK ACCEPTED, their HEARTBEATs show RTL and LOITER), and
``events.jsonl`` must say so: the router's ``gcs_mode_change`` and the
session's report of the vehicle's new mode. Both dialects.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mavform.link.dialects import dialect_named
from mavform.running.options import RunOptions
from mavform.running.runner import run_scenario
from mavform.scenario.loader import load_scenario
from mavlayer.clock import wall_s
from mavlayer.codec import MavlinkCodec
from mavlayer.udp import UdpEndpoint

DEADLINE_S = 60.0
BUTTONS = {3: mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH, 2: mavlink2.MAV_CMD_NAV_LOITER_UNLIM}
WANTED = {3: "RTL", 2: "LOITER"}


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_gcs_rtl_and_loiter_show_in_the_events(autopilot: str, tmp_path: Path) -> None:
    gcs = UdpEndpoint("127.0.0.1", 0)
    codec = MavlinkCodec(255, 190)
    out = tmp_path / "run"
    result: dict[str, Any] = {}
    options = RunOptions(
        duration_s=30.0, make_plots=False, gcs_out=(gcs.address,), autopilot=autopilot
    )

    def fly() -> None:
        try:
            result["metrics"] = run_scenario(load_scenario("paper-s1"), out, options)
        except BaseException as exc:  # reported by the main thread
            result["error"] = exc

    run = threading.Thread(target=fly, daemon=True)
    run.start()
    mode_of = dialect_named(autopilot).mode
    seen: set[int] = set()
    flying: set[int] = set()
    router: tuple[str, int] | None = None
    acks: dict[int, int] = {}
    modes: dict[int, str] = {}
    sent = False
    deadline = wall_s() + DEADLINE_S
    try:
        while (
            wall_s() < deadline
            and run.is_alive()
            and not (sent and all(modes.get(s) == WANTED[s] for s in BUTTONS))
        ):
            for data, addr in gcs.receive(0.2):
                router = addr
                for msg in codec.decode(data):
                    sysid = msg.get_srcSystem()
                    seen.add(sysid)
                    if msg.get_type() == "HEARTBEAT" and sysid in BUTTONS:
                        mode = mode_of(int(msg.custom_mode))
                        if mode is not None:
                            modes[sysid] = mode.name
                            if mode.name in ("OFFBOARD", "GUIDED"):
                                flying.add(sysid)
                    if msg.get_type() == "COMMAND_ACK" and msg.command in BUTTONS.values():
                        acks[int(msg.command)] = int(msg.result)
            if not sent and set(BUTTONS) <= flying and router is not None:
                for sysid, command in BUTTONS.items():
                    cmd = mavlink2.MAVLink_command_long_message(
                        sysid, 1, command, 0, 0, 0, 0, 0, 0, 0, 0
                    )
                    gcs.send_to(codec.encode(cmd), router)
                sent = True
    finally:
        run.join(timeout=120)
        gcs.close()
    assert "error" not in result, result.get("error")
    assert sent, f"the vehicles never flew in the manager's control mode: {modes}"
    assert acks == {c: mavlink2.MAV_RESULT_ACCEPTED for c in BUTTONS.values()}, acks
    assert all(modes.get(s) == WANTED[s] for s in BUTTONS), modes
    events = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]
    commands = {e["sysid"]: e["command"] for e in events if e["event"] == "gcs_mode_change"}
    assert commands == {3: "NAV_RETURN_TO_LAUNCH", 2: "NAV_LOITER_UNLIM"}
    for sysid, mode in WANTED.items():
        reported = [
            e
            for e in events
            if e["sysid"] == sysid
            and e["event"] in ("mode_changed", "left_offboard", "left_guided")
            and e.get("mode") == mode
        ]
        assert reported, f"vehicle {sysid}'s {mode} is not in the events: {events}"
