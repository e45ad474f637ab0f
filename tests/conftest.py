"""Set-up shared by every test: the Hypothesis profile and the number of workers.

Hypothesis runs derandomised (``derandomize=True``: the examples depend
only on the test, not on a random seed), so a failure in CI is the same
failure on a laptop. The examples database is off, so what one run found
does not change what the next one tries. Select another profile with
``--hypothesis-profile`` (e.g. a random exploration run: register one with
``derandomize=False`` and ``print_blob=True``).

The suite runs on pytest-xdist workers, one per core (``-n auto --dist loadfile``
in ``pyproject.toml``; :func:`pytest_xdist_auto_num_workers`).
"""

from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("mavform", derandomize=True, database=None, print_blob=True)
settings.load_profile("mavform")


MAX_WORKERS = 4
"""Most test files run at once (`-n auto` in pyproject.toml): beyond four, the real-time
flights (ArduPlane SITL, MAVSDK) would share their cores with ever more lockstep runs."""


def pytest_xdist_auto_num_workers(config: object) -> int | None:
    """``-n auto``: one worker per core this process may run on, at most MAX_WORKERS.

    The cores come from the affinity mask (a container's or ``taskset``'s), not the
    machine's count, which pytest-xdist's default (psutil's physical cores) would use.
    ``PYTEST_XDIST_AUTO_NUM_WORKERS`` still wins (pytest-xdist's own rule: None here).
    """
    del config
    if "PYTEST_XDIST_AUTO_NUM_WORKERS" in os.environ:
        return None
    return max(1, min(MAX_WORKERS, len(os.sched_getaffinity(0))))
