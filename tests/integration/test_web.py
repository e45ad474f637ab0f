"""Integration: `mavform web` on a real run, read by a websocket client and by headless Chromium.

One `mavform run` (paper-s1 with its traffic, real time, commands keyed)
publishes on its own zenoh endpoint; two `mavform web` processes on
127.0.0.1 port 0 (the URL they print is read back) connect to it, one with
the command key and one read-only. Playwright drives Debian's Chromium
(``/usr/bin/chromium``, installed by .ci/run as tmux is) on the page: every
vehicle is drawn (``[data-sysid]``) and moves, commands given in the page
reach the manager (a slot change its ``config`` answer shows; a fault
injected and cleared, seen in the vehicle's state), and the read-only page
refuses. A finished lockstep run is replayed and the page shows its
last positions, then its first after the slider moves.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from bus_support import KEY, Proc, unix_endpoint
from playwright.sync_api import Browser, Page, sync_playwright
from websockets.sync.client import connect as ws_connect

from mavform.outputs.files import read_timeseries
from mavform.scenario.loader import load_scenario
from mavform.supervision.bus import connecting, open_session, query_json
from mavlayer.clock import wall_s

pytestmark = pytest.mark.timeout(300)

FLEET = "web-test"
WAIT_S = 30.0
"""Bounded wait for something to show (costs nothing when it does)."""


def chromium_path() -> str:
    """Debian's Chromium (required: .ci/run installs it)."""
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    assert path is not None, "chromium is not installed (apt-get install chromium)"
    return path


def _scenario(tmp_path: Path, duration_s: float, obstacle: bool = True) -> Path:
    src = Path(load_scenario.__code__.co_filename).parent / "bundled" / "paper-s1.toml"
    text = src.read_text()
    if not obstacle:
        text = text.split("[[obstacle]]")[0]
    text = text.replace('name = "paper-s1"', f'name = "{FLEET}"')
    text = text.replace("duration_s = 200.0", f"duration_s = {duration_s!r}")
    path = tmp_path / f"scenario-{duration_s:g}.toml"
    path.write_text(text)
    return path


def _web(*args: str) -> contextlib.AbstractContextManager[tuple[Proc, str]]:
    @contextlib.contextmanager
    def run() -> Iterator[tuple[Proc, str]]:
        proc = Proc(
            [sys.executable, "-m", "mavform.cli", "web", "--listen", "127.0.0.1:0", *args],
            stdin=False,
        )
        try:
            line = proc.wait_line(lambda s: s.startswith("mavform web: http://"))
            yield proc, line.split()[2]
        finally:
            if proc.p.poll() is None:
                proc.p.send_signal(signal.SIGINT)
            proc.stop(timeout_s=10.0)

    return run()


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict]:
    """The manager, a keyed and a read-only `mavform web`, their URLs and a bus client."""
    tmp = tmp_path_factory.mktemp("web-live")
    key_file = tmp / "command.key"
    key_file.write_text(KEY.hex() + "\n")
    os.chmod(key_file, 0o600)
    with contextlib.ExitStack() as stack:
        endpoint = stack.enter_context(unix_endpoint())
        argv = [
            sys.executable,
            "-m",
            "mavform.cli",
            "run",
            str(_scenario(tmp, 600.0)),
            "--realtime",
            "--out",
            str(tmp / "run"),
            "--no-plots",
            "--zenoh-listen",
            endpoint,
            "--bus-wait-s",
            "30",
            "--command-key-file",
            str(key_file),
        ]
        manager = Proc(argv, stdin=False)

        def stop_manager() -> None:
            if manager.p.poll() is None:  # SIGTERM: a background job ignores SIGINT
                manager.p.send_signal(signal.SIGTERM)
            manager.stop(timeout_s=15.0)

        stack.callback(stop_manager)
        _, keyed_url = stack.enter_context(_web("--connect", endpoint, "--key-file", str(key_file)))
        _, ro_url = stack.enter_context(_web("--connect", endpoint))
        session = open_session(connecting([endpoint]))
        stack.callback(session.close)
        yield {"keyed": keyed_url, "ro": ro_url, "session": session, "out": tmp / "run"}


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium_path(), headless=True, args=["--no-sandbox"])
        try:
            yield b
        finally:
            b.close()


def _base(url: str) -> str:
    return url.split("#", 1)[0]


def _token(url: str) -> str:
    return url.split("#token=", 1)[1]


def _page(browser: Browser, url: str) -> Page:
    page = browser.new_page(viewport={"width": 1400, "height": 800})
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url)
    page.errors = errors  # type: ignore[attr-defined]
    return page


def _frames(url: str, until, timeout_s: float = WAIT_S) -> list[dict]:
    """Frames from the live websocket until ``until(frames)`` holds (AssertionError after)."""
    base = _base(url)
    ws_url = "ws://" + base.split("://", 1)[1] + "ws"
    frames: list[dict] = []
    deadline = wall_s() + timeout_s
    with ws_connect(ws_url, open_timeout=10.0) as ws:
        while wall_s() < deadline:
            try:
                frames.append(json.loads(ws.recv(timeout=max(0.1, deadline - wall_s()))))
            except TimeoutError:
                break
            if until(frames):
                return frames
    raise AssertionError(f"the awaited frames never came; got {len(frames)}")


