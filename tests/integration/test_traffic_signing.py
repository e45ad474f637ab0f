"""Integration: the traffic source with a signing key, over loopback UDP in lockstep.

Everything it sends is signed (incompat_flags bit 0) and verifies with the
key, not with another; unsigned and wrongly signed step requests are refused
(no "done", the clock does not move); signing timestamps come from
simulation time, so two runs give byte-identical output.
"""

from __future__ import annotations

import os
import select
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mavlayer.clock import wall_s
from mavlayer.codec import MavlinkCodec, split_frames

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
STEP_DEADLINE_S = 20.0
"""Bounded wait for a "done" (costs nothing when it comes)."""


def _key_file(tmp_path: Path) -> Path:
    path = tmp_path / "fleet.key"
    path.write_text(KEY.hex() + "\n", encoding="ascii")
    os.chmod(path, 0o600)
    return path


class Traffic:
    """A traffic source process and a client socket talking to it."""

    def __init__(self, key_file: Path) -> None:
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "sim_vehicle.traffic",
                "--lockstep",
                "--idle-timeout-s",
                "20",
                "--obstacle",
                "2070,368,-20,-5",
                "--signing-key-file",
                str(key_file),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert self.proc.stdout is not None
        ready, _, _ = select.select([self.proc.stdout], [], [], 20.0)
        assert ready, "traffic source did not start"
        line = self.proc.stdout.readline()
        assert line.startswith("traffic listening on 127.0.0.1:"), line
        self.addr = ("127.0.0.1", int(line.rsplit(":", 1)[1]))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))

    def request(self, frame: bytes, t_ms: int, wait_s: float) -> tuple[list[bytes], bool]:
        """Send one step request; the frames received until "done at t_ms" (or ``wait_s``)."""
        self.sock.sendto(frame, self.addr)
        frames: list[bytes] = []
        deadline = wall_s() + wait_s
        while wall_s() < deadline:
            ready, _, _ = select.select([self.sock], [], [], max(0.0, deadline - wall_s()))
            if not ready:
                break
            data = self.sock.recv(65535)
            cut = split_frames(data)
            assert cut is not None, "the traffic source sent a malformed datagram"
            for f in cut:
                frames.append(bytes(f))
                plain = mavlink2.MAVLink(None).decode(bytearray(f))
                if plain.get_type() == "SYSTEM_TIME" and plain.time_boot_ms == t_ms:
                    return frames, True
        return frames, False

    def close(self) -> str:
        self.sock.close()
        self.proc.terminate()
        try:
            _, err = self.proc.communicate(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate(timeout=5)
        return err


@pytest.fixture
def traffic(tmp_path: Path) -> Iterator[Traffic]:
    t = Traffic(_key_file(tmp_path))
    try:
        yield t
    finally:
        t.close()


def _manager(key: bytes) -> MavlinkCodec:
    t = {"s": 0.0}
    codec = MavlinkCodec(255, 190, timestamp_fn=lambda: round(t["s"] * 100_000))
    codec.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=lambda _m: False)
    return codec


def _step(codec: MavlinkCodec, t_ms: int) -> bytes:
    return codec.encode(codec.mav.system_time_encode(0, t_ms))


def _count(frames: list[bytes], msg_type: str) -> int:
    return sum(mavlink2.MAVLink(None).decode(bytearray(f)).get_type() == msg_type for f in frames)


def _drive(traffic: Traffic, steps: int, manager: MavlinkCodec | None = None) -> list[bytes]:
    manager = manager or _manager(KEY)
    out: list[bytes] = []
    for k in range(1, steps + 1):
        frames, done = traffic.request(_step(manager, 200 * k), 200 * k, STEP_DEADLINE_S)
        assert done, f"no done at {200 * k} ms"
        out += frames
    return out


def test_everything_sent_is_signed_and_verifies_only_with_the_key(traffic: Traffic) -> None:
    frames = _drive(traffic, 5)
    kinds = [mavlink2.MAVLink(None).decode(bytearray(f)).get_type() for f in frames]
    assert {"ADSB_VEHICLE", "HEARTBEAT", "SYSTEM_TIME"} <= set(kinds)
    assert all(f[2] & 1 for f in frames), "an unsigned frame left the traffic source"
    good, wrong = _manager(KEY), _manager(OTHER_KEY)
    for f in frames:
        assert len(good.decode(f)) == 1
        assert wrong.decode(f) == []
    assert good.stats.signature_rejected == 0
    assert wrong.stats.bad_signature == len(frames)
    stamps = [int.from_bytes(f[-12:-6], "little") for f in frames]
    assert stamps == sorted(set(stamps)), "signing timestamps must strictly increase"
    assert stamps[-1] < 100_000 * 2, "lockstep stamps follow simulation time (1 s), not the wall"


def test_unsigned_and_wrongly_signed_step_requests_are_refused(traffic: Traffic) -> None:
    manager = _manager(KEY)
    first = _drive(traffic, 1, manager)  # t = 200 ms
    tracks = _count(first, "ADSB_VEHICLE") // 2  # reports at 0 and 200 ms (5 Hz)
    assert tracks >= 1
    # Two forged requests 10 s ahead, then the genuine next step. The source answers in
    # order on one socket, so whatever the forged ones caused comes before the genuine
    # "done": no "done at 10 s", and only the 400 ms report of each track.
    plain = MavlinkCodec(255, 190)
    for codec in (plain, _manager(OTHER_KEY)):
        traffic.sock.sendto(_step(codec, 10_000), traffic.addr)
    frames, done = traffic.request(_step(manager, 400), 400, STEP_DEADLINE_S)
    assert done
    decoded = [mavlink2.MAVLink(None).decode(bytearray(f)) for f in frames]
    assert [m.time_boot_ms for m in decoded if m.get_type() == "SYSTEM_TIME"] == [400]
    assert _count(frames, "ADSB_VEHICLE") == tracks, "a refused step request moved the clock"
    err = traffic.close()
    # The first refusal is logged at once (later ones at most every 5 s).
    assert "signing refused: unsigned 1 bad 0 replay 0 (step requests 1)" in err, err
    assert KEY.hex() not in err


def test_signed_lockstep_output_is_identical_on_rerun(tmp_path: Path) -> None:
    runs, key_file = [], _key_file(tmp_path)
    for _ in range(2):
        t = Traffic(key_file)
        try:
            runs.append(_drive(t, 5))
        finally:
            t.close()
    assert runs[0] == runs[1]


def test_bad_key_file_is_a_usage_error(tmp_path: Path) -> None:
    path = _key_file(tmp_path)
    os.chmod(path, 0o644)
    result = subprocess.run(
        [sys.executable, "-m", "sim_vehicle.traffic", "--signing-key-file", str(path)],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert result.returncode == 2
    assert str(path) in result.stderr and "chmod 600" in result.stderr
