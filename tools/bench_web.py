"""Benchmark of ``mavform web``: a fleet of N UAVs at 10 Hz from the bus to the page.

Per run, three kinds of process on loopback:

- this one publishes a synthetic fleet through :class:`mavform.supervision.bus.FleetBus`
  as the manager does (every vehicle's state, then the formation, at 10 Hz; a
  config with one obstacle, so the server predicts closest approaches too), and
  stamps each tick with the wall time its formation was put;
- ``mavform web`` (a fresh process per run) subscribes and pushes frames; its CPU
  is read from /proc (user + system) over the publishing window;
- a websocket client child records when each frame arrives and the oldest
  vehicle time in it. A tick has reached the page when a frame holds every
  vehicle at that tick or later: the bus-to-page latency is that frame's
  arrival minus the tick's formation put (same machine, one monotonic clock);
- with the browser (default), headless Chromium shows the page during the run:
  its animation frames per second and the time each frame's drawing took
  (``window.mavformStats``).

Configurations are interleaved (3, 250, 3, 250, ...), each a whole new set of
processes; the table gives medians over the repeats. Writes
``tools/results/bench_web.json`` and prints a table with the load (uptime).

    python tools/bench_web.py [--vehicles 3 250] [--repeats 3] [--seconds 10] [--no-browser]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shutil
import signal
import statistics
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

from mavform.supervision.bus import BusConfig, FleetBus, open_listening_session
from mavform.supervision.schema import (
    FollowerFormation,
    FormationMsg,
    LinkHealth,
    MracStatus,
    VehicleStateMsg,
)
from mavlayer.clock import wall_s, wall_sleep_s

RESULTS = Path(__file__).resolve().parent / "results" / "bench_web.json"
WARMUP_S = 1.0
"""Ticks of the first second are left out of the figures (connections settling)."""


def _cpu_s(pid: int) -> float:
    """User + system CPU time of process ``pid`` so far, seconds (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _uptime() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True, check=False).stdout.strip()


def client(url: str) -> None:
    """Child: frames until stdin closes; then one JSON line of (arrival, oldest t, bytes)."""
    from websockets.sync.client import connect

    out: list[tuple[float, float | None, int]] = []
    stop = threading.Event()

    def watch_stdin() -> None:
        sys.stdin.read()
        stop.set()

    threading.Thread(target=watch_stdin, daemon=True).start()
    ws_url = "ws://" + url.split("://", 1)[1].split("#")[0] + "ws"
    with connect(ws_url, open_timeout=10.0, max_size=None) as ws:
        print("ready", flush=True)
        while not stop.is_set():
            try:
                text = ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            arrived = wall_s()
            frame = json.loads(text)
            times = [
                v["t_s"] for f in frame["fleets"] for v in f["vehicles"] if v["t_s"] is not None
            ]
            out.append((arrived, min(times) if times else None, len(text)))
    print(json.dumps(out), flush=True)


def _grid_m(sysid: int) -> tuple[float, float]:
    """Vehicle ``sysid``'s place in a 25 x 10 grid 150 m apart (beyond d_max = 100 m, as a
    formation keeps its UAVs), relative to the leader (sysid 1) at the front middle."""
    row, col = divmod(sysid - 1, 25)
    return -150.0 * row, 150.0 * (col - 12)


def _state(sysid: int, t_s: float, k: int) -> dict[str, Any]:
    # The grid flying north at 10 m/s, every follower 0.3 m off its slot.
    psi = 0.0
    dn, de = _grid_m(sysid)
    north = 10.0 * t_s + dn + (0.3 if sysid > 1 else 0.0)
    east = de
    return VehicleStateMsg(
        sysid,
        t_s,
        north,
        east,
        -100.0,
        47.0,
        8.0,
        588.0,
        10.0,
        psi,
        0.05,
        "OFFBOARD",
        True,
        LinkHealth(True, 0.01, k),
        MracStatus(True, 0.2),
        role="leader" if sysid == 1 else "follower",
    ).to_dict()


