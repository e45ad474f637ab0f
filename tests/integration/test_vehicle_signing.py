"""MAVLink 2 signing on a real sim-vehicle: unsigned or wrongly signed input refused, counted."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from pymavlink.dialects.v20 import common as m
from vehicle_support import MavClient, start_sim_vehicle

from mavlayer.codec import MavlinkCodec
from mavlayer.modes import FlightMode

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
TIMEOUT_S = 10.0
"""Bounded wait for a message (costs nothing when it comes)."""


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
        plain.heartbeat()  # heartbeats may pass unsigned (the signing rule)
        good.heartbeat()
        hb = good.wait_for("HEARTBEAT", TIMEOUT_S)
        assert hb.get_signed(), "the vehicle signs what it sends"
        before = good.wait_for("SYS_STATUS", TIMEOUT_S).errors_comm

        arm = m.MAV_CMD_COMPONENT_ARM_DISARM
        for client in (plain, wrong):
            client.send(client.mav.command_long_encode(4, 1, arm, 0, 1, 0, 0, 0, 0, 0, 0))
            for _ in range(4):
                client.send(
                    client.mav.set_position_target_local_ned_encode(
                        0, 4, 1, m.MAV_FRAME_BODY_NED, 1479, 0, 0, 0, 12, 0, 0, 0, 0, 0, 0, 0
                    )
                )
        ack = good.command(arm, 1)
        assert ack.result == m.MAV_RESULT_ACCEPTED and ack.get_signed()
        # The vehicle handles datagrams in arrival order and a reply lands in its
        # socket at once: an ACK to the forged commands would be there by now.
        for client in (plain, wrong):
            assert not [x for x in client.poll(0.0) if x.get_type() == "COMMAND_ACK"]
        # A replay of a genuine signed frame is refused too.
        frame = good.codec.encode(good.mav.command_long_encode(4, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0))
        good.send_raw(frame)
        good.wait_for("COMMAND_ACK", TIMEOUT_S)
        good.send_raw(frame)
        status = good.wait_for("SYS_STATUS", TIMEOUT_S, lambda s: s.errors_comm >= before + 11)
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


def _position_target(client: MavClient, speed_mps: float, turn_rps: float) -> m.MAVLink_message:
    return client.mav.set_position_target_local_ned_encode(
        0, 4, 1, m.MAV_FRAME_BODY_NED, 1479, 0, 0, 0, speed_mps, 0, 0, 0, 0, 0, 0, turn_rps
    )


def _refusal_counts(text: str) -> tuple[int, int, int]:
    """(unsigned, bad signature, replayed) from "Sig refused: unsigned U bad B replay R"."""
    words = text.split()
    return (
        int(words[words.index("unsigned") + 1]),
        int(words[words.index("bad") + 1]),
        int(words[words.index("replay") + 1]),
    )


def test_signed_setpoints_flown_while_forged_ones_are_refused_by_kind(tmp_path: Path) -> None:
    """Lockstep over UDP: per tick a signed setpoint (13 m/s, straight), then an unsigned,
    a wrongly signed and a replayed one (7 m/s, turning). Only the signed one is flown;
    each kind is counted apart and reported at most once per 5 s of simulated time."""
    key_file = _key_file(tmp_path, KEY, 0o600)
    vp = start_sim_vehicle("--sysid", "4", "--lockstep", "--signing-key-file", str(key_file))
    good = _signed_client(vp.address, KEY)
    plain = MavClient(vp.address)
    wrong = _signed_client(vp.address, OTHER_KEY)
    try:
        good.heartbeat()
        good.lockstep_to(0)
        good.send(_position_target(good, 7.0, 0.1))
        old_frame = good.codec.encode(_position_target(good, 7.0, 0.1))  # genuine, then replayed
        good.send_raw(old_frame)
        good.lockstep_to(100)
        assert good.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == m.MAV_RESULT_ACCEPTED
        custom = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        ack = good.command(m.MAV_CMD_DO_SET_MODE, custom, 6, 0)  # OFFBOARD
        assert ack.result == m.MAV_RESULT_ACCEPTED
        ticks, texts, hud, beats = 0, [], [], []
        for t_ms in range(200, 20_001, 100):
            good.send(_position_target(good, 13.0, 0.0))
            if t_ms <= 15_000:  # the attack, then 5 s of quiet for the last report
                plain.send(_position_target(plain, 7.0, 0.1))
                wrong.send(_position_target(wrong, 7.0, 0.1))
                good.send_raw(old_frame)
                ticks += 1
            msgs = good.lockstep_to(t_ms)
            texts += [x.text for x in msgs if x.get_type() == "STATUSTEXT" and "Sig" in x.text]
            hud += [x for x in msgs if x.get_type() == "VFR_HUD"]
            beats += [x for x in msgs if x.get_type() == "HEARTBEAT"]
        assert 0 < len(texts) <= 20_000 // 5000 + 1, "rate-limited to one per 5 s"
        counts = [_refusal_counts(t) for t in texts]
        assert counts == sorted(counts)
        assert counts[-1] == (ticks, ticks, ticks)
        assert abs(hud[-1].airspeed - 13.0) < 0.3, "the signed setpoint is the one flown"
        assert FlightMode.from_custom_mode(beats[-1].custom_mode) is FlightMode.OFFBOARD
    finally:
        for c in (good, plain, wrong):
            c.close()
        vp.stop()
