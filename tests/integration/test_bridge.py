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

import mavsdk
import pytest
from bus_support import Proc, listen_port0, recv_until, unix_endpoint
from mavsdk_support import GCS_SYSID, flown_turn_dps, start_offboard
from pymavlink.dialects.v20 import common as mavlink2

from mavform.supervision.bridge import FarSideBridge, VehicleSideBridge
from mavform.supervision.bus import connecting, open_session, wait_connected
from mavlayer.clock import wall_s

CLI = [sys.executable, "-m", "mavform.cli.supervision"]
SPEED_MPS = 12.0
TURN_DPS = 3.0


@pytest.mark.timeout(120)
def test_mavsdk_through_two_bridges_and_a_router(sim_vehicle) -> None:  # type: ignore[no-untyped-def]
    fleet = "bridged"
    procs: list[Proc] = []
    drone = None
    with contextlib.ExitStack() as stack:
        zep = stack.enter_context(unix_endpoint())
        stack.callback(_stop_all, procs)
        stack.callback(lambda: drone.destroy() if drone is not None else None)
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

        config = mavsdk.Configuration.create_manual(GCS_SYSID, 190, True)  # always heartbeats
        drone = mavsdk.Mavsdk(config)
        result = drone.add_any_connection(f"udpout://127.0.0.1:{far_port}")
        assert result is mavsdk.ConnectionResult.SUCCESS, result
        system = drone.first_autopilot(30.0)
        assert system is not None, "MAVSDK did not discover the vehicle through the bridges"
        telemetry, offboard = start_offboard(system, SPEED_MPS, TURN_DPS)
        turn_dps, _speeds = flown_turn_dps(telemetry, settle_s=4.0, window_s=3.0)
        assert abs(turn_dps - TURN_DPS) < 0.5, turn_dps
        assert abs(telemetry.fixedwing_metrics().airspeed_m_s - SPEED_MPS) < 0.5
        offboard.stop()


def _stop_all(procs: list[Proc]) -> None:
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
    """Byte-exact crossing and routing; "not forwarded" is proven by a later marker.

    A frame that must not reach a socket is followed by a marker frame that
    must: once the marker is there (bounded wait), everything before it is
    what was forwarded, with no fixed quiet window to wait out.
    """
    fleet = "rawfleet"
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(3)]
    v1, v2, gcs = socks
    for s in socks:
        s.bind(("127.0.0.1", 0))
    vside = far = None
    with listen_port0() as (a, endpoint):
        b = open_session(connecting([endpoint]))
        try:
            assert wait_connected(b, 10.0)
            vside = VehicleSideBridge(a, fleet, [(1, v1.getsockname()), (2, v2.getsockname())])
            far = FarSideBridge(b, fleet, ("127.0.0.1", 0))
            ports = vside.ports

            def pump(n: int = 20) -> None:
                for _ in range(n):
                    vside.step(0.01)
                    far.step(0.01)

            def until(sock: socket.socket, frame: bytes) -> list[bytes]:
                return recv_until(sock, lambda d: d == frame, pump=lambda: pump(2))

            key = bytes(range(32))
            hb = mavlink2.MAVLink_heartbeat_message(1, 12, 0, 0, 4, 3)
            gcs_hb = _frame(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), 245)
            # A GCS heartbeat (no target) reaches both vehicles: they learn the bridge.
            gcs.sendto(gcs_hb, far.address)
            assert until(v1, gcs_hb) == [gcs_hb] and until(v2, gcs_hb) == [gcs_hb]
            # Vehicle 1 -> GCS: two frames in one datagram, one signed, arrive unchanged.
            signed = _frame(hb, 1, key)
            plain = _frame(mavlink2.MAVLink_system_time_message(0, 1234), 1)
            v1.sendto(signed + plain, ports[1])
            got = b""
            deadline = wall_s() + 10.0
            while len(got) < len(signed + plain) and wall_s() < deadline:
                pump(2)
                gcs.settimeout(0.05)
                with contextlib.suppress(TimeoutError):
                    got += gcs.recv(65535)
            assert got == signed + plain
            assert signed[2] & 0x01 and len(signed) == len(_frame(hb, 1)) + 13
            # GCS -> vehicle 2 only (target_system 2), byte for byte, signed; then a
            # command for vehicle 1: the first thing vehicle 1 gets.
            cmd = _frame(
                mavlink2.MAVLink_command_long_message(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0), 245, key
            )
            cmd1 = _frame(
                mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0), 245, key
            )
            gcs.sendto(cmd, far.address)
            gcs.sendto(cmd1, far.address)
            assert until(v2, cmd) == [cmd]
            assert until(v1, cmd1) == [cmd1]
            # Garbage and a corrupted frame are counted and dropped, not forwarded:
            # the next good frame is the first thing vehicle 2 gets.
            bad = bytearray(cmd)
            bad[-15] ^= 0xFF
            gcs.sendto(b"\x00\x01garbage" + bytes(bad), far.address)
            gcs.sendto(cmd, far.address)
            assert until(v2, cmd) == [cmd]
            assert far.stats.dropped >= 1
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
