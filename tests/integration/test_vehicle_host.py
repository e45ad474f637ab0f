"""One ``sim-vehicle`` process hosting three vehicles in lockstep (``--vehicle``, issue 3).

A pymavlink-codec client is the clock master of all three, each on its own
socket. Per tick it sends every vehicle a setpoint that changes every tick
plus SYSTEM_TIME(0, T), in an order shuffled per run and with a short pause
after the first vehicle's datagram, so the host sees a tick only partly
arrived. The host must still apply all three setpoints before it steps: two
runs with different orders give byte-identical telemetry per vehicle (a host
that stepped on the first request would fly the others' setpoints a tick
late). Each vehicle answers on its own port as its own sysid and flies its
own setpoints.
"""

from __future__ import annotations

import math
import os
import random
import select
import subprocess
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import pytest
from pymavlink.dialects.v20 import common as m

from mavlayer.clock import wall_s, wall_sleep_s
from mavlayer.codec import MavlinkCodec
from mavlayer.udp import Address, UdpEndpoint

SYSIDS = (1, 2, 3)
STARTS = ("1:0,0,0", "2:-100,-100,0", "3:-100,100,0")
START_TIMEOUT_S = 15.0
STEP_TIMEOUT_S = 5.0
TICK_MS = 50
TICKS = 160
CUSTOM = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


@dataclass
class HostProcess:
    """A running multi-vehicle ``sim-vehicle`` and its endpoints, in --vehicle order."""

    proc: subprocess.Popen[bytes]
    addresses: list[Address]

    def stop(self) -> int:
        """SIGTERM, bounded wait, SIGKILL if needed; returns the exit code."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5.0)
        for pipe in (self.proc.stdout, self.proc.stderr):
            if pipe is not None:
                pipe.close()
        return int(self.proc.returncode)


def start_host(*args: str, count: int) -> HostProcess:
    """Start ``sim-vehicle`` with ``args`` and read its ``count`` port lines (bounded)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_vehicle.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    assert proc.stdout is not None
    fd = proc.stdout.fileno()
    buffer = b""
    deadline = wall_s() + START_TIMEOUT_S
    while buffer.count(b"\n") < count and wall_s() < deadline:
        ready, _, _ = select.select([fd], [], [], max(0.0, deadline - wall_s()))
        if ready:
            chunk = os.read(fd, 4096)
            if not chunk:
                break
            buffer += chunk
    lines = buffer.decode().splitlines()[:count]
    host = HostProcess(proc, [])
    for line, sysid in zip(lines, SYSIDS, strict=False):
        prefix = f"sim-vehicle {sysid} listening on "
        if not line.startswith(prefix):
            break
        addr_host, port = line[len(prefix) :].rsplit(":", 1)
        host.addresses.append((addr_host, int(port)))
    if len(host.addresses) != count:
        host.stop()
        raise AssertionError(f"host did not report {count} ports: {lines!r}")
    return host


class Gcs:
    """One ground socket per vehicle; records every datagram it receives, in order."""

    def __init__(self, addresses: Sequence[Address]) -> None:
        self.addresses = list(addresses)
        self.sockets = [UdpEndpoint("127.0.0.1", 0) for _ in addresses]
        self.codecs = [MavlinkCodec(255, 190) for _ in addresses]
        self.rx_codecs = [MavlinkCodec(255, 190) for _ in addresses]
        self.received: list[list[bytes]] = [[] for _ in addresses]
        self.messages: list[list[m.MAVLink_message]] = [[] for _ in addresses]

    def close(self) -> None:
        for sock in self.sockets:
            sock.close()

    def send(self, i: int, *msgs: m.MAVLink_message) -> None:
        data = b"".join(self.codecs[i].encode(msg) for msg in msgs)
        self.sockets[i].send_to(data, self.addresses[i])

    def wait_done(self, i: int, t_ms: int) -> None:
        """Read vehicle i's socket until its "done at t_ms" (bounded)."""
        deadline = wall_s() + STEP_TIMEOUT_S
        while wall_s() < deadline:
            for data, _addr in self.sockets[i].receive(timeout_s=max(0.0, deadline - wall_s())):
                self.received[i].append(data)
                msgs = self.rx_codecs[i].decode(data)
                self.messages[i] += msgs
                for msg in msgs:
                    is_done = msg.get_type() == "SYSTEM_TIME" and msg.time_unix_usec == 0
                    if is_done and msg.time_boot_ms >= t_ms:
                        return
        raise AssertionError(f"vehicle {SYSIDS[i]}: no done at {t_ms} ms")


def _setpoint(gcs: Gcs, i: int, tick: int) -> m.MAVLink_message:
    """Vehicle i's setpoint at ``tick``: its own speed and turn rate, changing every tick."""
    speed = (9.0, 11.0, 13.0)[i] + 0.5 * math.sin(0.3 * tick + i)
    turn = (0.0, 0.05, -0.05)[i] + 0.01 * math.cos(0.2 * tick)
    return gcs.codecs[i].mav.set_position_target_local_ned_encode(
        0, SYSIDS[i], 1, m.MAV_FRAME_BODY_NED, 1479, 0, 0, 0, speed, 0, 0, 0, 0, 0, 0, turn
    )


def _tick(gcs: Gcs, t_ms: int, extra: dict[int, list[m.MAVLink_message]], rng: random.Random):
    order = list(range(len(SYSIDS)))
    rng.shuffle(order)
    for k, i in enumerate(order):
        tick = t_ms // TICK_MS
        msgs = [*extra.get(i, []), _setpoint(gcs, i, tick)]
        gcs.send(i, *msgs, gcs.codecs[i].mav.system_time_encode(0, t_ms))
        if k == 0 and tick % 3 == 0:
            wall_sleep_s(0.002)  # the host wakes up with only this vehicle's request
    for i in range(len(SYSIDS)):
        gcs.wait_done(i, t_ms)