def _fleet(frame: dict) -> dict | None:
    return next((f for f in frame["fleets"] if f["fleet"] == FLEET), None)


def test_live_frames_over_the_websocket(live: dict) -> None:
    def ready(frames: list[dict]) -> bool:
        f = _fleet(frames[-1])
        return (
            f is not None
            and f["configured"]
            and {v["sysid"] for v in f["vehicles"] if v["north_m"] is not None} == {1, 2, 3}
            and len(frames) >= 5
        )

    frames = _frames(live["keyed"], ready)
    assert frames[0]["full"] and frames[0]["schema"] == "mavform.webframe/1"
    assert all(not f["full"] for f in frames[1:])
    times = [f["t_s"] for f in frames if f["t_s"] is not None]
    assert times == sorted(times) and times[-1] > times[0]
    f = _fleet(frames[-1])
    assert f is not None and (f["d_min_m"], f["d_max_m"]) == (50.0, 100.0)
    assert [o["ident"] for o in f["obstacles"]] == ["traffic-a00001"]
    by_id = {v["sysid"]: v for v in f["vehicles"]}
    assert by_id[1]["role"] == "leader" and by_id[1]["mode"] == "OFFBOARD"
    assert by_id[3]["slot"]["lateral_m"] in (100.0, 150.0)  # 150 once the page's command ran
    assert by_id[2]["link_ok"] and by_id[2]["mrac"]


def test_page_shows_every_vehicle_and_they_move(live: dict, browser: Browser) -> None:
    page = _page(browser, live["ro"])
    for sysid in (1, 2, 3):
        page.wait_for_selector(f'#layer-vehicles [data-sysid="{sysid}"]', timeout=WAIT_S * 1000)
    leader = page.locator('#layer-vehicles [data-sysid="1"]')
    north0 = float(leader.get_attribute("data-north") or "nan")
    t0 = float(page.locator("#sim-time").inner_text())
    # 2 s of flight at 10 m/s: the leader is drawn at least 10 m further on.
    page.wait_for_function(
        f"""() => {{
            const g = document.querySelector('#layer-vehicles [data-sysid="1"]');
            return g && Math.abs(Number(g.dataset.north) - {north0}) > 10
                && Number(document.getElementById('sim-time').textContent) > {t0} + 1;
        }}""",
        timeout=WAIT_S * 1000,
    )
    page.wait_for_selector('[data-ident="traffic-a00001"]', timeout=WAIT_S * 1000)
    assert page.locator("#layer-rings circle.ring-min").count() == 1
    assert page.locator("#layer-rings circle.ring-max").count() == 1
    # The two followers' slots (one path holds every slot mark).
    assert page.locator("#layer-slots path.slot-mark").get_attribute("data-count") == "2"
    assert page.locator("#vehicles tbody tr").count() == 3
    assert page.errors == []  # type: ignore[attr-defined]
    page.close()


def test_a_command_given_in_the_page_reaches_the_manager(live: dict, browser: Browser) -> None:
    page = _page(browser, live["keyed"])
    page.wait_for_selector("#commands-state.enabled", timeout=WAIT_S * 1000)
    page.wait_for_selector('#layer-vehicles [data-sysid="3"]', timeout=WAIT_S * 1000)
    page.fill("#cmd-sysid", "3")
    page.fill("#cmd-forward", "-100")
    page.fill("#cmd-lateral", "150")
    page.click("#cmd-slot")
    page.wait_for_function(
        "() => /set_slot: (done|failed|refused)/.test(document.getElementById('command-result')"
        ".textContent)",
        timeout=WAIT_S * 1000,
    )
    assert "set_slot: done" in page.locator("#command-result").inner_text()
    cfg = query_json(live["session"], f"mavform/{FLEET}/config", timeout_s=5.0)
    assert cfg is not None and cfg["slots"]["3"] == {"forward_m": -100.0, "lateral_m": 150.0}
    # The page then draws follower 3's new slot.
    page.wait_for_function(
        "() => window.mavform.frame.fleets[0].vehicles.find(v => v.sysid === 3)"
        ".slot.lateral_m === 150",
        timeout=WAIT_S * 1000,
    )
    # A stuck aileron on Follower-1 through the page, seen in its state, then released.
    page.fill("#cmd-sysid", "2")
    page.select_option("#cmd-actuator", "aileron")
    page.fill("#cmd-stuck", "5")
    for button, kind, faults in (
        ("#cmd-inject", "inject_fault", "aileron"),
        ("#cmd-clear", "clear_fault", "none"),
    ):
        page.click(button)
        page.wait_for_function(
            f"() => /{kind}: (done|failed|refused)/.test("
            "document.getElementById('command-result').textContent)",
            timeout=WAIT_S * 1000,
        )
        assert f"{kind}: done" in page.locator("#command-result").inner_text()
        page.wait_for_function(
            "() => { const r = document.querySelector('#vehicles tr[data-sysid-row=\"2\"]');"
            f" return r && r.children[4].textContent === '{faults}'; }}",
            timeout=WAIT_S * 1000,
        )
    assert page.errors == []  # type: ignore[attr-defined]
    page.close()


