"""Integration: vehicles over TCP and over a serial pseudo-terminal, dropped and reconnected.

A real ``sim-vehicle`` is served by ``tools/link_bridge.py`` as a TCP server
or as a pseudo-terminal (os.openpty, a symlink in raw mode, what a telemetry
radio looks like), and the manager reaches it with ``tcpout://`` or
``serial://`` (pyserial). SIGUSR1 makes the bridge drop the connection or
"unplug" the terminal; the transport must reconnect by itself and the
session's link-loss handling see the heartbeats come back. A formation run
flies one follower over TCP and one over the serial link, both dropped in
flight, and still holds its slots.
"""

from __future__ import annotations

import json
import math
import os
import select
import signal
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from mavform.link.connection import VehicleConnection, open_connection
from mavform.link.endpoints import parse_endpoint
from mavform.link.session import SessionConfig
from mavform.link.transports import SerialTransport, TcpOutTransport
from mavform.running.options import RunOptions
from mavform.running.runner import run_scenario
from mavform.scenario.loader import load_scenario
from mavlayer.clock import wall_s
from mavlayer.geodesy import Home

ROOT = Path(__file__).resolve().parents[2]
HOME = Home(47.397742, 8.545594, 488.0)
DEADLINE_S = 30.0


def _start_bridge(*args: str) -> tuple[subprocess.Popen[str], str]:
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "tools" / "link_bridge.py"), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], 15.0)
    line = proc.stdout.readline() if ready else ""
    if not line.startswith("bridge "):
        proc.kill()
        raise RuntimeError(f"bridge did not start: {line!r} {proc.communicate()[1]}")
    return proc, line.split()[2]


def _stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
    for pipe in (proc.stdout, proc.stderr):
        if pipe is not None:
            pipe.close()


@pytest.fixture
def bridges() -> Iterator[Callable[..., tuple[subprocess.Popen[str], str]]]:
    started: list[subprocess.Popen[str]] = []

    def start(*args: str) -> tuple[subprocess.Popen[str], str]:
        proc, where = _start_bridge(*args)
        started.append(proc)
        return proc, where

    try:
        yield start
    finally:
        for proc in started:
            _stop(proc)


def _pump_until(conn: VehicleConnection, done: Callable[[], bool], what: str) -> None:
    """Drive the session in wall time (its link timers on the wall) until ``done()``."""
    start = wall_s()
    while not done():
        now = wall_s() - start
        assert now < DEADLINE_S, f"timed out waiting for {what}"
        select.select([conn], [], [], 0.05)
        conn.receive(now)
        conn.session.update(now)
        conn.session.flush()


def _reconnect_check(conn: VehicleConnection, bridge: subprocess.Popen[str]) -> None:
    transport = conn.transport
    assert isinstance(transport, TcpOutTransport | SerialTransport)
    session = conn.session
    _pump_until(conn, lambda: session.link_ok and session.counters.heartbeats >= 2, "heartbeats")
    assert transport.counters.connects == 1
    bridge.send_signal(signal.SIGUSR1)  # drop the connection / unplug the terminal
    _pump_until(conn, lambda: transport.counters.disconnects >= 1, "the drop")
    beats = session.counters.heartbeats
    _pump_until(
        conn,
        lambda: transport.counters.connects >= 2 and session.counters.heartbeats >= beats + 2,
        "the reconnect",
    )
    assert transport.counters.frames > 0


def test_tcp_link_reconnects_after_a_drop(sim_vehicle, bridges) -> None:  # type: ignore[no-untyped-def]
    vehicle = sim_vehicle("--sysid", "5")
    bridge, where = bridges("--udp", f"127.0.0.1:{vehicle.address[1]}", "--tcp", "127.0.0.1:0")
    conn = open_connection(SessionConfig(5, HOME, fly=False), parse_endpoint(f"tcpout://{where}"))
    try:
        _reconnect_check(conn, bridge)
    finally:
        conn.close()


def test_serial_link_reconnects_after_an_unplug(sim_vehicle, bridges, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    vehicle = sim_vehicle("--sysid", "6")
    tty = tmp_path / "ttyV0"
    bridge, _where = bridges("--udp", f"127.0.0.1:{vehicle.address[1]}", "--pty", str(tty))
    endpoint = parse_endpoint(f"serial://{tty}:57600")
    conn = open_connection(SessionConfig(6, HOME, fly=False), endpoint)
    try:
        _reconnect_check(conn, bridge)
    finally:
        conn.close()


def test_formation_with_a_tcp_and_a_serial_follower(sim_vehicle, bridges, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    scenario = load_scenario("paper-s1")
    starts = {f.sysid: f.start for f in scenario.followers}
    vehicles = {
        sysid: sim_vehicle(
            "--sysid",
            str(sysid),
            "--lockstep",
            f"--home={HOME.lat_deg},{HOME.lon_deg},{HOME.alt_m}",
            f"--north={starts[sysid].north_m}",
            f"--east={starts[sysid].east_m}",
            "--speed=10",
        )
        for sysid in (2, 3)
    }
    tcp_bridge, tcp_where = bridges(
        "--udp", f"127.0.0.1:{vehicles[2].address[1]}", "--tcp", "127.0.0.1:0"
    )
    tty = tmp_path / "ttyV3"
    pty_bridge, _ = bridges("--udp", f"127.0.0.1:{vehicles[3].address[1]}", "--pty", str(tty))
    ticks = [0]

    def tick_hook() -> bool:
        # 20 ticks a second of simulation time: both links drop at t = 30 s.
        ticks[0] += 1
        if ticks[0] == 600:
            tcp_bridge.send_signal(signal.SIGUSR1)
            pty_bridge.send_signal(signal.SIGUSR1)
        return False

    # The serial hop makes each lockstep tick about 22 ms of wall time. After the drop at
    # 30 s the followers are back within 1.1 m of their slots by 90 s (measured 2026-12-17).
    options = RunOptions(
        duration_s=100.0,
        make_plots=False,
        connect=((2, f"tcpout://{tcp_where}"), (3, f"serial://{tty}:115200")),
    )
    out = tmp_path / "run"
    m = run_scenario(scenario, out, options, should_stop=tick_hook)
    events = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]
    for sysid in (2, 3):
        kinds = [e["event"] for e in events if e.get("sysid") == sysid]
        assert "offboard" in kinds
        follower = m["followers"][str(sysid)]
        assert math.hypot(follower["final_e_f_m"], follower["final_e_l_m"]) < 2.0, follower
    assert m["min_separation_m"]["uav_uav"] >= 50.0
    # Both links were dropped in flight and came back (the lockstep steps they missed).
    assert set(m.get("vehicles_lost", [])) <= {2, 3}
    missed = [e for e in events if e["event"] == "missed_step"]
    assert {e["sysid"] for e in missed} == {2, 3}, missed[:4]
