"""The open-file limit raised toward the hard limit (:mod:`mavlayer.open_files`), in a child.

The child lowers its own limits first (soft 100, hard 400), so the figures do not
depend on the shell's; the test process's limits are never touched.
"""

from __future__ import annotations

import json
import subprocess
import sys

CHILD = """
import json, resource, sys
from mavlayer.open_files import open_files_limit, raise_open_files
resource.setrlimit(resource.RLIMIT_NOFILE, (100, 400))
out = [raise_open_files(50), raise_open_files(300), raise_open_files(1000), open_files_limit()]
print(json.dumps(out))
"""


def test_the_soft_limit_rises_to_what_is_wanted_and_stops_at_the_hard_one() -> None:
    proc = subprocess.run(
        [sys.executable, "-c", CHILD], capture_output=True, text=True, timeout=60, check=False
    )
    assert proc.returncode == 0, proc.stderr
    below, raised, capped, final = json.loads(proc.stdout)
    assert below == 100  # enough already: left alone
    assert raised == 300
    assert capped == 400 and final == [400, 400]
