"""The host channel: one datagram per host and tick, the same bytes per vehicle.

- A ``sim-vehicle --lockstep --channel`` host of three UAVs, stepped over its
  channel, answers each vehicle with exactly the datagrams an identical host
  without the channel sends on that vehicle's own socket; a malformed
  channel datagram is dropped without harm; a GCS on one vehicle's own
  socket meanwhile sees that vehicle, and the manager's blocks do not grow
  by the GCS's copy.
- The manager's end (:class:`mavform.link.host_channel.HostChannel`) counts
  and drops malformed datagrams and blocks for vehicles it does not carry;
  the step barrier takes blocks already read before it waits, and reports a
  silent host's vehicles once each.
- ``mavform run`` in lockstep steps its host over the channel (one datagram a
  tick each way, in metrics.json) while a client talking to a UAV's own
  endpoint from processes.json sees that UAV.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import select
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mavform.link.connection import VehicleConnection
from mavform.link.host_channel import HostChannel
from mavform.link.session import SessionConfig, VehicleSession
from mavform.running.lockstep import StepBarrier
from mavform.running.options import RunOptions
from mavform.running.runner import run_scenario
from mavform.scenario.loader import load_scenario
from mavform.testing.client import MavClient
from mavform.testing.tlog import is_lockstep_frame, radio_records, tlog_records
from mavlayer.channel import pack_blocks, unpack_blocks
from mavlayer.clock import SYSTEM_CLOCK, wall_s
from mavlayer.codec import MavlinkCodec
from mavlayer.geodesy import Home
from mavlayer.host_step import HOST_SYSID, HostStepCodec
from mavlayer.udp import Address, UdpEndpoint

SYSIDS = (1, 2, 3)
START_S = 20.0
STEP_S = 5.0
TICK_MS = 50
STATE_MESSAGES = ("ATTITUDE", "GLOBAL_POSITION_INT")


class Host:
    """One sim-vehicle process hosting SYSIDS, its vehicle ports and its channel port."""

    def __init__(self, channel: bool, traffic: tuple[str, ...] = ()) -> None:
        argv = [sys.executable, "-m", "sim_vehicle.cli", "--listen", "127.0.0.1:0", "--lockstep"]
        argv += ["--vehicle=1:0,0,0", "--vehicle=2:-100,-100,0", "--vehicle=3:-100,100,0"]
        if channel:
            argv.append("--channel")
        argv += [f"--traffic={track}" for track in traffic]
        self.proc = subprocess.Popen(
            argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL
        )
        lines = self._lines(len(SYSIDS) + int(bool(traffic)) + int(channel))
        ports = [_address(line) for line in lines]
        self.ports = ports[: len(SYSIDS)]
        self.channel: Address | None = ports[-1] if channel else None
        self.traffic: Address | None = ports[len(SYSIDS)] if traffic else None
        if channel:
            assert lines[-1].startswith("sim-vehicle channel listening on "), lines
        if traffic:
            assert lines[len(SYSIDS)].startswith("traffic listening on "), lines

    def _lines(self, count: int) -> list[str]:
        assert self.proc.stdout is not None
        fd = self.proc.stdout.fileno()
        buffer = b""
        deadline = wall_s() + START_S
        while buffer.count(b"\n") < count and wall_s() < deadline:
            readable, _, _ = select.select([fd], [], [], 0.2)
            if readable:
                chunk = os.read(fd, 4096)
                if not chunk:
                    break
                buffer += chunk
        lines = buffer.decode().splitlines()
        assert len(lines) >= count, f"port lines: {lines!r}"
        return lines[:count]

    def stop(self) -> int:
        self.proc.terminate()
        try:
            code = self.proc.wait(timeout=STEP_S)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            code = self.proc.wait(timeout=STEP_S)
        for stream in (self.proc.stdout, self.proc.stderr):
            if stream is not None:
                stream.close()
        return code


def _address(line: str) -> Address:
    host, port = line.rsplit(" ", 1)[1].rsplit(":", 1)
    return host, int(port)


@pytest.fixture
def hosts() -> Iterator[tuple[Host, Host]]:
    plain, channel = Host(channel=False), Host(channel=True)
    try:
        yield plain, channel
    finally:
        plain_code, channel_code = plain.stop(), channel.stop()
        assert (plain_code, channel_code) == (0, 0)


def _tick_datagrams(
    codecs: dict[int, MavlinkCodec], t_ms: int, *, step: bool = True
) -> dict[int, bytes]:
    """What the manager sends each vehicle at a tick: a HEARTBEAT once a second, the step
    (``step`` False: not, the host's own block carries it)."""
    out: dict[int, bytes] = {}
    for sysid, codec in codecs.items():
        frames = b""
        if t_ms % 1000 == TICK_MS:
            frames += codec.encode(codec.mav.heartbeat_encode(6, 8, 0, 0, 4))
        if step:
            frames += codec.encode(codec.mav.system_time_encode(0, t_ms))
        out[sysid] = frames
    return out


def _is_done(decoder: MavlinkCodec, datagram: bytes, t_ms: int) -> bool:
    return any(
        m.get_type() == "SYSTEM_TIME" and m.time_unix_usec == 0 and m.time_boot_ms >= t_ms
        for m in decoder.decode(datagram)
    )


def _step_plain(host: Host, socks: list[UdpEndpoint], sent: dict[int, bytes], t_ms: int) -> dict:
    decoder = MavlinkCodec(255, 190)
    got: dict[int, list[bytes]] = {s: [] for s in SYSIDS}
    for datagram, sock, port in zip(sent.values(), socks, host.ports, strict=True):
        sock.send_to(datagram, port)
    pending = set(SYSIDS)
    deadline = wall_s() + STEP_S
    while pending and wall_s() < deadline:
        for sysid, sock in zip(SYSIDS, socks, strict=True):
            for data, _addr in sock.receive(0.01):
                got[sysid].append(data)
                if _is_done(decoder, data, t_ms):
                    pending.discard(sysid)
    assert not pending, f"no done at {t_ms} from {pending}"
    return got


def _step_channel(sock: UdpEndpoint, to: Address, sent: dict[int, bytes], t_ms: int) -> dict:
    decoder = MavlinkCodec(255, 190)
    got: dict[int, list[bytes]] = {s: [] for s in SYSIDS}
    for datagram in pack_blocks(sent.items()):
        sock.send_to(datagram, to)
    pending = set(SYSIDS)
    deadline = wall_s() + STEP_S
    while pending and wall_s() < deadline:
        for data, _addr in sock.receive(0.05):
            blocks = unpack_blocks(data)
            assert blocks is not None
            for sysid, block in blocks:
                got[sysid].append(block)
                if _is_done(decoder, block, t_ms):
                    pending.discard(sysid)
    assert not pending, f"no done at {t_ms} from {pending}"
    return got


def test_a_host_behind_its_channel_answers_with_each_vehicles_own_bytes(
    hosts: tuple[Host, Host],
) -> None:
    plain, channel = hosts
    assert channel.channel is not None
    plain_socks = [UdpEndpoint("127.0.0.1", 0) for _ in SYSIDS]
    chan = UdpEndpoint("127.0.0.1", 0)
    gcs = UdpEndpoint("127.0.0.1", 0)
    try:
        plain_codecs = {s: MavlinkCodec(255, 190) for s in SYSIDS}
        chan_codecs = {s: MavlinkCodec(255, 190) for s in SYSIDS}
        chan.send_to(b"\x01\x05\x00ab", channel.channel)  # malformed: dropped, counted
        for t_ms in range(TICK_MS, 1000 + TICK_MS, TICK_MS):
            a = _step_plain(plain, plain_socks, _tick_datagrams(plain_codecs, t_ms), t_ms)
            b = _step_channel(chan, channel.channel, _tick_datagrams(chan_codecs, t_ms), t_ms)
            assert a == b, f"different bytes at {t_ms} ms"
            assert all(len(frames) == 1 for frames in b.values())  # one datagram each
        # A GCS on vehicle 2's own socket: it sees vehicle 2; the channel's blocks of
        # vehicle 2 stay as many (and as long) as vehicle 3's (no copy for the GCS).
        gcs.send_to(MavlinkCodec(254, 190).encode(_gcs_heartbeat()), channel.ports[1])
        seen: set[str] = set()
        sizes: dict[int, int] = dict.fromkeys(SYSIDS, 0)
        for t_ms in range(1000 + TICK_MS, 2000 + TICK_MS, TICK_MS):
            b = _step_channel(chan, channel.channel, _tick_datagrams(chan_codecs, t_ms), t_ms)
            for sysid, blocks in b.items():
                sizes[sysid] += sum(len(block) for block in blocks)
            decoder = MavlinkCodec(254, 190)
            for data, _addr in gcs.receive(0.0):
                seen.update(m.get_type() for m in decoder.decode(data) if m.get_srcSystem() == 2)
        for data, _addr in gcs.receive(0.2):
            seen.update(m.get_type() for m in decoder.decode(data) if m.get_srcSystem() == 2)
        assert "HEARTBEAT" in seen, seen
        assert sizes[2] == sizes[3] > 0, sizes
    finally:
        for sock in [*plain_socks, chan, gcs]:
            sock.close()


def _telemetry(datagrams: list[bytes]) -> list[tuple[str, dict[str, Any]]]:
    """Every message but the lockstep SYSTEM_TIME, by type and fields (no sequence numbers)."""
    decoder = MavlinkCodec(255, 190)
    out = []
    for datagram in datagrams:
        for m in decoder.decode(datagram):
            if m.get_type() == "SYSTEM_TIME" and m.time_unix_usec == 0:
                continue
            fields = {k: v for k, v in m.to_dict().items() if k != "mavpackettype"}
            out.append((m.get_type(), fields))
    return out


def test_a_host_behind_its_channel_steps_every_vehicle_on_one_block_of_its_own(
    hosts: tuple[Host, Host],
) -> None:
    """One SYSTEM_TIME(0, T) in the channel's own block (sysid 0) steps all three vehicles.

    The host answers with one "done at T" block after every vehicle's blocks
    of the step, and no vehicle block carries a SYSTEM_TIME; each vehicle's
    telemetry is, message for message, what an identical host stepped by
    each vehicle's own request on its own socket sends.
    """
    plain, channel = hosts
    assert channel.channel is not None
    plain_socks = [UdpEndpoint("127.0.0.1", 0) for _ in SYSIDS]
    chan = UdpEndpoint("127.0.0.1", 0)
    step, reply = HostStepCodec(255, 190), HostStepCodec(255, 190)
    try:
        plain_codecs = {s: MavlinkCodec(255, 190) for s in SYSIDS}
        chan_codecs = {s: MavlinkCodec(255, 190) for s in SYSIDS}
        seen: dict[int, list[dict[str, Any]]] = {s: [] for s in SYSIDS}
        for t_ms in range(TICK_MS, 1000 + TICK_MS, TICK_MS):
            a = _step_plain(plain, plain_socks, _tick_datagrams(plain_codecs, t_ms), t_ms)
            radio = {
                sysid: frames
                for sysid, frames in _tick_datagrams(chan_codecs, t_ms, step=False).items()
                if frames
            }
            blocks = [*radio.items(), (HOST_SYSID, step.encode(t_ms))]
            chan.send_to(pack_blocks(blocks)[0], channel.channel)
            got: dict[int, list[bytes]] = {s: [] for s in SYSIDS}
            done = None
            deadline = wall_s() + STEP_S
            while done is None and wall_s() < deadline:
                for data, _addr in chan.receive(0.05):
                    unpacked = unpack_blocks(data)
                    assert unpacked is not None
                    for k, (sysid, block) in enumerate(unpacked):
                        if sysid == HOST_SYSID:
                            assert k == len(unpacked) - 1, "the host's block comes last"
                            done = reply.decode(block)
                        else:
                            got[sysid].append(block)
            assert done == t_ms, f"no host done at {t_ms}"
            for sysid in SYSIDS:
                assert not _is_done(MavlinkCodec(255, 190), b"".join(got[sysid]), 0)
                assert _telemetry(got[sysid]) == _telemetry(a[sysid]), (sysid, t_ms)
            for sysid in SYSIDS:
                states = [m[1] for m in _telemetry(got[sysid]) if m[0] in STATE_MESSAGES]
                # What the answer carries is the state of the step just taken.
                assert all(t_ms - TICK_MS < m["time_boot_ms"] <= t_ms for m in states), states
                seen[sysid] += states
        assert all(len(seen[sysid]) >= 10 for sysid in SYSIDS), seen
    finally:
        for sock in [*plain_socks, chan]:
            sock.close()


def test_a_host_behind_its_channel_steps_two_queued_requests_one_at_a_time() -> None:
    """Pipelined lockstep sends the next request before the last "done": both wait in the
    channel's socket. The host must answer each tick as if they had come one by one
    (a host draining both before stepping would skip "done at T" and jump to T + 50)."""
    one, two = Host(channel=True), Host(channel=True)
    socks = [UdpEndpoint("127.0.0.1", 0), UdpEndpoint("127.0.0.1", 0)]
    try:
        assert one.channel is not None and two.channel is not None
        codecs = [{s: MavlinkCodec(255, 190) for s in SYSIDS} for _ in range(2)]
        decoder = MavlinkCodec(255, 190)
        for t_ms in range(TICK_MS, 1000 + TICK_MS, 2 * TICK_MS):
            a = _step_channel(socks[0], one.channel, _tick_datagrams(codecs[0], t_ms), t_ms)
            a2 = _step_channel(
                socks[0], one.channel, _tick_datagrams(codecs[0], t_ms + TICK_MS), t_ms + TICK_MS
            )
            for t in (t_ms, t_ms + TICK_MS):  # both requests out before any answer is read
                for datagram in pack_blocks(_tick_datagrams(codecs[1], t).items()):
                    socks[1].send_to(datagram, two.channel)
            b: dict[int, list[bytes]] = {s: [] for s in SYSIDS}
            dones: dict[int, list[int]] = {s: [] for s in SYSIDS}
            deadline = wall_s() + STEP_S
            while any(len(d) < 2 for d in dones.values()) and wall_s() < deadline:
                for data, _addr in socks[1].receive(0.05):
                    for sysid, block in unpack_blocks(data) or []:
                        b[sysid].append(block)
                        dones[sysid] += [
                            m.time_boot_ms
                            for m in decoder.decode(block)
                            if m.get_type() == "SYSTEM_TIME" and m.time_unix_usec == 0
                        ]
            assert dones == {s: [t_ms, t_ms + TICK_MS] for s in SYSIDS}, (t_ms, dones)
            assert b == {s: a[s] + a2[s] for s in SYSIDS}, f"different bytes at {t_ms} ms"
    finally:
        for sock in socks:
            sock.close()
        assert (one.stop(), two.stop()) == (0, 0)


def test_a_host_flies_the_traffic_on_its_own_socket_and_over_its_channel() -> None:
    """``--traffic``: the obstacle is the traffic source's (sysid 254), served in the host.

    A step request in a channel block for sysid 254 is answered in a block for 254
    (its ADSB_VEHICLE reports, then "done at T"); a client that spoke to the traffic's
    own socket gets the same frames there, one a datagram, as from its own process.
    """
    host = Host(channel=True, traffic=("2070,368,-20,-5",))
    chan, client = UdpEndpoint("127.0.0.1", 0), UdpEndpoint("127.0.0.1", 0)
    try:
        assert host.channel is not None and host.traffic is not None
        client.send_to(MavlinkCodec(250, 190).encode(_gcs_heartbeat()), host.traffic)
        manager = MavlinkCodec(255, 190)
        blocks: dict[int, list[bytes]] = {}
        for t_ms in (200, 400):
            request = manager.encode(manager.mav.system_time_encode(0, t_ms))
            for datagram in pack_blocks([(254, request)]):
                chan.send_to(datagram, host.channel)
            got: list[bytes] = []
            done = False
            deadline = wall_s() + STEP_S
            while not done and wall_s() < deadline:
                for data, _addr in chan.receive(0.05):
                    for sysid, block in unpack_blocks(data) or []:
                        assert sysid == 254, sysid  # the vehicles were not asked to step
                        got.append(block)
                        done = done or _is_done(MavlinkCodec(255, 190), block, t_ms)
            assert done, f"no done at {t_ms} for the traffic: {got!r}"
            blocks[t_ms] = got
        # Reports at 0 and 200 ms, then at 400 ms; a HEARTBEAT at 0; each step's "done".
        types = {
            t: [m.get_type() for b in got for m in MavlinkCodec(255, 190).decode(b)]
            for t, got in blocks.items()
        }
        assert types == {
            200: ["HEARTBEAT", "ADSB_VEHICLE", "ADSB_VEHICLE", "SYSTEM_TIME"],
            400: ["ADSB_VEHICLE", "SYSTEM_TIME"],
        }, types
        # The client (a peer from before the second step) gets the second step's frames.
        seen: list[bytes] = []
        deadline = wall_s() + STEP_S
        while len(seen) < 2 and wall_s() < deadline:
            seen += [data for data, _addr in client.receive(0.05)]
        assert b"".join(seen[-2:]) == b"".join(blocks[400]), (seen, blocks[400])
    finally:
        chan.close()
        client.close()
        assert host.stop() == 0


def _gcs_heartbeat() -> Any:
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3
    )