def run_one(n: int, seconds: float, rate_hz: float, browser: Any) -> dict[str, Any]:
    """One measurement: a new server and client, ``n`` vehicles for ``seconds``."""
    fleet = f"webbench{n}"
    session, endpoint = open_listening_session()
    bus = FleetBus(fleet, BusConfig(), session=session)
    bus.serve_config(
        lambda: {
            "fleet": fleet,
            "leader": 1,
            "scenario": {
                "name": fleet,
                "avoidance": {"d_min_m": 50.0, "d_max_m": 100.0, "enabled": True},
                "outer_loop": {"control_point_m": 10.0},
                "obstacles": [
                    {"north_m": 2000.0, "east_m": 0.0, "north_mps": -20.0, "icao_address": 1}
                ],
                "followers": [
                    {"sysid": s, "slot": {"forward_m": dn, "lateral_m": de}}
                    for s in range(2, n + 1)
                    for dn, de in [_grid_m(s)]
                ],
            },
        }
    )
    procs: list[subprocess.Popen[str]] = []
    page = None
    try:
        server = subprocess.Popen(
            [
                *(sys.executable, "-m", "mavform.cli", "web", "--listen", "127.0.0.1:0"),
                *("--connect", endpoint, "--fleet", fleet),
            ],
            stdout=subprocess.PIPE,
            text=True,
        )
        procs.append(server)
        assert server.stdout is not None
        url = server.stdout.readline().split()[2]
        if not bus.wait_subscribers(20.0):
            raise RuntimeError("mavform web did not subscribe")
        child = subprocess.Popen(
            [sys.executable, __file__, "--client", url],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        procs.append(child)
        assert child.stdout is not None
        assert child.stdout.readline().strip() == "ready"
        cdp = None
        if browser is not None:
            page = browser.new_page(viewport={"width": 1400, "height": 800})
            page.goto(url)
            page.wait_for_function("() => window.mavformStats !== undefined")
            cdp = page.context.new_cdp_session(page)
            cdp.send("Performance.enable")
        # A few ticks before the window, so the page has drawn every vehicle once.
        ticks = int((seconds + WARMUP_S) * rate_hz)
        put_s: list[float] = []
        start = wall_s()
        cpu0 = wall0 = None
        b0: dict[str, Any] | None = None
        for k in range(ticks):
            t_s = round(k / rate_hz, 6)
            if k == int(WARMUP_S * rate_hz):
                cpu0, wall0 = _cpu_s(server.pid), wall_s()
                if page is not None:
                    b0 = page.evaluate("() => ({...window.mavformStats, renderSamples: []})")
                    page.evaluate("() => { window.mavformStats.renderSamples = []; }")
                    b0["cpu"] = _page_cpu(cdp)
            for s in range(1, n + 1):
                bus.publish_state(s, _state(s, t_s, k))
            form = FormationMsg(
                t_s,
                1,
                tuple(
                    FollowerFormation(s, 1, *_grid_m(s), 0.3, 0.0, 10.0, 0.0, 0.0, 0.0)
                    for s in range(2, n + 1)
                ),
            )
            bus.publish_formation(form.to_dict())
            put_s.append(wall_s())
            wall_sleep_s(start + (k + 1) / rate_hz - wall_s())
        assert cpu0 is not None and wall0 is not None
        cpu1, wall1 = _cpu_s(server.pid), wall_s()
        b1 = page.evaluate("() => window.mavformStats") if page is not None else None
        if b1 is not None:
            b1["cpu"] = _page_cpu(cdp)
        wall_sleep_s(0.5)  # the last tick's frame on its way
        out_text, _ = child.communicate(input="", timeout=60.0)
        frames = json.loads(out_text.strip().splitlines()[-1])
    finally:
        if page is not None:
            page.close()
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
            try:
                p.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        bus.close()
        session.close()

    # Tick k reached the page with the first frame whose oldest vehicle is at t_k or later.
    latencies: list[float] = []
    j = 0
    first = int(WARMUP_S * rate_hz)
    missed = 0
    for k in range(first, len(put_s)):
        t_k = round(k / rate_hz, 6)
        while j < len(frames) and (frames[j][1] is None or frames[j][1] < t_k - 1e-9):
            j += 1
        if j == len(frames):
            missed += 1
            continue
        latencies.append(frames[j][0] - put_s[k])
    window_s = wall1 - wall0
    in_window = [f for f in frames if wall0 <= f[0] <= wall1]
    result: dict[str, Any] = {
        "vehicles": n,
        "rate_hz": rate_hz,
        "window_s": round(window_s, 3),
        "server_cpu_pct": round(100.0 * (cpu1 - cpu0) / window_s, 2),
        "latency_median_ms": round(1e3 * statistics.median(latencies), 2) if latencies else None,
        "latency_p99_ms": round(1e3 * _quantile(latencies, 0.99), 2) if latencies else None,
        "ticks": len(put_s) - first,
        "ticks_not_seen": missed,
        "frames_per_s": round(len(in_window) / window_s, 2),
        "kbytes_per_s": round(sum(f[2] for f in in_window) / window_s / 1e3, 1),
    }
    if b0 is not None and b1 is not None:
        samples = b1["renderSamples"]
        drawn = b1["renders"] - b0["renders"]
        main_s = b1["cpu"][0] - b0["cpu"][0]
        result.update(
            browser_main_cpu_pct=round(100.0 * main_s / window_s, 1),
            browser_renderer_cpu_pct=round(100.0 * (b1["cpu"][1] - b0["cpu"][1]) / window_s, 1),
            browser_main_cpu_per_frame_ms=round(1e3 * main_s / drawn, 1) if drawn else None,
            browser_fps=round((b1["rafTicks"] - b0["rafTicks"]) / window_s, 1),
            browser_frames_drawn_per_s=round((b1["renders"] - b0["renders"]) / window_s, 2),
            browser_render_median_ms=round(statistics.median(samples), 2) if samples else None,
            browser_render_p95_ms=round(_quantile(samples, 0.95), 2) if samples else None,
        )
    return result


def _page_cpu(cdp: Any) -> tuple[float, float]:
    """(main thread, whole renderer process) CPU time of the page so far, s (Chrome's metrics)."""
    metrics = {m["name"]: m["value"] for m in cdp.send("Performance.getMetrics")["metrics"]}
    return float(metrics["ThreadTime"]), float(metrics["ProcessTime"])


def _quantile(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, max(0, math.ceil(q * len(s)) - 1))]


