"""MAVLink signing through ``mavform bridge`` (issue 5), over real processes and loopback.

1. A signed sim-vehicle behind a vehicle-side bridge with the key, a
   ``mavform router`` and a far-side bridge with the key: unsigned
   MAVSDK-Python on the far bridge's port reads telemetry and flies an
   offboard VelocityBodyYawspeed turn, while an attacker session puts
   unsigned, wrongly signed and replayed setpoints (a hard turn the other
   way) straight on the zenoh ``tx`` key. The turn flown is MAVSDK's, the
   vehicle's own rejection counter (SYS_STATUS errors_comm) does not move,
   and the vehicle-side bridge reports the refusals in its stats line.
2. In-process, the exact counts: the vehicle's socket receives only the
   genuine frames; the far side signs unsigned client frames, passes signed
   ones and leaves frames to its clients untouched.
"""

from __future__ import annotations

import os
import socket
import sys
import threading
from pathlib import Path

import mavsdk
import pytest
from bus_support import Proc, listen_port0, recv_until, unix_endpoint
from mavsdk_support import (
    GCS_SYSID,
    OFFBOARD_MAIN_MODE,
    flown_turn_dps,
    start_offboard,
    wait_until,
)
from pymavlink.dialects.v20 import common as mavlink2

from mavform.supervision.bridge import FarSideBridge, FrameSigner, VehicleSideBridge
from mavform.supervision.bus import connecting, open_session, wait_connected
from mavlayer.clock import wall_s, wall_sleep_s
from mavlayer.codec import MavlinkCodec
from mavlayer.keyfile import SecretKey

CLI = [sys.executable, "-m", "mavform.cli.supervision"]
KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
SPEED_MPS = 12.0
TURN_DPS = 3.0
BODY_NED = mavlink2.MAV_FRAME_BODY_NED


def _key_file(tmp_path: Path) -> Path:
    path = tmp_path / "fleet.key"
    path.write_text(KEY.hex() + "\n", encoding="ascii")
    os.chmod(path, 0o600)
    return path


def _setpoint(speed_mps: float, yaw_rate_rps: float, target: int = 1):  # type: ignore[no-untyped-def]
    return mavlink2.MAVLink_set_position_target_local_ned_message(
        0, target, 1, BODY_NED, 1479, 0, 0, 0, speed_mps, 0, 0, 0, 0, 0, 0, yaw_rate_rps
    )


def _encoder(sysid: int, key: bytes | None) -> MavlinkCodec:
    codec = MavlinkCodec(sysid, 190)
    if key is not None:
        codec.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=lambda _m: False)
    return codec


