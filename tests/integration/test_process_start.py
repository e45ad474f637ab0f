"""The runner's start-up overlap: children start before the manager's heavy imports.

``start_processes(while_starting=...)`` runs the caller's own start-up after
every child is started and before any port line is read, and ``mavform run``
gets as far as starting the vehicles without importing the manager, the laws'
scipy, the link or matplotlib (their imports then overlap the children's).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from mavform.running.processes import RunHandle, start_processes, stop_all

# A child that reports a port at once and then waits to be stopped.
_CHILD = (
    "import sys, time\n"
    "print('listening on 127.0.0.1:%s' % sys.argv[1], flush=True)\n"
    "time.sleep(60)\n"
)


def test_while_starting_runs_after_every_spawn_and_before_the_ports(tmp_path: Path) -> None:
    handle = RunHandle()
    seen: list[tuple[int, list[int], list[bool]]] = []

    def while_starting() -> None:
        procs = handle.processes
        seen.append((len(procs), [p.port for p in procs], [p.popen.pid > 0 for p in procs]))

    commands = [
        ("a", [sys.executable, "-c", _CHILD, "41001"]),
        ("b", [sys.executable, "-c", _CHILD, "41002"]),
    ]
    try:
        procs = start_processes(commands, tmp_path, handle, 30.0, while_starting=while_starting)
    finally:
        stop_all(handle)
    # Called once, with both children started and no port read yet (placeholders).
    assert seen == [(2, [0, 0], [True, True])]
    assert [p.port for p in procs] == [41001, 41002]
    assert all(p.popen.poll() is not None for p in handle.processes)


def test_run_imports_no_manager_before_the_vehicles_start() -> None:
    code = (
        "import sys\n"
        "import mavform.cli.main, mavform.running.runner, mavform.scenario.loader\n"
        "heavy = ['scipy.linalg', 'scipy.spatial', 'matplotlib', 'mavform.running.manager',\n"
        "         'mavform.running.ardupilot_sitl', 'mavform.laws.controller']\n"
        "print(' '.join(m for m in heavy if m in sys.modules))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True
    )
    assert out.stdout.strip() == ""
