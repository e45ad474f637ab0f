"""Integration: a real `mavform run` publishing on zenoh and obeying operator commands.

The manager (with its sim-vehicle processes) runs as a separate process on a
zenoh endpoint of its own (a Unix socket in a fresh directory: the manager
reports the endpoint it was given, so port 0 could not be read back); this
test process subscribes, queries and commands it as a supervisor on another
machine would (client session, local only).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh
from bus_support import KEY, Proc, unix_endpoint

from mavform.scenario.loader import load_scenario
from mavform.scenario.shapes import FormationSpec, scenario_toml
from mavform.supervision.bus import connecting, open_session, query_json, send_command
from mavform.supervision.commands import make_command
from mavform.supervision.schema import decode_payload
from mavlayer.clock import unix_time_s, wall_s, wall_sleep_s

pytestmark = pytest.mark.timeout(240)

FLEET = "bus-test"
WAIT_S = 20.0
"""Bounded wait for something to show on the bus (costs nothing when it does)."""


def _scenario_toml(tmp_path: Path, duration_s: float) -> Path:
    """paper-s1 without its obstacle (no traffic process), under another name."""
    src = Path(load_scenario.__code__.co_filename).parent / "bundled" / "paper-s1.toml"
    text = src.read_text().split("[[obstacle]]")[0]
    text = text.replace('name = "paper-s1"', f'name = "{FLEET}"')
    text = text.replace("duration_s = 200.0", f"duration_s = {duration_s!r}")
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    return path


class Collector:
    """Every decoded payload of the fleet, by kind, from zenoh's thread."""

    def __init__(self, session: zenoh.Session) -> None:
        self.lock = threading.Lock()
        self.state: list[dict] = []
        self.formation: list[dict] = []
        self.events: list[dict] = []
        self.order: list[tuple[str, float]] = []
        """(kind, t_s) of every state and formation, in arrival order."""
        self.bad = 0
        self.sub = session.declare_subscriber(f"mavform/{FLEET}/**", self._on)

    def _on(self, sample) -> None:
        key = str(sample.key_expr)
        if "/mavlink/" in key:
            return
        try:
            obj = decode_payload(sample.payload.to_bytes())
        except ValueError:
            with self.lock:
                self.bad += 1
            return
        with self.lock:
            if key.endswith("/state"):
                self.state.append(obj)
                self.order.append(("state", obj["t_s"]))
            elif key.endswith("/formation"):
                self.formation.append(obj)
                self.order.append(("formation", obj["t_s"]))
            elif key.endswith("/events"):
                self.events.append(obj)

    def wait(self, predicate: Callable[[Collector], object], timeout_s: float, what: str):
        """``predicate(self)`` (called with the lock held) once truthy; AssertionError after."""
        deadline = wall_s() + timeout_s
        while wall_s() < deadline:
            with self.lock:
                got = predicate(self)
            if got:
                return got
            wall_sleep_s(0.01)
        raise AssertionError(f"timed out waiting for {what}")


def _follower(formation: dict, sysid: int) -> dict:
    return next(f for f in formation["followers"] if f["sysid"] == sysid)


def _latest_modes(c: Collector) -> dict[int, str]:
    out: dict[int, str] = {}
    for s in c.state:
        out[s["sysid"]] = s["mode"]
    return out


def _grid_toml(tmp_path: Path, followers: int, duration_s: float) -> Path:
    """A generated grid of ``followers`` + 1 UAVs, straight, under the test's fleet name."""
    spec = FormationSpec("grid", followers, name=FLEET, duration_s=duration_s)
    path = tmp_path / "grid.toml"
    path.write_text(scenario_toml(spec))
    return path


@contextlib.contextmanager
def manager(
    tmp_path: Path, duration_s: float, *extra: str, scenario: Path | None = None
) -> Iterator[tuple[Proc, str, Path]]:
    """`mavform run` on its own zenoh endpoint, waiting for a subscriber; stopped on exit."""
    path = scenario if scenario is not None else _scenario_toml(tmp_path, duration_s)
    with unix_endpoint() as endpoint, _manager(tmp_path, path, endpoint, *extra) as proc:
        yield proc, endpoint, tmp_path / "run"


@contextlib.contextmanager
def _manager(tmp_path: Path, scenario: Path, endpoint: str, *extra: str) -> Iterator[Proc]:
    out = tmp_path / "run"
    argv = [
        sys.executable,
        "-m",
        "mavform.cli",
        "run",
        str(scenario),
        "--out",
        str(out),
        "--no-plots",
        "--zenoh-listen",
        endpoint,
        "--bus-wait-s",
        "20",
        *extra,
    ]
    proc = Proc(argv, stdin=False)
    try:
        yield proc
    finally:
        if proc.p.poll() is None:  # SIGTERM: a background job ignores SIGINT
            proc.p.send_signal(signal.SIGTERM)
        proc.stop(timeout_s=10.0)


