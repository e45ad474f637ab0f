"""The open-file limit (RLIMIT_NOFILE) a process of many UAVs needs, raised toward its hard limit.

Each UAV holds descriptors: a UDP socket in the manager and in its host, and a
tlog file in the manager. A 250-UAV real-time run opens about 520 in the
manager (measured: 250 sockets, 250 tlogs and 22 more), 130 in each of its two
hosts; a shell's soft limit is often 1024, and 256 on macOS. The soft limit may
be raised by any process up to the hard one, so a run raises it to what it
needs first (its children inherit it), and refuses in one line when even the
hard limit is too low (docs/scale.md, "Descriptors").
"""

from __future__ import annotations

import resource

SPARE_FILES = 64
"""Descriptors beside the UAVs' (outputs, pipes, the bus, libraries); the manager of a
250-UAV run held 22 (24 in lockstep)."""


def open_files_limit() -> tuple[int, int]:
    """(soft, hard) open-file limit of this process; the hard one may be RLIM_INFINITY."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    return soft, hard


def raise_open_files(wanted: int) -> int:
    """Raise the soft open-file limit to ``wanted`` if it is lower (at most to the hard limit).

    Returns the soft limit afterwards; a limit already at ``wanted`` or above is left alone.
    """
    soft, hard = open_files_limit()
    if soft == resource.RLIM_INFINITY or soft >= wanted:
        return soft
    target = wanted if hard == resource.RLIM_INFINITY else min(wanted, hard)
    try:
        resource.setrlimit(resource.RLIMIT_NOFILE, (target, hard))
    except (ValueError, OSError):
        return soft
    return open_files_limit()[0]
