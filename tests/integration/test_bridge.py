"""MAVLink over zenoh: two bridges linked by a router-mode session (separate processes).

The issue's "done means": a real sim-vehicle, a vehicle-side bridge, a
``mavform router`` and a far-side bridge, and unmodified MAVSDK-Python on the
far bridge's UDP port reads telemetry and flies an offboard
VelocityBodyYawspeed setpoint. A second test checks, in-process, that frames
(signed ones too) cross byte for byte and are routed by target system.
"""

from __future__ import annotations

import contextlib
import socket
import sys

import pytest
from bus_support import Proc, free_tcp_port
from mavsdk_support import flown_turn_dps, recv_burst, start_offboard
from pymavlink.dialects.v20 import common as mavlink2

from mavform.supervision.bridge import FarSideBridge, VehicleSideBridge
from mavform.supervision.bus import BusConfig, connecting, open_session, wait_connected
from mavlayer.clock import wall_s

CLI = [sys.executable, "-m", "mavform.cli.supervision"]
SPEED_MPS = 12.0
TURN_DPS = 3.0


@pytest.mark.timeout(120)
def test_mavsdk_through_two_bridges_and_a_router(sim_vehicle) -> None:  # type: ignore[no-untyped-def]
    mavsdk = pytest.importorskip("mavsdk")

    zport, fleet = free_tcp_port(), "bridged"
    zep = f"tcp/127.0.0.1:{zport}"
    procs: list[Proc] = []
    drone = None
    try:
        router = Proc([*CLI, "router", "--listen", zep])
        procs.append(router)
        router.wait_line(lambda s: s.startswith("mavform router listening"))
        vehicle = sim_vehicle("--sysid", "1")
        host, vport = vehicle.address
        vside = Proc(
            [*CLI, "bridge", "--fleet", fleet, "--vehicle", f"1={host}:{vport}", "--connect", zep]
        )
        procs.append(vside)
        vside.wait_line(lambda s: "vehicles" in s)
        far = Proc([*CLI, "bridge", "--fleet", fleet, "--udp", "127.0.0.1:0", "--connect", zep])
        procs.append(far)
        line = far.wait_line(lambda s: "udp on" in s)
        far_port = int(line.rsplit(":", 1)[1])

        config = mavsdk.Configuration.create_manual(245, 190, True)  # always send heartbeats
        drone = mavsdk.Mavsdk(config)
        assert int(drone.add_any_connection(f"udpout://127.0.0.1:{far_port}")) in (0, 1)
        system = drone.first_autopilot(30.0)
        assert system is not None, "MAVSDK did not discover the vehicle through the bridges"
        telemetry, offboard = start_offboard(system, SPEED_MPS, TURN_DPS)
        turn_dps, _speeds = flown_turn_dps(telemetry, settle_s=4.0, window_s=3.0)
        assert abs(turn_dps - TURN_DPS) < 0.5, turn_dps
        assert abs(telemetry.fixedwing_metrics().airspeed_m_s - SPEED_MPS) < 0.5
        offboard.stop()
    finally:
        if drone is not None:
            drone.destroy()
        for p in reversed(procs):
            p.p.terminate()
            p.stop()


def _frame(msg, sysid: int, key: bytes | None = None) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.link_id = 1
        mav.signing.timestamp = 1
        mav.signing.sign_outgoing = True
    return bytes(msg.pack(mav))


@pytest.mark.timeout(60)
def test_frames_cross_unchanged_and_are_routed_by_target() -> None:
    zport, fleet = free_tcp_port(), "rawfleet"
    a = open_session(BusConfig(listen=(f"tcp/127.0.0.1:{zport}",)))
    b = open_session(connecting([f"tcp/127.0.0.1:{zport}"]))
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(3)]
    v1, v2, gcs = socks
    for s in socks:
        s.bind(("127.0.0.1", 0))
    vside = far = None
    try:
        assert wait_connected(b, 10.0)
        vside = VehicleSideBridge(a, fleet, [(1, v1.getsockname()), (2, v2.getsockname())])
        far = FarSideBridge(b, fleet, ("127.0.0.1", 0))
        ports = vside.ports

        def pump(n: int = 20) -> None:
            for _ in range(n):
                vside.step(0.01)
                far.step(0.01)

        key = bytes(range(32))
        hb = mavlink2.MAVLink_heartbeat_message(1, 12, 0, 0, 4, 3)
        gcs_hb = _frame(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), 245)
        # A GCS heartbeat (no target) reaches both vehicles: they learn the bridge.
        gcs.sendto(gcs_hb, far.address)
        pump()
        assert v1.recv(65535) == gcs_hb and v2.recv(65535) == gcs_hb
        # Vehicle 1 -> GCS: two frames in one datagram, one signed, arrive unchanged.
        signed = _frame(hb, 1, key)
        plain = _frame(mavlink2.MAVLink_system_time_message(0, 1234), 1)
        v1.sendto(signed + plain, ports[1])
        got = b""
        deadline = wall_s() + 5.0
        while len(got) < len(signed + plain) and wall_s() < deadline:
            pump(2)
            gcs.settimeout(0.05)
            with contextlib.suppress(TimeoutError):
                got += gcs.recv(65535)
        assert got == signed + plain
        assert signed[2] & 0x01 and len(signed) == len(_frame(hb, 1)) + 13
        # GCS -> vehicle 2 only (target_system 2), byte for byte, signed.
        cmd = _frame(
            mavlink2.MAVLink_command_long_message(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0), 245, key
        )
        gcs.sendto(cmd, far.address)
        pump()
        assert recv_burst(v2, first_timeout_s=5.0) == [cmd]
        v1.settimeout(0.3)
        with pytest.raises(TimeoutError):
            v1.recv(65535)
        # Garbage and a corrupted frame are counted and dropped, not forwarded.
        bad = bytearray(cmd)
        bad[-15] ^= 0xFF
        gcs.sendto(b"\x00\x01garbage" + bytes(bad), far.address)
        pump()
        assert far.stats.dropped >= 1
        v2.settimeout(0.3)
        with pytest.raises(TimeoutError):
            v2.recv(65535)
        # A stranger on the vehicle-side port cannot speak for vehicle 1.
        gcs.sendto(plain, ports[1])
        pump()
        assert vside.stats.dropped == 1
    finally:
        for br in (vside, far):
            if br is not None:
                br.close()
        for s in socks:
            s.close()
        b.close()
        a.close()
