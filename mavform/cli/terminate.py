"""SIGTERM taken as Ctrl-C: a supervisor's stop leaves a command as an interrupt does.

``kill``, ``systemd``, ``docker stop``, a CI job's timeout and a test's
``Popen.terminate()`` send SIGTERM, whose default action ends the process at
once: ``mavform run`` then left its vehicle processes to their orphan timeout
(30 s) and its traffic source running, and wrote no metrics. With
:func:`raise_on_sigterm` installed, SIGTERM raises :class:`Terminated`, a
:class:`KeyboardInterrupt`, in the main thread, so every path that stops on
Ctrl-C (the runner's ``finally``: every process stopped, what is logged kept)
stops on it too. A process started with SIGINT ignored (a background job of a
script) still stops on SIGTERM.
"""

from __future__ import annotations

import signal
import threading
from types import FrameType

EXIT_TERMINATED = 128 + signal.SIGTERM
"""The exit code of a command ended by SIGTERM (143, as the shell reports it)."""


class Terminated(KeyboardInterrupt):
    """SIGTERM arrived (raised by the handler :func:`raise_on_sigterm` installs)."""


def _raise(signum: int, frame: FrameType | None) -> None:
    raise Terminated(f"signal {signum}")


def raise_on_sigterm() -> bool:
    """Install the SIGTERM handler (main thread only); returns whether it was installed."""
    if threading.current_thread() is not threading.main_thread():
        return False
    signal.signal(signal.SIGTERM, _raise)
    return True


def interrupted(exc: KeyboardInterrupt) -> tuple[str, int]:
    """What to say and the exit code for an interrupt: ``interrupted`` 130, ``terminated`` 143."""
    if isinstance(exc, Terminated):
        return "terminated", EXIT_TERMINATED
    return "interrupted", 130


__all__ = ["EXIT_TERMINATED", "Terminated", "interrupted", "raise_on_sigterm"]
