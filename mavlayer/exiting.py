"""Leaving a finished command at once: :func:`exit_now`, without the interpreter's teardown.

When a command's ``main`` has returned, everything it wrote is closed (run
outputs, tlogs, sockets, the bus session, the vehicle processes reaped). What
is left for the interpreter is its finalization: clearing the modules a run
imported (numpy, scipy, matplotlib, pyproj, pymavlink: about 900), which
measured 0.14-0.23 s at the end of every ``mavform run`` and in every
``sim-vehicle`` host a run stops (its stop waits for that). :func:`exit_now`
flushes the logging handlers and the standard streams, then ends the process
with ``os._exit``. Only the console entry points call it; ``main`` itself
returns, so tests and embedders that call it keep a normal interpreter.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
from typing import NoReturn


def exit_now(code: int) -> NoReturn:
    """Flush logging, stdout and stderr, then exit with ``code`` (no finalization)."""
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):  # a closed pipe: nothing more to say
            stream.flush()
    os._exit(code)


__all__ = ["exit_now"]