def fly(seed: int) -> Gcs:
    """Start a 3-vehicle host, arm, OFFBOARD, fly TICKS ticks; returns the recorded GCS."""
    host = start_host(*[f"--vehicle={v}" for v in STARTS], "--lockstep", count=len(SYSIDS))
    gcs = Gcs(host.addresses)
    rng = random.Random(seed)
    try:
        for i in range(len(SYSIDS)):
            gcs.send(i, gcs.codecs[i].mav.heartbeat_encode(6, 8, 0, 0, 4))
        for tick in range(TICKS + 1):
            t_ms = tick * TICK_MS
            extra: dict[int, list[m.MAVLink_message]] = {}
            for i in range(len(SYSIDS)):
                if tick == 2:
                    extra[i] = [
                        gcs.codecs[i].mav.command_long_encode(
                            SYSIDS[i], 1, m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
                        )
                    ]
                elif tick == 4:
                    extra[i] = [
                        gcs.codecs[i].mav.command_long_encode(
                            SYSIDS[i], 1, m.MAV_CMD_DO_SET_MODE, 0, CUSTOM, 6, 0, 0, 0, 0, 0
                        )
                    ]
                elif tick % 20 == 0:
                    extra[i] = [gcs.codecs[i].mav.heartbeat_encode(6, 8, 0, 0, 4)]
            _tick(gcs, t_ms, extra, rng)
        return gcs
    finally:
        gcs.close()
        assert host.stop() == 0


@pytest.fixture(scope="module")
def two_runs() -> Iterator[tuple[Gcs, Gcs]]:
    yield fly(seed=1), fly(seed=2)


def test_each_vehicle_answers_on_its_own_port_as_its_own_sysid(two_runs: tuple[Gcs, Gcs]) -> None:
    gcs, _ = two_runs
    for i, sysid in enumerate(SYSIDS):
        msgs = gcs.messages[i]
        assert len(msgs) > TICKS  # at least a "done" per tick
        assert {msg.get_srcSystem() for msg in msgs} == {sysid}
        dones = [x.time_boot_ms for x in msgs if x.get_type() == "SYSTEM_TIME"]
        assert dones == [t * TICK_MS for t in range(TICKS + 1)]
        acks = [x for x in msgs if x.get_type() == "COMMAND_ACK"]
        assert [a.result for a in acks] == [m.MAV_RESULT_ACCEPTED] * 2


def test_each_vehicle_flies_its_own_setpoints(two_runs: tuple[Gcs, Gcs]) -> None:
    gcs, _ = two_runs
    for i in range(len(SYSIDS)):
        hb = [x for x in gcs.messages[i] if x.get_type() == "HEARTBEAT"]
        assert (hb[-1].custom_mode >> 16) & 0xFF == 6, "OFFBOARD at the end"
        gpi = [x for x in gcs.messages[i] if x.get_type() == "GLOBAL_POSITION_INT"]
        late = [x for x in gpi if x.time_boot_ms >= 5000]
        speeds = [math.hypot(x.vx, x.vy) / 100.0 for x in late]
        mean_speed = sum(speeds) / len(speeds)
        # measured: within 0.01 m/s of the command (cm/s on the wire)
        assert mean_speed == pytest.approx((9.0, 11.0, 13.0)[i], abs=0.03)
        hdg = [x.hdg / 100.0 for x in gpi if x.time_boot_ms in (3000, 8000)]
        turned = (hdg[1] - hdg[0] + 180.0) % 360.0 - 180.0
        expected = math.degrees((0.0, 0.05, -0.05)[i]) * 5.0  # 5 s at the commanded rate
        assert turned == pytest.approx(expected, abs=0.5)  # measured: within 0.16 deg


def test_two_runs_in_different_arrival_orders_are_byte_identical(
    two_runs: tuple[Gcs, Gcs],
) -> None:
    # The byte stream each vehicle sends (every frame, in order) is identical.
    # Where datagrams are cut is not: a command's ACK leaves at once when the
    # host woke up with only that vehicle's request (it then waits for the
    # others), and rides with the step's telemetry otherwise; the manager
    # reads whole datagrams before it computes, so that never reaches its logs.
    a, b = two_runs
    for i in range(len(SYSIDS)):
        stream_a, stream_b = b"".join(a.received[i]), b"".join(b.received[i])
        assert len(stream_a) > 10_000
        assert stream_a == stream_b, f"vehicle {SYSIDS[i]} differs"


def test_a_silent_vehicle_is_stepped_without_after_the_wait() -> None:
    host = start_host(
        "--vehicle=1:0,0,0", "--vehicle=2:0,200,0", "--lockstep", "--lockstep-wait=0.2", count=2
    )
    gcs = Gcs(host.addresses)
    try:
        for t_ms in range(0, 501, 50):  # only vehicle 1's GCS talks
            gcs.send(0, gcs.codecs[0].mav.system_time_encode(0, t_ms))
            gcs.wait_done(0, t_ms)
        gpi = [x for x in gcs.messages[0] if x.get_type() == "GLOBAL_POSITION_INT"]
        assert max(x.time_boot_ms for x in gpi) == 500
        # vehicle 2 comes back: it is answered at the host's time and waited for again
        gcs.send(1, gcs.codecs[1].mav.system_time_encode(0, 500))
        gcs.wait_done(1, 500)
        for t_ms in (550, 600):
            for i in (1, 0):
                gcs.send(i, gcs.codecs[i].mav.system_time_encode(0, t_ms))
            gcs.wait_done(0, t_ms)
            gcs.wait_done(1, t_ms)
    finally:
        gcs.close()
        assert host.stop() == 0
