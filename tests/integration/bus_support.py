"""Helpers shared by the bus, watch and bridge integration tests (processes, endpoints).

Zenoh endpoints are never "a port that was free a moment ago". A session
this test code opens listens on ``tcp/127.0.0.1:0`` and reads the port it
got back from its own admin space (:func:`listen_port0`, :func:`bound_endpoints`;
zenoh 1.x has no other way to tell). The processes under test that must
listen (``mavform router``, ``mavform run --zenoh-listen``) print the endpoint
they were given, so they get a Unix socket in a fresh private directory
(:func:`unix_endpoint`): a name no other test can hold.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

import zenoh

from mavform.supervision.bus import BusConfig, open_session
from mavlayer.clock import wall_s

HERE = Path(__file__).resolve().parent
PUBLISHER = HERE / "bus_publisher.py"
KEY = bytes(range(1, 33))
ADMIN_SPACE_JSON5 = "{adminspace: {enabled: true, permissions: {read: true, write: false}}}"
"""A zenoh config that lets a session read its own admin space (where its locators are)."""


@contextlib.contextmanager
def unix_endpoint() -> Iterator[str]:
    """``unixsock-stream/<fresh dir>/bus.sock`` (short: Unix socket paths max 107 bytes)."""
    directory = tempfile.mkdtemp(prefix="mzb-", dir="/tmp")
    try:
        yield f"unixsock-stream/{directory}/bus.sock"
    finally:
        shutil.rmtree(directory, ignore_errors=True)


def bound_endpoints(session: zenoh.Session, timeout_s: float = 10.0) -> list[str]:
    """The endpoints ``session`` really listens on (port 0 resolved), from its admin space."""
    zid = str(session.info.zid())
    for reply in session.get(f"@/{zid}/*", timeout=timeout_s):
        if reply.ok is None:
            continue
        try:
            info = json.loads(reply.ok.payload.to_bytes())
        except ValueError:
            continue
        if isinstance(info, dict) and info.get("locators"):
            return [str(x) for x in info["locators"]]
    raise AssertionError("the session's admin space gave no locators")


@contextlib.contextmanager
def listen_port0() -> Iterator[tuple[zenoh.Session, str]]:
    """A peer session on ``tcp/127.0.0.1:0`` and the endpoint it got (closed on exit)."""
    with tempfile.TemporaryDirectory(prefix="mzc-") as directory:
        config_file = Path(directory) / "zenoh.json5"
        config_file.write_text(ADMIN_SPACE_JSON5)
        config = BusConfig(listen=("tcp/127.0.0.1:0",), config_file=str(config_file))
        session = open_session(config)
    try:
        (endpoint,) = bound_endpoints(session)
        assert endpoint.startswith("tcp/127.0.0.1:") and not endpoint.endswith(":0"), endpoint
        yield session, endpoint
    finally:
        session.close()


def env() -> dict[str, str]:
    """Environment for child processes: unbuffered, the repo importable."""
    e = dict(os.environ)
    e["PYTHONUNBUFFERED"] = "1"
    return e


def recv_until(
    sock: socket.socket,
    last: Callable[[bytes], bool],
    *,
    pump: Callable[[], None] | None = None,
    timeout_s: float = 10.0,
) -> list[bytes]:
    """Datagrams received on ``sock`` up to and including the first one ``last`` accepts.

    Calls ``pump`` (an in-process bridge's steps) between reads. AssertionError
    after ``timeout_s`` (a bounded wait for a condition, not a quiet window).
    """
    deadline = wall_s() + timeout_s
    got: list[bytes] = []
    sock.settimeout(0.02)
    while wall_s() < deadline:
        if pump is not None:
            pump()
        try:
            data = sock.recv(65535)
        except TimeoutError:
            continue
        got.append(data)
        if last(data):
            return got
    raise AssertionError(f"the awaited datagram never came; got {len(got)}: {got[:4]}")


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class Proc:
    """A child process whose stdout lines are read on a thread into a queue."""

    def __init__(self, argv: list[str], stdin: bool = True, *, ignore_sigint: bool = False) -> None:
        """``ignore_sigint``: start the child with SIGINT ignored, as a background job of a
        script starts (CI's): only SIGTERM can stop it then."""
        self.argv = argv
        self.p = subprocess.Popen(
            argv,
            stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env(),
            preexec_fn=_ignore_sigint if ignore_sigint else None,
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.stderr_lines: list[str] = []
        threading.Thread(target=self._pump, daemon=True).start()
        threading.Thread(target=self._pump_err, daemon=True).start()

    def _pump(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.lines.put(line.rstrip("\n"))

    def _pump_err(self) -> None:
        assert self.p.stderr is not None
        for line in self.p.stderr:
            self.stderr_lines.append(line)

    def wait_line(self, predicate, timeout_s: float = 20.0) -> str:
        """The first stdout line satisfying ``predicate`` (AssertionError on timeout)."""
        deadline = wall_s() + timeout_s
        while True:
            left = deadline - wall_s()
            if left <= 0:
                raise AssertionError(
                    f"timeout waiting on {self.argv[:3]}; "
                    f"stderr: {''.join(self.stderr_lines)[-2000:]}"
                )
            try:
                line = self.lines.get(timeout=min(left, 0.5))
            except queue.Empty:
                if self.p.poll() is not None and self.lines.empty():
                    raise AssertionError(
                        f"{self.argv[:3]} exited {self.p.returncode}: "
                        f"{''.join(self.stderr_lines)[-2000:]}"
                    ) from None
                continue
            if predicate(line):
                return line

    def send(self, line: str) -> None:
        """Write one line to the child's stdin."""
        assert self.p.stdin is not None
        self.p.stdin.write(line + "\n")
        self.p.stdin.flush()

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """Close stdin, then terminate, then kill; returns the exit code."""
        with contextlib.suppress(Exception):
            if self.p.stdin:
                self.p.stdin.close()
        try:
            return self.p.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.p.terminate()
        try:
            return self.p.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.p.kill()
            return self.p.wait(timeout=timeout_s)


@contextlib.contextmanager
def publisher(fleet: str, *extra: str) -> Iterator[tuple[Proc, str]]:
    """A running synthetic-manager process and the endpoint it listens on (stopped on exit).

    It listens on ``tcp/127.0.0.1:0`` and prints ``ready <endpoint>`` with the port it got.
    """
    proc = Proc([sys.executable, str(PUBLISHER), "--fleet", fleet, *extra])
    try:
        line = proc.wait_line(lambda s: s.startswith("ready "))
        yield proc, line.split(" ", 1)[1]
    finally:
        proc.stop()


def start_publishing(proc: Proc, session, fleet: str) -> None:
    """Tell the synthetic manager to start once ``session``'s subscribers reach it.

    A query answered over the same link proves the subscriber declarations
    sent before it have been processed by the publisher.
    """
    from mavform.supervision.bus import query_json, wait_connected

    assert wait_connected(session, 10.0), "no zenoh connection to the publisher"
    assert query_json(session, f"mavform/{fleet}/config", timeout_s=10.0) is not None
    proc.send("go")
    proc.wait_line(lambda s: s == "publishing")