def _median(runs: list[dict[str, Any]], key: str) -> float | None:
    vals = [r[key] for r in runs if r.get(key) is not None]
    return round(statistics.median(vals), 2) if vals else None


def main(argv: list[str] | None = None) -> int:
    """Run the interleaved benchmark; write the JSON and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, nargs="+", default=[3, 250])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rate-hz", type=float, default=10.0)
    ap.add_argument("--no-browser", action="store_true")
    ap.add_argument("--client", metavar="URL", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.client:
        client(args.client)
        return 0
    load_before = _uptime()
    runs: list[dict[str, Any]] = []
    with contextlib.ExitStack() as stack:
        browser = None
        if not args.no_browser:
            from playwright.sync_api import sync_playwright

            pw = stack.enter_context(sync_playwright())
            exe = shutil.which("chromium") or "/usr/bin/chromium"
            browser = pw.chromium.launch(executable_path=exe, headless=True, args=["--no-sandbox"])
            stack.callback(browser.close)
        for rep in range(args.repeats):
            for n in args.vehicles:  # interleaved: 3, 250, 3, 250, ...
                r = run_one(n, args.seconds, args.rate_hz, browser)
                r["repeat"] = rep
                runs.append(r)
                print(json.dumps(r), file=sys.stderr, flush=True)
    load_after = _uptime()
    keys = [
        "server_cpu_pct",
        "latency_median_ms",
        "latency_p99_ms",
        "frames_per_s",
        "kbytes_per_s",
        "ticks_not_seen",
        "browser_fps",
        "browser_frames_drawn_per_s",
        "browser_main_cpu_pct",
        "browser_main_cpu_per_frame_ms",
        "browser_renderer_cpu_pct",
        "browser_render_median_ms",
        "browser_render_p95_ms",
    ]
    summary = {
        str(n): {k: _median([r for r in runs if r["vehicles"] == n], k) for k in keys}
        for n in args.vehicles
    }
    doc = {
        "benchmark": "bench_web",
        "seconds": args.seconds,
        "rate_hz": args.rate_hz,
        "repeats": args.repeats,
        "browser": not args.no_browser,
        "load_before": load_before,
        "load_after": load_after,
        "cpus": os.cpu_count(),
        "median": summary,
        "runs": runs,
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"mavform web, {args.rate_hz:g} Hz, {args.seconds:g} s x {args.repeats} (interleaved)")
    print(f"load: {load_before}  ->  {load_after}")
    header = "| vehicles | " + " | ".join(keys) + " |"
    print(header)
    print("|" + "---|" * (len(keys) + 1))
    for n in args.vehicles:
        print(f"| {n} | " + " | ".join(str(summary[str(n)][k]) for k in keys) + " |")
    print(f"-> {RESULTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
