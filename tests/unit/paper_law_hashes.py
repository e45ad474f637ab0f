"""The paper law's in-process time series, hashed: shared by the test and its recorder.

Run as a script under the code to record (``python tests/unit/paper_law_hashes.py``)
it prints the JSON of tests/data/paper-law-inprocess.json.
"""

from __future__ import annotations

import hashlib
import json
import sys
from typing import Any

from mavform.outputs.files import TIMESERIES_COLUMNS, format_row
from mavform.running.inprocess import run_inprocess
from mavform.scenario.loader import load_scenario

CASES = (
    ("paper-s1", "fleet"),
    ("paper-s2", "unicycle"),
    ("threat-fault", "unicycle"),
    ("threat-obstacle", "fleet"),
    ("threat-obstacle", "unicycle"),
)
"""(bundled scenario, vehicle model) pairs whose paper-law rows are hashed."""


def rows_hash(name: str, vehicles: str, law: str | None) -> str:
    """SHA-256 of the in-process rows, formatted as timeseries.csv lines (paper columns)."""
    kw: dict[str, Any] = {} if law is None else {"law": law}
    result = run_inprocess(load_scenario(name), vehicles=vehicles, **kw)  # type: ignore[arg-type]
    h = hashlib.sha256()
    for row in result.rows:
        h.update(format_row([getattr(row, c) for c in TIMESERIES_COLUMNS]).encode("ascii"))
    return h.hexdigest()


if __name__ == "__main__":
    sys.path.insert(0, ".")
    from tools.golden import fingerprint

    law = sys.argv[1] if len(sys.argv) > 1 else None
    print(
        json.dumps(
            {
                "fingerprint": fingerprint(),
                "hashes": {f"{n}/{v}": rows_hash(n, v, law) for n, v in CASES},
            },
            indent=2,
        )
    )
