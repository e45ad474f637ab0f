"""A Dask scheduler and workers as separate processes on loopback, for the campaign tests.

:class:`DaskProcesses` starts ``python -m dask scheduler --host 127.0.0.1
--port 0 --no-dashboard --dashboard-address 127.0.0.1:0 --scheduler-file F``
and reads the address back from F (bounded wait), then ``python -m dask
worker ADDRESS --nthreads 1`` processes; :meth:`DaskProcesses.stop` ends
every one of them (terminate, bounded wait, kill), also when a test fails.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

from mavlayer.clock import wall_s

START_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 10.0


def wait_for(condition: object, timeout_s: float, what: str, poll_s: float = 0.05) -> None:
    """Wait until ``condition()`` holds (polling, bounded); AssertionError naming ``what``."""
    import time

    deadline = wall_s() + timeout_s
    while not condition():  # type: ignore[operator]
        if wall_s() > deadline:
            raise AssertionError(f"{what}: not within {timeout_s} s")
        time.sleep(poll_s)  # a poll interval while waiting on a condition, not a fixed wait


class DaskProcesses:
    """A scheduler and its workers, each its own process (see the module docstring)."""

    def __init__(self, work_dir: Path) -> None:
        self.work_dir = work_dir
        self.procs: list[subprocess.Popen[bytes]] = []
        self.workers: dict[str, subprocess.Popen[bytes]] = {}
        self.address = ""
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.env = env
        scheduler_file = work_dir / "scheduler.json"
        self.scheduler = self._start(
            "scheduler",
            [
                "scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--no-dashboard",
                "--dashboard-address",
                "127.0.0.1:0",
                "--scheduler-file",
                str(scheduler_file),
            ],
        )

        def ready() -> bool:
            if self.scheduler.poll() is not None:
                raise AssertionError(f"dask scheduler exited: {self._log('scheduler')}")
            try:
                self.address = json.loads(scheduler_file.read_text())["address"]
            except (OSError, ValueError, KeyError):
                return False
            return self.address.startswith("tcp://127.0.0.1:")

        wait_for(ready, START_TIMEOUT_S, "dask scheduler address")

    def _log(self, name: str) -> str:
        path = self.work_dir / f"{name}.log"
        return path.read_text(errors="replace")[-2000:] if path.exists() else ""

    def _start(self, name: str, args: list[str]) -> subprocess.Popen[bytes]:
        log = (self.work_dir / f"{name}.log").open("wb")
        proc = subprocess.Popen(
            [sys.executable, "-m", "dask", *args],
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            env=self.env,
            cwd=self.work_dir,
        )
        log.close()
        self.procs.append(proc)
        return proc

    def add_worker(self, name: str, *, nanny: bool = True) -> subprocess.Popen[bytes]:
        """Start ``dask worker ADDRESS --nthreads 1`` (``nanny=False``: the pid is the worker)."""
        args = ["worker", self.address, "--nthreads", "1", "--name", name, "--host", "127.0.0.1"]
        args += ["--no-dashboard", "--local-directory", str(self.work_dir / f"scratch-{name}")]
        if not nanny:
            args.append("--no-nanny")
        proc = self._start(f"worker-{name}", args)
        self.workers[name] = proc
        return proc

    def kill_worker(self, name: str) -> None:
        """``kill -9`` one worker."""
        proc = self.workers[name]
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=STOP_TIMEOUT_S)

    def stop(self) -> None:
        """Stop every process started (workers first, then the scheduler)."""
        for proc in reversed(self.procs):
            if proc.poll() is None:
                proc.terminate()
        for proc in reversed(self.procs):
            try:
                proc.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=STOP_TIMEOUT_S)
