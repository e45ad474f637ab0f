"""tools/impair_proxy.py over real loopback sockets: loss and delay as configured.

The proxy's losses come from seeded draws that do not depend on time, so the
tests compute, with the same model (mavform.link.impairment), exactly which
packets must arrive and wait for those (bounded), instead of draining for a
fixed window and hoping the machine kept up.
"""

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

from mavform.link.impairment import ImpairmentConfig, LinkImpairment
from mavlayer.clock import wall_s, wall_sleep_s

ROOT = Path(__file__).resolve().parents[2]
PROXY = ROOT / "tools" / "impair_proxy.py"
N_PACKETS = 400
SPACING_S = 0.002
PACKET = struct.Struct("<Id")  # sequence number, wall_s() at sending
DRAIN_DEADLINE_S = 60.0
"""Bounded wait for the last expected packet (costs nothing when they all arrive)."""
PROXY_DURATION_S = 120.0
"""The proxy's own bound (``--duration``), well past the drain deadline: the test stops
it with SIGINT; were it to stop first, the packets still due would be lost."""
WINDOW = 32
"""Most packets in flight at once: far below what a loopback UDP receive buffer holds."""


def _udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.05)
    return s


def _start(target_port: int, *flags: str, stats: Path | None = None) -> subprocess.Popen[str]:
    cmd = [sys.executable, str(PROXY), "--listen", "127.0.0.1:0"]
    cmd += ["--target", f"127.0.0.1:{target_port}", "--duration", str(PROXY_DURATION_S), *flags]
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


def _model(config: ImpairmentConfig, seed: int) -> tuple[list[int], list[int], list[float]]:
    """What the proxy's model does with N packets, by the same seeded draws.

    Returns the sequence numbers kept on the uplink (stream 0), those of them
    also kept on the way back (stream 1: the target echoes them in arrival
    order, and jitter never reorders), and each kept packet's modelled
    one-way delay (delay + jitter * u, seconds) when nothing queues ahead.
    The draws do not depend on time, so this is exactly what the proxy drops.
    """
    up, down = LinkImpairment(config, seed, 0), LinkImpairment(config, seed, 1)
    kept_up: list[int] = []
    delay_s: list[float] = []
    for seq in range(N_PACKETS):
        t_s = 10.0 * seq  # far apart: no queueing, so due - t is the drawn delay
        up.submit(t_s, PACKET.pack(seq, 0.0))
        due = up.next_due_s()
        if due is not None:
            kept_up.append(seq)
            delay_s.append(due - t_s)
            up.release(due)
    kept_both = []
    for k, seq in enumerate(kept_up):
        down.submit(10.0 * k, b"")
        if down.pending:
            kept_both.append(seq)
            down.release(10.0 * k + 1.0)
    return kept_up, kept_both, delay_s


def _exchange(
    client: socket.socket,
    target: socket.socket,
    proxy_port: int,
    expect_up: set[int],
    expect_both: set[int],
) -> tuple[dict[int, float], dict[int, float]]:
    """Send N packets, echo at the target; return one-way and round-trip delays by seq.

    Drains until every packet the model keeps has arrived (bounded by
    DRAIN_DEADLINE_S), not for a fixed window: a loaded machine only takes longer.
    """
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

    def in_flight(seq: int) -> int:
        """Packets before ``seq`` the model keeps that have not come back yet."""
        up = sum(1 for s in expect_up if s < seq and s not in one_way)
        both = sum(1 for s in expect_both if s < seq and s not in round_trip)
        return max(up, both)

    deadline = wall_s() + DRAIN_DEADLINE_S
    for seq in range(N_PACKETS):
        # Flow control: a starved proxy or test must not overflow a socket's receive
        # buffer (a kernel drop is not the model's); bounded by the drain deadline.
        while in_flight(seq) >= WINDOW and wall_s() < deadline:
            pump()
            wall_sleep_s(0.001)
        client.sendto(PACKET.pack(seq, wall_s()), ("127.0.0.1", proxy_port))
        pump()
        wall_sleep_s(SPACING_S)
    while wall_s() < deadline and not (
        expect_up <= set(one_way) and expect_both <= set(round_trip)
    ):
        pump()
        wall_sleep_s(0.005)
    pump()
    return one_way, round_trip


def _median(values: list[float]) -> float:
    s = sorted(values)
    return s[len(s) // 2]


def test_loss_and_delay_match_configuration(
    sockets: tuple[socket.socket, socket.socket], tmp_path: Path
) -> None:
    """Loss exactly as the seeded model draws it; no packet earlier than its drawn delay.

    Delays are checked as lower bounds only: the proxy cannot deliver before
    the delay it drew (a causal bound, which load cannot break), while any
    upper bound would be a claim about the machine's scheduling.
    """
    client, target = sockets
    stats_path = tmp_path / "stats.json"
    config = ImpairmentConfig(loss=0.2, delay_ms=100.0, jitter_ms=20.0)
    flags = ["--loss", "0.2", "--delay-ms", "100", "--jitter-ms", "20", "--seed", "3"]
    kept_up, kept_both, model_delay_s = _model(config, seed=3)
    # the model's own figures (deterministic for seed 3): 20 % loss each way, within 4 sd
    assert abs(1.0 - len(kept_up) / N_PACKETS - 0.2) < 0.08
    assert abs(len(kept_both) / N_PACKETS - 0.64) < 0.1
    proc = _start(target.getsockname()[1], *flags, stats=stats_path)
    try:
        one_way, round_trip = _exchange(client, target, _port(proc), set(kept_up), set(kept_both))
    finally:
        code = _stop(proc)
    assert code == 0
    assert sorted(one_way) == kept_up, "the proxy drops exactly what its seeded model drops"
    assert sorted(round_trip) == kept_both
    # every packet waits at least its own drawn delay (1 ms for clock and float slack)
    early = [s for s, d in zip(kept_up, model_delay_s, strict=True) if one_way[s] < d - 0.001]
    assert not early, early[:5]
    assert min(model_delay_s) >= 0.080 and max(model_delay_s) <= 0.120
    # the jitter is really applied: the drawn delays spread over most of +/- 20 ms
    assert max(model_delay_s) - min(model_delay_s) > 0.030
    # a round trip is two impaired legs: at least the two drawn delays' minimum
    assert min(round_trip.values()) >= 2 * min(model_delay_s) - 0.002
    assert _median(list(one_way.values())) >= _median(model_delay_s) - 0.001
    stats = json.loads(stats_path.read_text())
    assert stats["uplink"]["submitted"] == N_PACKETS
    assert stats["uplink"]["dropped"] == N_PACKETS - len(kept_up)
    assert stats["downlink"]["submitted"] == len(kept_up)
    assert stats["downlink"]["dropped"] == len(kept_up) - len(kept_both)


def test_same_seed_drops_same_packets(sockets: tuple[socket.socket, socket.socket]) -> None:
    client, target = sockets
    kept_up, kept_both, _ = _model(ImpairmentConfig(loss=0.3), seed=11)
    assert 0 < len(kept_up) < N_PACKETS
    kept: list[list[int]] = []
    for _ in range(2):
        proc = _start(target.getsockname()[1], "--loss", "0.3", "--seed", "11")
        try:
            one_way, _ = _exchange(client, target, _port(proc), set(kept_up), set(kept_both))
        finally:
            assert _stop(proc) == 0
        kept.append(sorted(one_way))
    assert kept[0] == kept[1] == kept_up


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