class SysStatusWatcher:
    """A raw UDP client of the far bridge that keeps the vehicle's last SYS_STATUS.errors_comm."""

    def __init__(self, far_port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.addr = ("127.0.0.1", far_port)
        self.errors_comm: int | None = None
        self.statuses = 0
        self._stop = threading.Event()
        self._codec = MavlinkCodec(246, 190)
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            if wall_s() >= next_hb:  # stay a known client of the far bridge
                hb = self._codec.mav.heartbeat_encode(6, 8, 0, 0, 4)
                self.sock.sendto(self._codec.encode(hb), self.addr)
                next_hb = wall_s() + 1.0
            try:
                data = self.sock.recv(65535)
            except TimeoutError:
                continue
            for msg in self._codec.decode(data):
                if msg.get_type() == "SYS_STATUS" and msg.get_srcSystem() == 1:
                    self.errors_comm = int(msg.errors_comm)
                    self.statuses += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.sock.close()


class Attacker:
    """A zenoh session on the bus putting forged setpoints on ``mavlink/1/tx``.

    Unsigned, wrongly signed, and replays of genuine signed frames it saw on
    the ``tx`` keys; all ask for a 7 m/s hard left turn.
    """

    def __init__(self, endpoint: str, fleet: str) -> None:
        self.session = open_session(connecting([endpoint]))
        self.key = f"mavform/{fleet}/mavlink/1/tx"
        self.captured: list[bytes] = []
        self.sub = self.session.declare_subscriber(
            f"mavform/{fleet}/mavlink/*/tx", lambda s: self.captured.append(s.payload.to_bytes())
        )
        self.sent = {"unsigned": 0, "wrong": 0, "replay": 0}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        plain, wrong = _encoder(245, None), _encoder(245, OTHER_KEY)
        forged = _setpoint(7.0, -0.3)
        while not self._stop.is_set():
            self.session.put(self.key, plain.encode(forged))
            self.session.put(self.key, wrong.encode(forged))
            self.sent["unsigned"] += 1
            self.sent["wrong"] += 1
            signed = [f for f in list(self.captured) if f[2] & 1]
            if signed:
                self.session.put(self.key, signed[0])  # the oldest genuine frame, again
                self.sent["replay"] += 1
            wall_sleep_s(0.05)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.sub.undeclare()
        self.session.close()


@pytest.mark.timeout(120)
def test_unsigned_mavsdk_flies_a_signed_vehicle_through_signing_bridges(  # type: ignore[no-untyped-def]
    sim_vehicle, tmp_path: Path
) -> None:
    key_file = str(_key_file(tmp_path))
    fleet = "signedfleet"
    with unix_endpoint() as zep:
        _fly_signed_through_bridges(sim_vehicle, key_file, fleet, zep)


def _fly_signed_through_bridges(sim_vehicle, key_file: str, fleet: str, zep: str) -> None:  # type: ignore[no-untyped-def]
    procs: list[Proc] = []
    drone = watcher = attacker = None
    try:
        router = Proc([*CLI, "router", "--listen", zep])
        procs.append(router)
        router.wait_line(lambda s: s.startswith("mavform router listening"))
        vehicle = sim_vehicle("--sysid", "1", "--signing-key-file", key_file)
        host, vport = vehicle.address
        vside = Proc(
            [
                *CLI,
                "bridge",
                "--fleet",
                fleet,
                "--vehicle",
                f"1={host}:{vport}",
                "--connect",
                zep,
                "--signing-key-file",
                key_file,
                "--stats-interval-s",
                "1",
            ]
        )
        procs.append(vside)
        vside.wait_line(lambda s: "vehicles" in s)
        far = Proc(
            [
                *CLI,
                "bridge",
                "--fleet",
                fleet,
                "--udp",
                "127.0.0.1:0",
                "--connect",
                zep,
                "--signing-key-file",
                key_file,
                "--signing-link-id",
                "7",
            ]
        )
        procs.append(far)
        far_port = int(far.wait_line(lambda s: "udp on" in s).rsplit(":", 1)[1])

        config = mavsdk.Configuration.create_manual(GCS_SYSID, 190, True)  # always heartbeats
        drone = mavsdk.Mavsdk(config)
        result = drone.add_any_connection(f"udpout://127.0.0.1:{far_port}")
        assert result is mavsdk.ConnectionResult.SUCCESS, result
        system = drone.first_autopilot(30.0)
        assert system is not None, "MAVSDK did not discover the signed vehicle through the bridges"
        # arming is refused by the signed vehicle unless the far bridge signed it
        telemetry, offboard = start_offboard(system, SPEED_MPS, TURN_DPS)

        watcher = SysStatusWatcher(far_port)
        assert wait_until(lambda: watcher.statuses >= 2, 10.0), (
            "no SYS_STATUS through the far bridge"
        )
        errors_before = watcher.errors_comm
        attacker = Attacker(zep, fleet)
        assert wait_until(lambda: any(f[2] & 1 for f in attacker.captured), 10.0)
        attacker.start()

        turn_dps, _speeds = flown_turn_dps(telemetry, settle_s=3.0, window_s=3.0)
        assert abs(turn_dps - TURN_DPS) < 0.5, turn_dps  # forged: -17 deg/s
        assert abs(telemetry.fixedwing_metrics().airspeed_m_s - SPEED_MPS) < 0.5
        assert int(telemetry.flight_mode()) == OFFBOARD_MAIN_MODE

        statuses = watcher.statuses
        assert wait_until(lambda: watcher.statuses >= statuses + 2, 20.0)
        assert all(n >= 20 for n in attacker.sent.values()), attacker.sent
        # The vehicle never saw a forged frame: its refusal count did not move.
        assert watcher.errors_comm == errors_before, (errors_before, watcher.errors_comm)
        assert wait_until(
            lambda: any("WARNING" in ln and "refused:" in ln for ln in vside.stderr_lines), 5.0
        ), "".join(vside.stderr_lines)[-2000:]
        report = [ln for ln in vside.stderr_lines if "refused:" in ln][-1]
        counts = dict(kv.split("=") for kv in report.split("refused:")[1].split())
        assert int(counts["unsigned"]) >= 20 and int(counts["bad"]) >= 20
        assert int(counts["replay"]) >= 20
        assert KEY.hex() not in "".join(vside.stderr_lines + far.stderr_lines)
        offboard.stop()
    finally:
        if attacker is not None:
            attacker.close()
        if watcher is not None:
            watcher.close()
        if drone is not None:
            drone.destroy()
        for p in reversed(procs):
            p.p.terminate()
            p.stop()


@pytest.mark.timeout(60)
def test_vehicle_side_drops_forged_tx_and_far_side_signs_exactly() -> None:
    """Exact counts; what reached the vehicle socket is read up to a final marker frame."""
    fleet = "sigfleet"
    key = SecretKey(KEY)
    with listen_port0() as (a, endpoint):
        _drop_forged_and_sign(a, open_session(connecting([endpoint])), fleet, key)


def _drop_forged_and_sign(a, b, fleet: str, key: SecretKey) -> None:  # type: ignore[no-untyped-def]
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    v1, gcs = socks
    for s in socks:
        s.bind(("127.0.0.1", 0))
    vside = far = None
    try:
        assert wait_connected(b, 10.0)
        vside = VehicleSideBridge(a, fleet, [(1, v1.getsockname())], signing_key=key)
        tx = f"mavform/{fleet}/mavlink/1/tx"
        signer = FrameSigner(key, link_id=2)
        genuine_msg = _setpoint(13.0, 0.0)
        genuine = signer.sign(_encoder(245, None).encode(genuine_msg), genuine_msg)
        plain_hb = _encoder(245, None).encode(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
        marker = _encoder(245, None).encode(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 4))
        unknown = bytearray(plain_hb)
        unknown[7:10] = (60000).to_bytes(3, "little")
        forged = [
            _encoder(245, None).encode(_setpoint(7.0, -0.3)),  # unsigned
            _encoder(245, OTHER_KEY).encode(_setpoint(7.0, -0.3)),  # wrong key
            genuine,
            genuine,  # replay
            bytes(unknown),  # unknown message: cannot be checked
            plain_hb,  # HEARTBEAT may pass unsigned
        ]
        for frame in forged:
            b.put(tx, frame)
        b.put(f"mavform/{fleet}/mavlink/0/tx", forged[0] + forged[1])  # broadcast, two frames
        b.put(tx, marker)  # also passes: everything before it has been dealt with
        assert recv_until(v1, lambda d: d == marker) == [genuine, plain_hb, marker]
        st = vside.stats
        assert (st.unsigned_rejected, st.bad_signature, st.replayed, st.unverifiable) == (
            2,
            2,
            1,
            1,
        )
        assert "unsigned=2 bad=2 replay=1 unverifiable=1" in st.summary()

        # Far side with the key: unsigned client frames are signed, signed ones pass.
        far = FarSideBridge(b, fleet, ("127.0.0.1", 0), signing_key=key, signing_link_id=4)
        ports = vside.ports

        def pump(n: int = 2) -> None:
            for _ in range(n):
                vside.step(0.01)
                far.step(0.01)

        unsigned_cmd = _encoder(245, None).encode(
            mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        )
        presigned = _encoder(245, KEY).encode(_setpoint(12.0, 0.05))
        gcs.sendto(unsigned_cmd, far.address)
        gcs.sendto(presigned, far.address)
        got = recv_until(v1, lambda d: d == presigned, pump=pump)
        assert len(got) == 2
        resigned = got[0]
        assert resigned[2] & 1 and resigned[-13] == 4
        assert resigned[4:10] == unsigned_cmd[4:10]  # seq, sysid, compid, msgid kept
        assert resigned[10:-15] == unsigned_cmd[10:-2]  # payload byte for byte
        assert far.stats.signed == 1
        assert vside.stats.signature_refused == 6  # both passed the vehicle side's check
        # Vehicle -> client: unchanged, including an unsigned frame.
        out = _encoder(1, None).encode(mavlink2.MAVLink_system_time_message(0, 1234))
        v1.sendto(out, ports[1])
        assert recv_until(gcs, lambda d: d == out, pump=pump) == [out]
    finally:
        for br in (vside, far):
            if br is not None:
                br.close()
        for s in socks:
            s.close()
        b.close()


def test_bridge_refuses_an_open_key_file_naming_it(tmp_path: Path) -> None:
    import subprocess

    path = _key_file(tmp_path)
    os.chmod(path, 0o644)
    result = subprocess.run(
        [*CLI, "bridge", "--fleet", "f", "--udp", "127.0.0.1:0", "--signing-key-file", str(path)],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert result.returncode == 2
    assert str(path) in result.stderr and "chmod 600" in result.stderr
    assert KEY.hex() not in result.stderr + result.stdout
