"""MAVLink 2 signing on a real sim-vehicle: unsigned or wrongly signed input refused, counted."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as m
from vehicle_support import MavClient, start_sim_vehicle

from mavform.mavlink_codec import MavlinkCodec

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))


def _key_file(tmp_path: Path, key: bytes, mode: int) -> Path:
    path = tmp_path / "vehicle.key"
    path.write_text(key.hex() + "\n", encoding="ascii")
    os.chmod(path, mode)
    return path


def _signed_client(target: tuple[str, int], key: bytes) -> MavClient:
    codec = MavlinkCodec(255, 190)
    codec.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=lambda _id: False)
    return MavClient(target, codec=codec)


def test_signing_rejects_unsigned_and_wrong_keys(tmp_path: Path) -> None:
    key_file = _key_file(tmp_path, KEY, 0o600)
    vp = start_sim_vehicle("--sysid", "4", "--signing-key-file", str(key_file))
    good = _signed_client(vp.address, KEY)
    plain = MavClient(vp.address)
    wrong = _signed_client(vp.address, OTHER_KEY)
    try:
        plain.heartbeat()  # heartbeats may pass unsigned (DESIGN.md)
        good.heartbeat()
        hb = good.wait_for("HEARTBEAT", 5.0)
        assert hb.get_signed(), "the vehicle signs what it sends"
        before = good.wait_for("SYS_STATUS", 3.0).errors_comm

        for client in (plain, wrong):
            with pytest.raises(TimeoutError):
                client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout_s=1.0)
            for _ in range(4):
                client.send(
                    client.mav.set_position_target_local_ned_encode(
                        0, 4, 1, m.MAV_FRAME_BODY_NED, 1479, 0, 0, 0, 12, 0, 0, 0, 0, 0, 0, 0
                    )
                )
        ack = good.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == m.MAV_RESULT_ACCEPTED and ack.get_signed()
        # A replay of a genuine signed frame is refused too.
        frame = good.codec.encode(good.mav.command_long_encode(4, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0))
        good.send_raw(frame)
        good.wait_for("COMMAND_ACK", 3.0)
        good.send_raw(frame)
        status = good.wait_for("SYS_STATUS", 3.0, lambda s: s.errors_comm >= before + 11)
        assert status.errors_comm - before == 2 * (1 + 4) + 1
    finally:
        for c in (good, plain, wrong):
            c.close()
        vp.stop()


def test_key_file_readable_by_others_is_refused(tmp_path: Path) -> None:
    key_file = _key_file(tmp_path, KEY, 0o644)
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "sim_vehicle.cli",
            "--sysid",
            "1",
            "--signing-key-file",
            str(key_file),
        ],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert result.returncode == 2
    assert "too open" in result.stderr and KEY.hex() not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
