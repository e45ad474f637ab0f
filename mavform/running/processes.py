"""The child processes of a run: start them, read the ports they report, stop them.

Every participant (``sim-vehicle``, the traffic source) is started with
``--listen 127.0.0.1:0`` and prints one ``listening on HOST:PORT`` line per
endpoint on its stdout (docs/architecture.md);
:func:`start_processes` starts them all at once (their imports overlap) and
then reads each one's lines against one shared deadline. :func:`stop_all`
terminates, waits (bounded) and kills. Deadlines are wall time, read from
the ``clock`` passed in.
"""

from __future__ import annotations

import os
import re
import select
import subprocess
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from mavform.running.errors import RunError
from mavlayer.channel import CHANNEL_LINE, TRAFFIC_LINE
from mavlayer.clock import SYSTEM_CLOCK, MonotonicClock

_PORT_LINE = re.compile(r"listening on ([0-9.]+):(\d+)")
_CHANNEL_LINE = f" {CHANNEL_LINE} listening on "


@dataclass
class Process:
    """A child process the runner started, with its endpoint(s)."""

    name: str
    popen: subprocess.Popen[str]
    host: str
    port: int
    stderr_path: Path
    endpoints: tuple[tuple[str, int], ...] = ()
    """Every endpoint it reported, in order (one per hosted vehicle); host/port = the first."""
    channel: tuple[str, int] | None = None
    """The host channel's address (``sim-vehicle --channel``), or None."""
    traffic: tuple[str, int] | None = None
    """The traffic source's address when this vehicle host flies it (``--traffic``), or None."""


@dataclass
class RunHandle:
    """What is running now (for tests and for SIGINT handling)."""

    processes: list[Process] = field(default_factory=list)

    @property
    def pids(self) -> list[int]:
        """PIDs of the processes started so far."""
        return [p.popen.pid for p in self.processes]


def host_name(group: Sequence[int]) -> str:
    """The process name (and log file stem) of a host of the vehicles ``group``.

    One vehicle: ``vehicle-<sysid>``; several: ``vehicles-<first>-<last>`` and the
    count, so the name stays short for any fleet (a name listing every sysid of a
    101-vehicle host was longer than a file name may be). Groups are disjoint, so
    no two share a first and last sysid.
    """
    if len(group) == 1:
        return f"vehicle-{group[0]}"
    return f"vehicles-{group[0]}-{group[-1]}-n{len(group)}"


def child_env() -> dict[str, str]:
    """The children's environment: ours, with single-threaded BLAS unless set otherwise.

    The children's matrices are tiny (a few by a few); OpenBLAS's thread pool
    only costs its start (measured: 0.68 -> 0.45 s CPU per sim-vehicle start).
    """
    env = dict(os.environ)
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    return env


def _drain(stream: IO[str]) -> None:
    # Keep the child's stdout pipe from filling up; its lines are not needed.
    for _line in stream:
        pass


def _spawn(name: str, argv: Sequence[str], log_dir: Path) -> tuple[subprocess.Popen[str], Path]:
    stderr_path = log_dir / f"{name}.stderr.log"
    with stderr_path.open("w", encoding="utf-8") as err:
        try:
            popen = subprocess.Popen(
                list(argv),
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=err,
                text=True,
                env=child_env(),
                start_new_session=True,  # Ctrl-C reaches us; we stop the children in order
            )
        except OSError as exc:
            raise RunError(f"cannot start {name}: {exc}") from exc
    return popen, stderr_path