def test_the_read_only_page_refuses_commands(live: dict, browser: Browser) -> None:
    before = query_json(live["session"], f"mavform/{FLEET}/metrics", timeout_s=5.0)
    assert before is not None
    page = _page(browser, live["ro"])
    page.wait_for_selector("#commands-state.readonly", timeout=WAIT_S * 1000)
    page.wait_for_function(
        "() => document.getElementById('commands-state').textContent.includes('read-only')",
        timeout=WAIT_S * 1000,
    )
    assert "without --key-file" in page.locator("#commands-state").inner_text()
    assert page.locator("#cmd-hold").is_disabled() and page.locator("#cmd-slot").is_disabled()
    page.close()
    hold = {"kind": "hold", "fleet": FLEET}
    # The read-only server, and the keyed one without the URL's token or with a wrong one.
    for url, headers in (
        (live["ro"], {}),
        (live["keyed"], {}),
        (live["keyed"], {"X-Mavform-Token": "x" * 22}),
    ):
        r = httpx.post(_base(url) + "api/command", json=hold, headers=headers, timeout=10.0)
        assert r.status_code == 403 and r.json()["status"] == "refused", r.text
    # A malformed command with the token: refused by the server, never sent.
    r = httpx.post(
        _base(live["keyed"]) + "api/command",
        json={"kind": "set_slot", "fleet": FLEET, "sysid": 3},
        headers={"X-Mavform-Token": _token(live["keyed"])},
        timeout=10.0,
    )
    assert r.status_code == 400 and "forward_m" in r.json()["detail"]
    # Another site's page cannot reach the server through DNS rebinding.
    r = httpx.get(_base(live["ro"]) + "api/info", headers={"Host": "evil.example:80"})
    assert r.status_code == 400
    after = query_json(live["session"], f"mavform/{FLEET}/metrics", timeout_s=5.0)
    assert after is not None
    assert after["commands"]["accepted"] == before["commands"]["accepted"]


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 20 s lockstep run of paper-s1 (its obstacle too), no bus."""
    tmp = tmp_path_factory.mktemp("web-replay")
    out = tmp / "run"
    proc = Proc(
        [
            sys.executable,
            "-m",
            "mavform.cli",
            "run",
            str(_scenario(tmp, 20.0)),
            "--out",
            str(out),
            "--no-plots",
            "--no-bus",
        ],
        stdin=False,
    )
    try:
        assert proc.p.wait(timeout=120.0) == 0, "".join(proc.stderr_lines)[-2000:]
    finally:
        proc.stop()
    return out


def test_replay_shows_the_runs_last_positions(finished_run: Path, browser: Browser) -> None:
    rows = read_timeseries(finished_run / "timeseries.csv")
    last = {r["sysid"]: r for r in rows}  # the last row of each vehicle
    first: dict[object, dict] = {}
    for r in rows:
        first.setdefault(r["sysid"], r)
    scenario = _scenario(finished_run.parent, 20.0)
    with _web("--replay", str(finished_run), "--scenario", str(scenario)) as (_proc, url):
        page = _page(browser, url)
        page.wait_for_selector("#replay-bar:not([hidden])", timeout=WAIT_S * 1000)
        for sysid in (1, 2, 3):
            page.wait_for_selector(f'#layer-vehicles [data-sysid="{sysid}"]', timeout=WAIT_S * 1000)
        assert "read-only" not in page.locator("#commands-state").inner_text()
        assert "replay" in page.locator("#commands-state").inner_text()

        def drawn() -> dict[int, tuple[float, float]]:
            out = {}
            for sysid in (1, 2, 3):
                g = page.locator(f'#layer-vehicles [data-sysid="{sysid}"]')
                out[sysid] = (
                    float(g.get_attribute("data-north") or "nan"),
                    float(g.get_attribute("data-east") or "nan"),
                )
            return out

        for sysid, (n, e) in drawn().items():
            assert n == pytest.approx(last[sysid]["north_m"], abs=0.01)
            assert e == pytest.approx(last[sysid]["east_m"], abs=0.01)
        assert page.locator("#sim-time").inner_text() == "20.00"
        page.eval_on_selector(
            "#replay-slider",
            "s => { s.value = s.min; s.dispatchEvent(new Event('input')); }",
        )
        page.wait_for_function(
            "() => document.getElementById('sim-time').textContent === '0.05'",
            timeout=WAIT_S * 1000,
        )
        for sysid, (n, e) in drawn().items():
            assert n == pytest.approx(first[sysid]["north_m"], abs=0.01)
            assert e == pytest.approx(first[sysid]["east_m"], abs=0.01)
        assert page.errors == []  # type: ignore[attr-defined]
        page.close()
