"""Integration: the traffic source process over loopback UDP, in lockstep, read by a session."""

from __future__ import annotations

import select
import subprocess
import sys
from collections.abc import Iterator

import pytest

from mavform.link.connection import VehicleConnection, open_udp_connection
from mavform.link.session import SessionConfig
from mavlayer.clock import wall_s
from mavlayer.geodesy import Home

HOME = Home(47.397742, 8.545594, 488.0)


@pytest.fixture
def traffic_port() -> Iterator[int]:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sim_vehicle.traffic",
            "--lockstep",
            "--idle-timeout-s",
            "20",
            "--home",
            "47.397742,8.545594,488.0",
            "--obstacle",
            "2070,368,-20,-5",
            "--obstacle",
            "0,1000,0,-15,0,0xABCDEF",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        ready, _, _ = select.select([proc.stdout], [], [], 20.0)
        assert ready, "traffic source did not start"
        line = proc.stdout.readline()
        assert line.startswith("traffic listening on 127.0.0.1:")
        yield int(line.rsplit(":", 1)[1])
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


def _connect(port: int) -> VehicleConnection:
    return open_udp_connection(SessionConfig(254, HOME, fly=False), "127.0.0.1", port)


def _step(conn: VehicleConnection, t_ms: int) -> None:
    link = conn.session
    link.send_system_time(t_ms)
    deadline = wall_s() + 20.0  # bounded wait for the "done"
    # (not ``done_ms or -1``: a done at 0 ms is falsy, and waited out the whole deadline)
    while (link.done_ms is None or link.done_ms < t_ms) and wall_s() < deadline:
        select.select([conn], [], [], 0.2)
        conn.receive(t_ms / 1000.0)
    assert link.done_ms == t_ms, "no done-at-T from the traffic source"


def test_lockstep_adsb_tracks_match_constant_velocity(traffic_port: int) -> None:
    conn = _connect(traffic_port)
    link = conn.session
    try:
        seen: dict[int, list] = {}
        for k in range(0, 21):
            _step(conn, k * 500)
            for r in link.traffic:
                seen.setdefault(r.icao, []).append(r)
            link.traffic.clear()
        assert set(seen) == {0xA00000 + 0, 0xABCDEF}
        first = seen[0xA00000]
        assert len(first) >= 40  # 5 Hz over 10 s
        last = first[-1]
        # The report received at t = 10 s was sent at 10 s: obstacle at (2070 - 200, 368 - 50).
        assert last.time_s == pytest.approx(10.0)
        assert last.north_m == pytest.approx(1870.0, abs=0.05)
        assert last.east_m == pytest.approx(318.0, abs=0.05)
        assert last.north_mps == pytest.approx(-20.0, abs=0.01)
        assert last.east_mps == pytest.approx(-5.0, abs=0.01)
        obs = last.obstacle_at(12.0)
        assert obs.ident == f"traffic-{0xA00000:06x}"
        assert obs.north_m == pytest.approx(1830.0, abs=0.1)
        assert link.counters.rx_bad == 0
    finally:
        conn.close()


def test_garbage_is_counted_not_fatal(traffic_port: int) -> None:
    conn = _connect(traffic_port)
    link = conn.session
    try:
        conn.transport.send(b"\xfd\x09garbage-not-mavlink")  # the traffic source must survive it
        _step(conn, 100)
        link.receive_datagram(b"\xfe\x05\x00\x00\x00\x00junkjunk", 0.1)
        link.receive_datagram(b"", 0.1)
        assert link.counters.rx_bad >= 1
        _step(conn, 200)
    finally:
        conn.close()