def test_the_managers_end_counts_and_drops_what_it_cannot_use() -> None:
    host = UdpEndpoint("127.0.0.1", 0)
    channel = HostChannel(*host.address, (1, 2))
    try:
        assert channel.transport(1).send(b"ping")  # not batching: at once, one block
        deadline = wall_s() + STEP_S
        got: list[tuple[bytes, Address]] = []
        while not got and wall_s() < deadline:
            got = host.receive(0.05)
        assert [unpack_blocks(d) for d, _a in got] == [[(1, b"ping")]]
        manager = got[0][1]
        host.send_to(b"\x02\x09\x00short", manager)  # cut short
        host.send_to(pack_blocks([(9, b"x"), (2, b"pong")])[0], manager)  # 9 not carried
        transport = channel.transport(2)
        block = None
        while block is None and wall_s() < deadline:
            select.select([channel.fileno()], [], [], 0.05)
            block = transport.receive()
        assert block == b"pong"
        assert channel.counters.rx_malformed == 1
        assert channel.counters.rx_unknown == 1
        assert channel.counters.rx_blocks == 1
    finally:
        channel.close()
        host.close()


def test_mavform_run_steps_its_host_over_the_channel_beside_a_client(tmp_path: Path) -> None:
    out = tmp_path / "run"
    stop = threading.Event()
    result: dict[str, Any] = {}
    # Long enough that the client is done first: the run is stopped once it is, and not
    # before 200 ticks, so that the few sends outside ticks cannot move the per-tick
    # ratios below (a stop after 4 ticks measured 1.25 datagrams out a tick).
    options = RunOptions(make_plots=False, tlogs=False, duration_s=2000.0, vehicles_per_process=0)
    ticks = [0]

    def should_stop() -> bool:
        ticks[0] += 1  # asked once a tick
        return stop.is_set() and ticks[0] >= 200

    def fly() -> None:
        try:
            result["metrics"] = run_scenario(
                load_scenario("paper-s1"), out, options, should_stop=should_stop
            )
        except BaseException as exc:  # reported by the main thread
            result["error"] = exc

    run = threading.Thread(target=fly, daemon=True)
    run.start()
    client: MavClient | None = None
    heartbeat = None
    try:
        deadline = wall_s() + 60.0
        target: Address | None = None
        while target is None and wall_s() < deadline and run.is_alive():
            path = out / "processes.json"
            if path.exists():
                try:
                    entries = json.loads(path.read_text())["processes"]
                except ValueError:  # being written
                    entries = []
                for entry in entries:
                    if entry["sysid"] == 2:
                        target = (entry["host"], int(entry["port"]))
            if target is None:
                select.select([], [], [], 0.05)
        assert target is not None, "no processes.json with vehicle 2"
        client = MavClient(target)
        while heartbeat is None and wall_s() < deadline and run.is_alive():
            client.heartbeat()  # a GCS on vehicle 2's own endpoint
            try:
                heartbeat = client.wait_for(
                    "HEARTBEAT", timeout_s=0.5, cond=lambda m: m.get_srcSystem() == 2
                )
            except TimeoutError:
                continue
    finally:
        stop.set()
        run.join(timeout=120)
        if client is not None:
            client.close()
    assert "error" not in result, result.get("error")
    assert heartbeat is not None, "vehicle 2 not seen on its own endpoint"
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["ticks"]["count"] >= 199, metrics["ticks"]
    hc = metrics["host_channel"]
    assert hc["hosts"] == 1 and hc["vehicles"] == 3, hc
    # The obstacle flew in the host, stepped over its channel: one process for all.
    assert hc["traffic"] is True, hc
    pids = {
        e["name"]: e["pid"] for e in json.loads((out / "processes.json").read_text())["processes"]
    }
    assert pids["traffic"] == pids["vehicles-1-3-n3"], pids
    # One datagram a tick each way, and one more out outside the ticks (measured 200 out and
    # 199 in over 199 ticks, three runs): fewer would be a tick stepped without its datagram,
    # more a datagram per vehicle (650 blocks went out in those 199 ticks, 3.3 a tick).
    ticks = metrics["ticks"]["count"]
    assert ticks <= hc["tx_datagrams"] <= ticks + 2, hc
    assert ticks - 1 <= hc["rx_datagrams"] <= ticks, hc
    assert hc["rx_malformed"] == 0 and hc["rx_unknown"] == 0
    assert metrics["followers"], metrics