@contextlib.contextmanager
def client(endpoint: str) -> Iterator[zenoh.Session]:
    session = open_session(connecting([endpoint]))
    try:
        yield session
    finally:
        session.close()


@pytest.mark.parametrize(
    ("realtime", "duration_s"), [(False, 20.0), (True, 3.0)], ids=["lockstep", "realtime"]
)
def test_subscriber_sees_every_vehicle_and_the_formation_without_gaps(
    tmp_path: Path, realtime: bool, duration_s: float
) -> None:
    extra = ("--realtime",) if realtime else ()
    with (
        manager(tmp_path, duration_s, *extra) as (proc, endpoint, out),
        client(endpoint) as session,
    ):
        c = Collector(session)
        c.wait(lambda c: c.formation and c.formation[-1]["t_s"] >= 1.0, 60.0, "t_s >= 1")
        cfg = query_json(session, f"mavform/{FLEET}/config", timeout_s=5.0)
        met = query_json(session, f"mavform/{FLEET}/metrics", timeout_s=5.0)
        assert proc.p.wait(timeout=60.0) == 0, "".join(proc.stderr_lines)[-2000:]
        c.sub.undeclare()
    expected = [round(k * 0.1, 3) for k in range(round(duration_s * 10) + 1)]
    assert c.bad == 0
    for sysid in (1, 2, 3):
        times = [s["t_s"] for s in c.state if s["sysid"] == sysid]
        assert times == expected, f"vehicle {sysid}: gaps or reordering in simulation time"
    assert [f["t_s"] for f in c.formation] == expected
    last = {s["sysid"]: s for s in c.state if s["t_s"] == expected[-1]}
    for s in last.values():
        assert s["mode"] == "OFFBOARD" and s["armed"] and s["link"]["ok"]
        assert s["mrac"]["enabled"] is True
        assert all(isinstance(s[k], float) for k in ("lat_deg", "lon_deg", "alt_m", "north_m"))
    # Geodetic and NED agree: 1e-5 deg of latitude is ~1.1 m north.
    home = load_scenario("paper-s1").home
    for s in last.values():
        assert s["lat_deg"] - home.lat_deg == pytest.approx(s["north_m"] / 111_195.0, abs=2e-5)
    followers = {f["sysid"]: f for f in c.formation[-1]["followers"]}
    assert set(followers) == {2, 3}
    assert (followers[3]["slot_forward_m"], followers[3]["slot_lateral_m"]) == (-100.0, 100.0)
    for f in followers.values():
        assert math.isfinite(f["e_f_m"]) and math.isfinite(f["v_star_mps"])
    assert cfg is not None and cfg["schema"] == "mavform.config/1"
    assert cfg["fleet"] == FLEET and cfg["scenario"]["name"] == FLEET
    assert cfg["lockstep"] is (not realtime) and cfg["vehicles"] == 3
    assert met is not None and met["schema"] == "mavform.metrics/1"
    assert set(met["followers"]) == {"2", "3"} and met["t_s"] >= 1.0
    assert (out / "metrics.json").is_file()


def test_a_big_fleets_states_spread_over_the_period_arrive_on_the_grid(tmp_path: Path) -> None:
    # 40 UAVs (past SPREAD_MIN_VEHICLES): half the states of each period leave one tick
    # late, yet every vehicle's states are on the 10 Hz grid, without gaps, and every
    # formation comes after all 40 states of its time (lockstep: lossless publishers).
    duration_s = 2.0
    scenario = _grid_toml(tmp_path, 39, duration_s)
    with (
        manager(tmp_path, duration_s, "--no-tlogs", scenario=scenario) as (proc, endpoint, _o),
        client(endpoint) as session,
    ):
        c = Collector(session)
        assert proc.p.wait(timeout=120.0) == 0, "".join(proc.stderr_lines)[-2000:]
        c.wait(lambda c: c.formation and c.formation[-1]["t_s"] >= duration_s, WAIT_S, "the end")
        c.sub.undeclare()
        order = list(c.order)
    expected = [round(k * 0.1, 3) for k in range(round(duration_s * 10) + 1)]
    assert c.bad == 0
    sysids = sorted({s["sysid"] for s in c.state})
    assert sysids == list(range(1, 41))
    for sysid in sysids:
        times = [s["t_s"] for s in c.state if s["sysid"] == sysid]
        assert times == expected, f"vehicle {sysid}: gaps or reordering in simulation time"
    assert [f["t_s"] for f in c.formation] == expected
    seen: dict[float, int] = {}
    for kind, t_s in order:
        if kind == "state":
            seen[t_s] = seen.get(t_s, 0) + 1
        else:
            assert seen.get(t_s) == 40, f"formation {t_s} before all states of its time"


