"""Every bundled scenario still gives its recorded lockstep bytes (tools/golden.py).

The hashes in tests/data/golden-lockstep.json were recorded at the commit
before the restructuring of issue 8 and are re-recorded only for a deliberate
change of behaviour. A refactoring that moves a single bit of a time series,
a tlog or an event log fails here. On a platform other than the recording one
(another numpy, another CPU's SIMD kernels) the bytes are not comparable, and
the test checks instead that two runs of each scenario agree byte for byte.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest

from mavform.scenario.loader import list_bundled
from tools.golden import fingerprint, load_golden, run_bundled

GOLDEN = load_golden()
SAME_PLATFORM = GOLDEN["fingerprint"] == fingerprint()


@pytest.mark.slow
@pytest.mark.parametrize("name", list_bundled())
def test_bundled_scenario_gives_its_recorded_bytes(name: str, tmp_path: Path) -> None:
    got = run_bundled(name, tmp_path / "a")
    assert set(got) >= {"timeseries.csv", "events.jsonl", "vehicle-1.tlog"}
    if SAME_PLATFORM:
        assert got == GOLDEN["scenarios"][name]
    else:
        warnings.warn(
            f"golden hashes were recorded on {GOLDEN['fingerprint']}, this is {fingerprint()}: "
            "checking rerun identity instead",
            stacklevel=1,
        )
        assert run_bundled(name, tmp_path / "b") == got