def test_a_real_time_run_talks_to_its_host_over_the_channel(tmp_path: Path) -> None:
    # In real time too the manager and a host of several UAVs share one channel: a datagram
    # a tick to the host with every vehicle's setpoints, one a step (when telemetry falls
    # due) from it with every vehicle's telemetry, instead of a datagram per vehicle each
    # way (until 12-18 real time used the vehicles' own sockets only). Counters, not times.
    out = tmp_path / "run"
    options = RunOptions(
        lockstep=False, make_plots=False, tlogs=False, duration_s=10.0, vehicles_per_process=0
    )
    metrics = run_scenario(load_scenario("paper-s1"), out, options)
    hc = metrics["host_channel"]
    assert hc["hosts"] == 1 and hc["vehicles"] == 3, hc
    assert hc["traffic"] is False, hc  # the obstacle keeps the wall clock in its own process
    ticks = metrics["ticks"]["count"]
    # Measured: 200 datagrams out over 201 ticks, 221 in carrying 663 blocks (3 a datagram).
    assert ticks - 2 <= hc["tx_datagrams"] <= ticks + 2, hc
    assert hc["tx_blocks"] >= 3 * hc["tx_datagrams"] - 6, hc  # every vehicle's in one
    assert hc["rx_datagrams"] <= 2 * ticks, hc
    assert hc["rx_blocks"] >= 2 * hc["rx_datagrams"], hc  # batched, not one per vehicle
    assert hc["rx_malformed"] == 0 and hc["rx_unknown"] == 0 and hc["tx_refused"] == 0, hc
    assert metrics["vehicles_lost"] == []
    for sysid, f in metrics["followers"].items():  # flown: 0.75 and 0.96 m at 10 s, measured
        assert math.hypot(f["final_e_f_m"], f["final_e_l_m"]) < 2.0, (sysid, f)


