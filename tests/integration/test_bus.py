"""Integration tests of the zenoh bus across processes (loopback, port 0 read back)."""

from __future__ import annotations

import contextlib
import json
import threading
from collections.abc import Iterator

import pytest
import zenoh
from bus_support import KEY, publisher, start_publishing

from mavform.supervision.bus import (
    connecting,
    open_session,
    query_json,
    send_command,
    wait_connected,
)
from mavform.supervision.commands import make_command
from mavform.supervision.schema import decode_payload
from mavlayer.clock import unix_time_s, wall_s, wall_sleep_s

pytestmark = pytest.mark.timeout(60)


@contextlib.contextmanager
def client(endpoint: str) -> Iterator[zenoh.Session]:
    """A client session of the publisher on ``endpoint`` (closed on exit)."""
    session = open_session(connecting([endpoint]))
    try:
        yield session
    finally:
        session.close()


def _collect(session, fleet: str, until: threading.Event):
    got: dict[str, list[dict]] = {"state": [], "formation": [], "events": [], "bad": []}
    lock = threading.Lock()

    def on_sample(sample) -> None:
        key = str(sample.key_expr)
        try:
            obj = decode_payload(sample.payload.to_bytes())
        except ValueError:
            with lock:
                got["bad"].append({"key": key})
            return
        kind = "state" if key.endswith("/state") else key.rsplit("/", 1)[-1]
        with lock:
            got.setdefault(kind, []).append(obj)
        if kind == "formation" and obj["t_s"] >= until.target_t_s:  # type: ignore[attr-defined]
            until.set()

    sub = session.declare_subscriber(f"mavform/{fleet}/**", on_sample)
    return got, sub


@pytest.mark.parametrize("realtime", [False, True], ids=["lockstep-fast", "realtime"])
def test_subscriber_receives_every_state_and_formation_without_gaps(realtime: bool) -> None:
    fleet, n, ticks = "gapcheck", 3, 20 if realtime else 200
    extra = ["--vehicles", str(n), "--ticks", str(ticks)] + (["--realtime"] if realtime else [])
    with publisher(fleet, *extra) as (pub, endpoint), client(endpoint) as session:
        done = threading.Event()
        done.target_t_s = round((ticks - 1) * 0.1, 6)  # type: ignore[attr-defined]
        got, sub = _collect(session, fleet, done)
        start_publishing(pub, session, fleet)
        pub.wait_line(lambda s: s == "done")
        assert done.wait(10.0), "last formation never arrived"
        sub.undeclare()
    expected = [round(k * 0.1, 6) for k in range(ticks)]
    assert not got["bad"]
    for sysid in range(1, n + 1):
        times = [s["t_s"] for s in got["state"] if s["sysid"] == sysid]
        assert times == expected, f"vehicle {sysid}: gaps or reordering in simulation time"
    assert [f["t_s"] for f in got["formation"]] == expected
    last = got["formation"][-1]
    assert {f["sysid"] for f in last["followers"]} == {2, 3}
    assert all(
        {
            "e_f_m",
            "e_l_m",
            "v_star_mps",
            "omega_star_rps",
            "v_v_mps",
            "omega_v_rps",
            "avoidance_active",
            "avoidance_against",
        }
        <= set(f)
        for f in last["followers"]
    )
    assert any(e["kind"] == "fault_injected" and e["sysid"] == 3 for e in got["events"])
    st = got["state"][-1]
    for field in (
        "north_m",
        "east_m",
        "down_m",
        "lat_deg",
        "lon_deg",
        "alt_m",
        "speed_mps",
        "heading_rad",
        "bank_rad",
        "mode",
        "armed",
        "faults",
        "link",
        "mrac",
    ):
        assert field in st


def test_queryables_answer_config_and_metrics() -> None:
    fleet = "queries"
    with publisher(fleet, "--ticks", "5") as (_pub, endpoint), client(endpoint) as session:
        assert wait_connected(session, 10.0)
        cfg = query_json(session, f"mavform/{fleet}/config")
        met = query_json(session, f"mavform/{fleet}/metrics")
        missing = query_json(session, "mavform/other-fleet/config", timeout_s=0.5)
    assert cfg is not None and cfg["schema"] == "mavform.config/1"
    assert cfg["scenario"]["name"] == fleet and cfg["vehicles"] == 3
    assert met is not None and met["schema"] == "mavform.metrics/1" and "followers" in met
    assert missing is None


def test_commands_refused_without_or_with_wrong_key_and_delivered_with_it() -> None:
    fleet = "cmds"
    events: list[dict] = []
    extra = ("--ticks", "1000000", "--realtime", "--key-hex", KEY.hex())
    with publisher(fleet, *extra) as (p, endpoint), client(endpoint) as session:
        sub = session.declare_subscriber(
            f"mavform/{fleet}/events", lambda s: events.append(json.loads(s.payload.to_bytes()))
        )
        start_publishing(p, session, fleet)

        def slot(**kw):
            return make_command("set_slot", fleet, unix_time_s(), sysid=3, **kw)

        unauth = send_command(session, slot(forward_m=-10.0, lateral_m=20.0), None)
        wrong = send_command(session, slot(forward_m=-10.0, lateral_m=20.0), bytes(32))
        good_cmd = slot(forward_m=-60.0, lateral_m=80.0)
        good = send_command(session, good_cmd, KEY)
        replay = send_command(session, good_cmd, KEY)
        line = p.wait_line(lambda s: s.startswith("{"))
        deadline = wall_s() + 5.0
        while wall_s() < deadline and sum(e["kind"] == "command_refused" for e in events) < 3:
            wall_sleep_s(0.02)
        sub.undeclare()
    assert unauth.status == "refused" and "unauthenticated" in unauth.detail
    assert wrong.status == "refused" and "MAC" in wrong.detail
    assert replay.status == "refused" and "replay" in replay.detail
    assert good.status == "done" and good.command_id == good_cmd.command_id
    delivered = json.loads(line)["command"]
    assert delivered["kind"] == "set_slot" and delivered["authenticated"] is True
    assert (delivered["sysid"], delivered["forward_m"], delivered["lateral_m"]) == (3, -60.0, 80.0)
    refused = [e for e in events if e["kind"] == "command_refused"]
    assert len(refused) == 3
    assert any(e["kind"] == "slot_changed" and e["sysid"] == 3 for e in events)
