"""tools/impair_proxy.py over real loopback sockets: loss and delay as configured."""

from __future__ import annotations

import json
import signal
import socket
import struct
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from mavlayer.clock import wall_s, wall_sleep_s

ROOT = Path(__file__).resolve().parents[2]
PROXY = ROOT / "tools" / "impair_proxy.py"
N_PACKETS = 400
SPACING_S = 0.002
PACKET = struct.Struct("<Id")  # sequence number, wall_s() at sending


def _udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.05)
    return s


def _start(target_port: int, *flags: str, stats: Path | None = None) -> subprocess.Popen[str]:
    cmd = [sys.executable, str(PROXY), "--listen", "127.0.0.1:0"]
    cmd += ["--target", f"127.0.0.1:{target_port}", "--duration", "30", *flags]
    if stats is not None:
        cmd += ["--stats-json", str(stats)]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _port(proc: subprocess.Popen[str]) -> int:
    assert proc.stdout is not None
    line = proc.stdout.readline()
    assert "listening on" in line, line + (proc.stderr.read() if proc.stderr else "")
    return int(line.split("->")[0].strip().rsplit(":", 1)[1])


def _stop(proc: subprocess.Popen[str]) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=5)
        raise


@pytest.fixture
def sockets() -> Iterator[tuple[socket.socket, socket.socket]]:
    client, target = _udp(), _udp()
    try:
        yield client, target
    finally:
        client.close()
        target.close()


def _exchange(
    client: socket.socket, target: socket.socket, proxy_port: int
) -> tuple[dict[int, float], dict[int, float]]:
    """Send N packets, echo at the target; return one-way and round-trip delays by seq."""
    one_way: dict[int, float] = {}
    round_trip: dict[int, float] = {}
    client.setblocking(False)
    target.setblocking(False)

    def pump() -> None:
        for _ in range(1000):
            try:
                data, addr = target.recvfrom(2048)
            except BlockingIOError:
                break
            seq, sent = PACKET.unpack(data)
            one_way.setdefault(seq, wall_s() - sent)
            target.sendto(data, addr)
        for _ in range(1000):
            try:
                data = client.recv(2048)
            except BlockingIOError:
                break
            seq, sent = PACKET.unpack(data)
            round_trip.setdefault(seq, wall_s() - sent)

    for seq in range(N_PACKETS):
        client.sendto(PACKET.pack(seq, wall_s()), ("127.0.0.1", proxy_port))
        pump()
        wall_sleep_s(SPACING_S)
    deadline = wall_s() + 0.8
    while wall_s() < deadline:
        pump()
        wall_sleep_s(0.005)
    return one_way, round_trip


def _median(values: list[float]) -> float:
    s = sorted(values)
    return s[len(s) // 2]


def test_loss_and_delay_match_configuration(
    sockets: tuple[socket.socket, socket.socket], tmp_path: Path
) -> None:
    client, target = sockets
    stats_path = tmp_path / "stats.json"
    flags = ["--loss", "0.2", "--delay-ms", "100", "--jitter-ms", "20", "--seed", "3"]
    proc = _start(target.getsockname()[1], *flags, stats=stats_path)
    try:
        one_way, round_trip = _exchange(client, target, _port(proc))
    finally:
        code = _stop(proc)
    assert code == 0
    # loss: binomial sd at N=400, p=0.2 is 0.02; 4 sd
    up_loss = 1.0 - len(one_way) / N_PACKETS
    assert abs(up_loss - 0.2) < 0.08
    both_kept = len(round_trip) / N_PACKETS
    assert abs(both_kept - 0.64) < 0.1
    # delay: never earlier than delay - jitter; typically near the delay
    assert min(one_way.values()) >= 0.080 - 0.002
    assert 0.090 <= _median(list(one_way.values())) <= 0.200
    assert min(round_trip.values()) >= 0.160 - 0.004
    stats = json.loads(stats_path.read_text())
    assert stats["uplink"]["submitted"] == N_PACKETS
    assert stats["uplink"]["dropped"] == N_PACKETS - len(one_way)


def test_same_seed_drops_same_packets(sockets: tuple[socket.socket, socket.socket]) -> None:
    client, target = sockets
    kept: list[set[int]] = []
    for _ in range(2):
        proc = _start(target.getsockname()[1], "--loss", "0.3", "--seed", "11")
        try:
            one_way, _ = _exchange(client, target, _port(proc))
        finally:
            assert _stop(proc) == 0
        kept.append(set(one_way))
    assert kept[0] == kept[1]
    assert 0 < len(kept[0]) < N_PACKETS


def test_bad_flag_is_one_clear_line() -> None:
    cmd = [sys.executable, str(PROXY), "--listen", "127.0.0.1:0", "--target", "127.0.0.1:9"]
    proc = subprocess.run(
        [*cmd, "--loss", "1.5", "--duration", "1"],
        capture_output=True,
        text=True,
        timeout=20,
    )
    assert proc.returncode == 2
    assert "loss" in proc.stderr and "Traceback" not in proc.stderr