def test_the_traffic_flown_in_the_host_logs_the_same_run_as_its_own_process(
    tmp_path: Path,
) -> None:
    """paper-s1's obstacle, stepped in its host's channel datagrams or as a process of its
    own (``--no-host-channel``): the same timeseries.csv and events.jsonl, byte for byte.

    Over the channel the host is stepped by its own block: vehicle 2's tlog
    holds no lockstep SYSTEM_TIME, and otherwise the same messages as over
    its own socket, where it holds the request and the "done" of every tick."""
    s = load_scenario("paper-s1")
    s = dataclasses.replace(s, info=dataclasses.replace(s.info, duration_s=40.0))
    runs = {}
    for name, channel in (("hosted", True), ("own", False)):
        options = RunOptions(
            make_plots=False,
            tlogs=frozenset({2}),
            vehicles_per_process=0,
            host_channel=channel,
        )
        runs[name] = run_scenario(s, tmp_path / name, options)
        entries = json.loads((tmp_path / name / "processes.json").read_text())["processes"]
        pids = {e["name"]: e["pid"] for e in entries}
        assert (pids["traffic"] == pids["vehicles-1-3-n3"]) is channel, pids
    assert runs["hosted"]["host_channel"]["traffic"] is True
    assert runs["own"]["host_channel"]["hosts"] == 0
    for name in ("timeseries.csv", "events.jsonl"):
        hosted, own = (tmp_path / d / name for d in ("hosted", "own"))
        assert hosted.read_bytes() == own.read_bytes(), name
    hosted, own = (tmp_path / d / "vehicle-2.tlog" for d in ("hosted", "own"))
    steps = {
        name: sum(is_lockstep_frame(f) for _t, f in tlog_records(path))
        for name, path in (("hosted", hosted), ("own", own))
    }
    assert steps["hosted"] == 0 and steps["own"] >= 2 * 800, steps
    radio = radio_records(hosted)
    assert len(radio) > 1000
    assert radio == radio_records(own)
    # The obstacle was seen (it comes within d_max of the formation before 40 s).
    assert runs["hosted"]["min_separation_m"]["uav_obstacle"] < 1000.0, runs["hosted"]


