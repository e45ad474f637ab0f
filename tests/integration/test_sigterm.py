"""SIGTERM ends the bus commands as Ctrl-C does: their session closed, exit 0, no traceback.

``kill``, systemd, ``docker stop`` and a CI job's timeout send SIGTERM; a
background job of a script (how CI runs) starts with SIGINT ignored, so
SIGTERM is the only stop that reaches it. Before ``mavform`` took SIGTERM
for every command, ``router``, ``bridge`` and ``watch`` died of it at once
(exit -15), and ``web`` did too after uvicorn's graceful shutdown (uvicorn
re-raises the signal it caught with the default handler back). ``run``,
``demo`` and ``campaign`` are tested where their processes are
(test_run.py, test_campaign_dask.py), ``watch`` in a terminal (test_watch.py).
"""

from __future__ import annotations

import signal
import sys
from collections.abc import Callable, Iterator

import pytest

from tests.integration.bus_support import Proc, unix_endpoint

STOP_S = 15.0
"""Bounded wait for a command to end after SIGTERM (it takes well under a second)."""


@pytest.fixture(scope="module")
def router() -> Iterator[str]:
    """A ``mavform router`` on a fresh Unix socket endpoint: the others connect to it."""
    with unix_endpoint() as endpoint:
        proc = Proc([sys.executable, "-m", "mavform.cli", "router", "--listen", endpoint])
        try:
            proc.wait_line(lambda s: s.startswith("mavform router listening"))
            yield endpoint
        finally:
            proc.p.send_signal(signal.SIGTERM)
            proc.stop()


def _mavform(*args: str) -> list[str]:
    return [sys.executable, "-m", "mavform.cli", *args]


COMMANDS: dict[str, tuple[Callable[[str], list[str]], Callable[[str], bool]]] = {
    "router": (
        lambda _ep: _mavform("router", "--listen", "tcp/127.0.0.1:0"),
        lambda s: s.startswith("mavform router listening"),
    ),
    "bridge": (
        lambda ep: _mavform("bridge", "--fleet", "t", "--udp", "127.0.0.1:0", "--connect", ep),
        lambda s: s.startswith("mavform bridge t: udp on"),
    ),
    "web": (
        lambda ep: _mavform("web", "--listen", "127.0.0.1:0", "--connect", ep),
        lambda s: s.startswith("mavform web: http://"),
    ),
}


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_sigterm_stops_a_bus_command_as_ctrl_c_does(router: str, name: str) -> None:
    argv, ready = COMMANDS[name]
    proc = Proc(argv(router), stdin=False, ignore_sigint=True)
    try:
        proc.wait_line(ready)
        proc.p.send_signal(signal.SIGTERM)
        rc = proc.p.wait(timeout=STOP_S)
    finally:
        proc.stop()
    err = "".join(proc.stderr_lines)
    assert rc == 0, f"{name} exited {rc}: {err[-1000:]}"
    assert "Traceback" not in err
