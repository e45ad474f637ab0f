"""`mavform watch` in a real terminal (tmux): renders the fleet, stays live, exits 0 on Ctrl-C."""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import uuid
from collections.abc import Iterator

import pytest
from bus_support import publisher

from mavlayer.clock import wall_s, wall_sleep_s

pytestmark = pytest.mark.timeout(60)
# tmux is a declared test dependency (.ci/run installs it): without it these tests fail.


def _tmux(sock: str, *args: str) -> str:
    out = subprocess.run(["tmux", "-L", sock, *args], capture_output=True, text=True, timeout=10)
    return out.stdout


def _screen_until(sock: str, predicate, timeout_s: float = 20.0) -> str:
    deadline = wall_s() + timeout_s
    screen = ""
    while wall_s() < deadline:
        screen = _tmux(sock, "capture-pane", "-p", "-t", "w")
        if predicate(screen):
            return screen
        wall_sleep_s(0.1)
    raise AssertionError(f"screen never matched; last screen:\n{screen}")


def _times(screen: str, fleet: str) -> list[float]:
    # The vehicles table rows: "│ fleet │ sysid │ role │ mode │ armed │ link │ fault │ t_s │"
    out = []
    for line in screen.splitlines():
        cells = [c.strip() for c in re.split(r"[│|]", line)]
        if len(cells) > 9 and cells[1] == fleet and cells[2] in ("1", "2", "3"):
            with contextlib.suppress(ValueError):
                out.append(float(cells[8]))
    return out


@contextlib.contextmanager
def _watch_in_tmux(fleet: str, launch: str) -> Iterator[str]:
    """``mavform watch`` of ``fleet`` (a publisher's) in a fresh tmux server; yields its socket.

    ``launch`` is how the shell starts it: ``"{watch}; echo WATCH-EXIT=$?"`` in the
    foreground, or in the background with its pid echoed. The server is killed on exit.
    """
    sock = f"mavform-test-{uuid.uuid4().hex[:8]}"
    with publisher(fleet, "--forever") as (_pub, endpoint):
        watch = (
            f"COLUMNS=200 LINES=60 {sys.executable} -m mavform.cli watch "
            f"--fleet {fleet} --connect {endpoint} --refresh-hz 10"
        )
        try:
            cmd = launch.format(watch=watch) + "; sleep 30"
            _tmux(sock, "new-session", "-d", "-s", "w", "-x", "200", "-y", "60", cmd)
            yield sock
        finally:
            _tmux(sock, "kill-server")


def _exited_zero(sock: str) -> None:
    done = _screen_until(sock, lambda s: "WATCH-EXIT=" in s)
    assert "WATCH-EXIT=0" in done, done
    assert "Traceback" not in done


def test_watch_renders_fleet_live_and_exits_zero_on_ctrl_c() -> None:
    fleet = "tmuxfleet"
    with _watch_in_tmux(fleet, "{watch}; echo WATCH-EXIT=$?") as sock:
        first = _screen_until(
            sock, lambda s: "AVOID uav-3" in s and "aileron" in s and "fault_injected" in s
        )
        for sysid in ("1", "2", "3"):
            assert re.search(rf"│ {fleet}\s*│ {sysid}\s*│", first), f"vehicle {sysid} missing"
        assert "OFFBOARD" in first and "LOST" not in first
        t0 = max(_times(first, fleet))
        # Live: simulation time on screen moves on without any input.
        later = _screen_until(sock, lambda s: max(_times(s, fleet) or [0.0]) >= t0 + 0.5)
        assert "follower" in later and "leader" in later
        _tmux(sock, "send-keys", "-t", "w", "C-c")
        _exited_zero(sock)


def test_watch_started_with_sigint_ignored_exits_zero_on_sigterm() -> None:
    # A background job of a script (``sh -c "... &"``, as CI starts things) ignores SIGINT:
    # SIGTERM (kill, systemd, a CI timeout) must end it as Ctrl-C does, not kill it (-15).
    launch = "{watch} & echo WATCH-PID=$!; wait $!; echo WATCH-EXIT=$?"
    with _watch_in_tmux("termfleet", launch) as sock:
        screen = _screen_until(sock, lambda s: "WATCH-PID=" in s and "3 vehicles" in s)
        pid = int(re.search(r"WATCH-PID=(\d+)", screen).group(1))  # type: ignore[union-attr]
        os.kill(pid, signal.SIGTERM)
        _exited_zero(sock)


def test_watch_once_prints_one_frame_and_exits() -> None:
    fleet = "oncefleet"
    with publisher(fleet, "--forever") as (_pub, endpoint):
        out = subprocess.run(
            [
                sys.executable,
                "-m",
                "mavform.cli.supervision",
                "watch",
                "--fleet",
                fleet,
                "--connect",
                endpoint,
                "--once",
            ],
            capture_output=True,
            text=True,
            timeout=30,
            env={"COLUMNS": "200", **_env()},
        )
    assert out.returncode == 0, out.stderr
    assert "3 vehicles" in out.stdout and "followers" in out.stdout


def test_watch_bad_endpoint_is_one_line_error() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "mavform.cli.supervision", "watch", "--connect", "nonsense"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 1 and "error" in out.stderr and "Traceback" not in out.stderr


def _env() -> dict[str, str]:
    import os

    return dict(os.environ)