def _done(codec: MavlinkCodec, t_ms: int) -> bytes:
    return codec.encode(codec.mav.system_time_encode(0, t_ms))


def _sessions_on(
    channel: HostChannel, sysids: tuple[int, ...]
) -> list[tuple[int, VehicleConnection]]:
    """A manager's session per vehicle of ``channel``, on the channel's transports."""
    home = Home(47.397742, 8.545594, 488.0)
    conns = []
    for sysid in sysids:
        transport = channel.transport(sysid)
        session = VehicleSession(SessionConfig(sysid, home), transport.send)
        conns.append((sysid, VehicleConnection(session, transport)))
    return conns


def _first_datagram(sock: UdpEndpoint) -> tuple[bytes, Address]:
    """The first datagram ``sock`` receives (bounded wait)."""
    deadline = wall_s() + STEP_S
    got: list[tuple[bytes, Address]] = []
    while not got and wall_s() < deadline:
        got = sock.receive(0.05)
    assert got, "nothing came"
    return got[0]


def test_the_barrier_takes_blocks_already_read_before_it_waits() -> None:
    """A block read for a vehicle no longer waited for is handed over at the next wait.

    Tick 50: vehicle 1's "done" comes alone, then one datagram with vehicle
    2's "done at 50" and vehicle 1's "done at 100" (read while only vehicle 2
    was waited for). Tick 100: only vehicle 2's "done" comes; vehicle 1's is
    the block already read, so nobody misses the step (without taking it
    first the barrier would wait on the socket and report vehicle 1).
    """
    host = UdpEndpoint("127.0.0.1", 0)
    channel = HostChannel(*host.address, (1, 2))
    missed: list[tuple[int, int]] = []
    conns = _sessions_on(channel, (1, 2))
    try:
        assert channel.transport(1).send(b"hi")  # the host learns the manager's address
        manager = _first_datagram(host)[1]
        v1, v2 = MavlinkCodec(1, 1), MavlinkCodec(2, 1)
        barrier = StepBarrier(0.3, 0.02, SYSTEM_CLOCK, lambda s, t: missed.append((s, t)))
        host.send_to(pack_blocks([(1, _done(v1, 50))])[0], manager)
        host.send_to(b"\x01\xff\xff", manager)  # malformed: dropped, counted
        host.send_to(pack_blocks([(2, _done(v2, 50)), (1, _done(v1, 100))])[0], manager)
        barrier.wait(50, conns, 0.05)
        assert [c.session.done_ms for _s, c in conns] == [50, 50]
        assert channel.queued(1) == 1
        host.send_to(pack_blocks([(2, _done(v2, 100))])[0], manager)
        woken = barrier.wakeups
        barrier.wait(100, conns, 0.1)
        assert [c.session.done_ms for _s, c in conns] == [100, 100]
        # One wake-up, for vehicle 2's datagram: vehicle 1 was not waited for on the
        # socket (then the wait would have run out and found its block when giving up).
        assert barrier.wakeups - woken == 1
        assert missed == [] and barrier.missed_steps == {}
        assert channel.counters.rx_malformed == 1
        # Nothing comes for tick 150: each vehicle is reported once, then waited for briefly.
        barrier.wait(150, conns, 0.15)
        barrier.wait(200, conns, 0.2)
        assert missed == [(1, 150), (2, 150)]
        assert barrier.missed_steps == {1: 2, 2: 2}
    finally:
        for _sysid, conn in conns:
            conn.close()
        host.close()