def _read_ports(
    name: str,
    popen: subprocess.Popen[str],
    stderr_path: Path,
    deadline_s: float,
    clock: MonotonicClock,
    count: int = 1,
    channel: bool = False,
    traffic: bool = False,
) -> Process:
    """Read ``count`` "listening on HOST:PORT" lines (bounded by ``deadline_s``).

    With ``traffic`` one more line follows, the hosted traffic source's
    (``traffic listening on HOST:PORT``); with ``channel`` then the host
    channel's (``sim-vehicle channel listening on HOST:PORT``).
    """
    assert popen.stdout is not None
    # Raw reads on the descriptor: several lines may come in one read, and a
    # text wrapper's buffer would hide them from select.
    fd = popen.stdout.fileno()
    endpoints: list[tuple[str, int]] = []
    buffer = b""
    line = ""
    wanted = count + int(traffic) + int(channel)
    while len(endpoints) < wanted and clock.monotonic_s() < deadline_s:
        if b"\n" not in buffer:
            wait_s = max(0.0, deadline_s - clock.monotonic_s())
            readable, _, _ = select.select([fd], [], [], wait_s)
            if not readable:
                continue
            chunk = os.read(fd, 4096)
            if not chunk:
                break  # the child closed stdout (it exited)
            buffer += chunk
            continue
        raw, buffer = buffer.split(b"\n", 1)
        line = raw.decode("utf-8", errors="replace")
        m = _PORT_LINE.search(line)
        k = len(endpoints)
        is_traffic = traffic and k == count
        is_channel = channel and k == count + int(traffic)
        if m is None or is_channel != (_CHANNEL_LINE in line):
            break
        if is_traffic and not line.startswith(TRAFFIC_LINE):
            break
        endpoints.append((m.group(1), int(m.group(2))))
    if len(endpoints) < wanted:
        _stop_one(popen)
        detail = stderr_path.read_text(encoding="utf-8", errors="replace").strip().splitlines()
        hint = detail[-1] if detail else (line.strip() or "no output")
        raise RunError(f"{name} did not report its port: {hint}")
    threading.Thread(target=_drain, args=(popen.stdout,), daemon=True).start()
    channel_address = endpoints.pop() if channel else None
    traffic_address = endpoints.pop() if traffic else None
    host, port = endpoints[0]
    return Process(
        name, popen, host, port, stderr_path, tuple(endpoints), channel_address, traffic_address
    )


def start_processes(
    commands: Sequence[tuple[str, Sequence[str]]],
    log_dir: Path,
    handle: RunHandle,
    timeout_s: float,
    counts: Sequence[int] | None = None,
    *,
    clock: MonotonicClock = SYSTEM_CLOCK,
    while_starting: Callable[[], None] | None = None,
    channels: Sequence[bool] | None = None,
    traffic: Sequence[bool] | None = None,
) -> list[Process]:
    """Start every command at once (their imports overlap), then read each one's port lines.

    ``counts[k]``: how many endpoints command k reports (one per hosted
    vehicle; default 1). Every process started is recorded in ``handle``
    before anything can fail, so the caller's ``stop_all`` reaches all of them.
    ``while_starting()`` (the caller's own start-up, e.g. its imports) runs once
    every command is started and before the ports are read, so it overlaps the
    children's start; the port deadline counts from after it. ``channels[k]``:
    command k also reports a host channel (``sim-vehicle --channel``);
    ``traffic[k]``: it also flies the traffic and reports its port (``--traffic``).
    """
    spawned: list[tuple[str, subprocess.Popen[str], Path]] = []
    for name, argv in commands:
        popen, stderr_path = _spawn(name, argv, log_dir)
        handle.processes.append(Process(name, popen, "", 0, stderr_path))
        spawned.append((name, popen, stderr_path))
    if while_starting is not None:
        while_starting()
    deadline = clock.monotonic_s() + timeout_s
    out: list[Process] = []
    for k, (name, popen, stderr_path) in enumerate(spawned):
        count = 1 if counts is None else counts[k]
        channel = False if channels is None else channels[k]
        flies = False if traffic is None else traffic[k]
        proc = _read_ports(name, popen, stderr_path, deadline, clock, count, channel, flies)
        handle.processes[len(handle.processes) - len(spawned) + k] = proc
        out.append(proc)
    return out


def _stop_one(popen: subprocess.Popen[str], timeout_s: float = 3.0) -> None:
    if popen.poll() is not None:
        return
    popen.terminate()
    try:
        popen.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        popen.kill()
        popen.wait(timeout=timeout_s)


def stop_all(
    handle: RunHandle, timeout_s: float = 3.0, *, clock: MonotonicClock = SYSTEM_CLOCK
) -> None:
    """Terminate every process of ``handle``, wait (bounded), kill what is left.

    All are signalled first and then waited for against one shared deadline
    (``Popen.wait`` returns as soon as the child exits), so the whole stop
    takes as long as the slowest child, at most ``timeout_s`` before kill.
    """
    for p in handle.processes:
        if p.popen.poll() is None:
            p.popen.terminate()
    deadline = clock.monotonic_s() + timeout_s
    for p in handle.processes:
        try:
            p.popen.wait(timeout=max(0.0, deadline - clock.monotonic_s()))
        except subprocess.TimeoutExpired:
            p.popen.kill()
            p.popen.wait(timeout=timeout_s)
        if p.popen.stdout is not None:
            p.popen.stdout.close()