def _write_key(tmp_path: Path) -> Path:
    path = tmp_path / "command.key"
    path.write_text(KEY.hex() + "\n")
    os.chmod(path, 0o600)
    return path


def _cmd(kind: str, **fields):
    return make_command(kind, FLEET, unix_time_s(), operator="test", **fields)


def test_operator_commands_in_flight(tmp_path: Path) -> None:
    key_file = _write_key(tmp_path)
    with (
        manager(tmp_path, 600.0, "--command-key-file", str(key_file)) as (_proc, endpoint, out),
        client(endpoint) as session,
    ):
        c = Collector(session)
        c.wait(lambda c: c.formation and c.formation[-1]["t_s"] >= 5.0, 60.0, "t_s >= 5")

        # Unauthenticated: refused, and an event on the bus.
        unauth = send_command(
            session, _cmd("set_slot", sysid=3, forward_m=-100.0, lateral_m=0.0), None
        )
        assert unauth.status == "refused", unauth
        c.wait(lambda c: any(e["kind"] == "command_refused" for e in c.events), WAIT_S, "refusal")

        # Slot change 100 m outward; e_l is then measured against the NEW slot.
        moved = send_command(
            session, _cmd("set_slot", sysid=3, forward_m=-100.0, lateral_m=200.0), KEY
        )
        assert moved.status == "done", moved
        first = c.wait(
            lambda c: next(
                (f for f in c.formation if _follower(f, 3)["slot_lateral_m"] == 200.0), None
            ),
            WAIT_S,
            "the new slot on the bus",
        )
        t_change = first["t_s"]
        assert abs(_follower(first, 3)["e_l_m"]) > 80.0  # the step is seen against the new slot

        def settled(c: Collector):
            recent = [f for f in c.formation if f["t_s"] >= t_change]
            if not recent or recent[-1]["t_s"] > t_change + 150.0:
                raise AssertionError("follower 3 did not reach its new slot within 150 s")
            # Converged: |e_l| and |e_f| under 5 m for 5 s of simulation time.
            window = [f for f in recent if f["t_s"] >= recent[-1]["t_s"] - 5.0]
            span = window[-1]["t_s"] - window[0]["t_s"]
            ok = all(
                abs(_follower(f, 3)["e_l_m"]) < 5.0 and abs(_follower(f, 3)["e_f_m"]) < 5.0
                for f in window
            )
            return recent[-1]["t_s"] if ok and span >= 5.0 else None

        t_settled = c.wait(settled, 90.0, "convergence to the new slot")
        cfg = query_json(session, f"mavform/{FLEET}/config", timeout_s=5.0)
        assert cfg is not None and cfg["slots"]["3"] == {"forward_m": -100.0, "lateral_m": 200.0}

        # Hold: every vehicle to LOITER; resume: back to OFFBOARD.
        held = send_command(session, _cmd("hold"), KEY)
        assert held.status == "done", held
        c.wait(
            lambda c: set(_latest_modes(c).values()) == {"LOITER"}, WAIT_S, "all vehicles LOITER"
        )
        # Formations are published with congestion control DROP and travel apart from the
        # states and the command's answer: wait for one that says hold, do not take the last.
        c.wait(lambda c: c.formation[-1]["hold"] is True, WAIT_S, "a formation with hold")
        resumed = send_command(session, _cmd("resume"), KEY)
        assert resumed.status == "done", resumed
        c.wait(
            lambda c: set(_latest_modes(c).values()) == {"OFFBOARD"}, WAIT_S, "all back to OFFBOARD"
        )

        # Fault injection over MAVLink, then clearing it.
        inj = send_command(
            session, _cmd("inject_fault", sysid=2, actuator="aileron", stuck_deg=5.0), KEY
        )
        assert inj.status == "done", inj
        c.wait(
            lambda c: any(s["sysid"] == 2 and "aileron" in s["faults"] for s in c.state[-3:]),
            WAIT_S,
            "fault in vehicle 2's state",
        )
        clr = send_command(session, _cmd("clear_fault", sysid=2, actuator="aileron"), KEY)
        assert clr.status == "done", clr
        bad = send_command(session, _cmd("set_slot", sysid=1, forward_m=0.0, lateral_m=90.0), KEY)
        assert bad.status == "failed" and "not a follower" in bad.detail
        met = query_json(session, f"mavform/{FLEET}/metrics", timeout_s=5.0)
        assert met is not None and met["commands"]["refused"] == 1
        c.sub.undeclare()
    assert t_settled - t_change <= 150.0
    kinds = [json.loads(x)["event"] for x in (out / "events.jsonl").read_text().splitlines()]
    for kind in ("command_refused", "slot_changed", "hold", "resume", "fault_injected"):
        assert kind in kinds, kind
    assert kinds.count("command_accepted") == 6