def test_the_barrier_takes_the_hosts_one_done_for_every_vehicle() -> None:
    """A channel stepping its host by its own block (``host_step``): the host's one "done".

    Tick 50: only the host's "done at 50" comes, no vehicle block: both
    vehicles are done and first contacted (as by their own "done"). Tick 100:
    the vehicles' telemetry and the host's "done at 100" were read before the
    wait (by an earlier read of the channel): the wait takes them without
    waking, the telemetry handed to each vehicle. Tick 150: vehicle blocks
    without the host's "done": each vehicle is reported once.
    """
    host = UdpEndpoint("127.0.0.1", 0)
    channel = HostChannel(*host.address, (1, 2))
    channel.host_step = True
    missed: list[tuple[int, int]] = []
    conns = _sessions_on(channel, (1, 2))
    try:
        channel.begin_batch()
        channel.queue_step(50)
        assert channel.flush()
        data, manager = _first_datagram(host)
        blocks = unpack_blocks(data)
        assert blocks is not None and [s for s, _b in blocks] == [HOST_SYSID]
        assert HostStepCodec(0, 0).decode(blocks[0][1]) == 50
        hoststep = HostStepCodec(HOST_SYSID, 0)
        v1, v2 = MavlinkCodec(1, 1), MavlinkCodec(2, 1)
        barrier = StepBarrier(0.3, 0.02, SYSTEM_CLOCK, lambda s, t: missed.append((s, t)))
        host.send_to(pack_blocks([(HOST_SYSID, hoststep.encode(50))])[0], manager)
        barrier.wait(50, conns, 0.05)
        assert [c.session.done_ms for _s, c in conns] == [50, 50]
        assert all(c.session.ever_connected for _s, c in conns)
        assert missed == []

        def attitude(codec: MavlinkCodec, t_ms: int) -> bytes:
            return codec.encode(codec.mav.attitude_encode(t_ms, 0.1, 0.0, 0.2, 0.0, 0.0, 0.0))

        tick = [(1, attitude(v1, 100)), (2, attitude(v2, 100)), (HOST_SYSID, hoststep.encode(100))]
        host.send_to(pack_blocks(tick)[0], manager)
        deadline = wall_s() + STEP_S
        while channel.pump() is None and wall_s() < deadline:
            select.select([channel.fileno()], [], [], 0.05)
        assert channel.done_ms == 100 and channel.queued(1) == channel.queued(2) == 1
        woken = barrier.wakeups
        barrier.wait(100, conns, 0.1)
        assert barrier.wakeups == woken
        assert [c.session.done_ms for _s, c in conns] == [100, 100]
        assert channel.queued(1) == channel.queued(2) == 0
        assert all(c.session.telemetry.have_attitude for _s, c in conns)
        host.send_to(pack_blocks([(1, attitude(v1, 150)), (2, attitude(v2, 150))])[0], manager)
        barrier.wait(150, conns, 0.15)
        assert missed == [(1, 150), (2, 150)]
    finally:
        for _sysid, conn in conns:
            conn.close()
        host.close()
