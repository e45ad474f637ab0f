"""Helpers shared by the bus, watch and bridge integration tests (processes, ports)."""

from __future__ import annotations

import contextlib
import os
import queue
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

HERE = Path(__file__).resolve().parent
PUBLISHER = HERE / "bus_publisher.py"
KEY = bytes(range(1, 33))


def free_tcp_port() -> int:
    """A TCP port free on 127.0.0.1 right now (never 7447)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def env() -> dict[str, str]:
    """Environment for child processes: unbuffered, the repo importable."""
    e = dict(os.environ)
    e["PYTHONUNBUFFERED"] = "1"
    return e


class Proc:
    """A child process whose stdout lines are read on a thread into a queue."""

    def __init__(self, argv: list[str], stdin: bool = True) -> None:
        self.argv = argv
        self.p = subprocess.Popen(
            argv,
            stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env(),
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
        import time

        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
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
def publisher(port: int, fleet: str, *extra: str) -> Iterator[Proc]:
    """A running synthetic-manager process on ``port`` (stopped on exit)."""
    proc = Proc([sys.executable, str(PUBLISHER), "--port", str(port), "--fleet", fleet, *extra])
    try:
        proc.wait_line(lambda s: s == "ready")
        yield proc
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
