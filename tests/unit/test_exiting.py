"""The console programs leave at once (mavlayer.exiting.exit_now) and lose nothing on the way.

``exit_now`` skips the interpreter's finalization, so what is still buffered
must be flushed first: a line printed to a pipe without a newline, a logging
handler's file. These run real interpreters and read what reached the pipe and
the file (a buffering handler); without the flushes the assertions fail
(checked: without them stdout came back empty, and the log without its line).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

SCRIPT = """
import logging, logging.handlers, sys
from mavlayer.exiting import exit_now
buffered = logging.handlers.MemoryHandler(1000, target=logging.FileHandler(sys.argv[1]))
logging.getLogger().addHandler(buffered)
logging.getLogger().setLevel(logging.INFO)
logging.getLogger("t").info("logged before the exit")
print("printed, no newline", end="")
print("to stderr", end="", file=sys.stderr)
exit_now(3)
"""


def test_exit_now_flushes_the_streams_and_the_log_and_keeps_the_code(tmp_path: Path) -> None:
    log = tmp_path / "run.log"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}  # pipes buffer
    done = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(log)],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert done.stdout == "printed, no newline"
    assert done.stderr == "to stderr"
    assert done.returncode == 3
    assert "logged before the exit" in log.read_text()


def test_the_programs_exit_with_mains_code(tmp_path: Path) -> None:
    bad = subprocess.run(
        [sys.executable, "-m", "mavform", "run", "nosuch.toml", "--no-bus"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode == 2 and bad.stderr.startswith("mavform: error: nosuch.toml"), bad
    usage = subprocess.run(
        [sys.executable, "-m", "sim_vehicle.cli", "--vehicle=x"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert usage.returncode == 2 and usage.stderr.startswith("sim-vehicle: error:"), usage
    scenario = subprocess.run(
        [sys.executable, "-m", "mavform", "scenario", "new", "vee", "-n", "2"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert scenario.returncode == 0, scenario
    assert scenario.stdout.rstrip().endswith("]") or "[[follower]]" in scenario.stdout
