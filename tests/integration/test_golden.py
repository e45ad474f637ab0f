"""Every bundled scenario still gives its recorded lockstep bytes (tools/golden.py).

The hashes in tests/data/golden-lockstep.json were recorded at the commit
before the restructuring of issue 8 and are re-recorded only for a deliberate
change of behaviour. A refactoring that moves a single bit of a time series,
a tlog or an event log fails here. On a platform other than the recording one
(another numpy, another CPU's SIMD kernels) the bytes are not comparable, and
the test checks instead that two runs of each scenario agree byte for byte.
Entries ``NAME@paper`` fly NAME with ``--avoidance-law paper``: they keep the bytes
every scenario gave before the protected law became the default.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest

from mavform.scenario.loader import list_bundled
from tools.golden import fingerprint, load_golden, run_bundled

GOLDEN = load_golden()
SAME_PLATFORM = GOLDEN["fingerprint"] == fingerprint()


PAPER_LAW_SCENARIOS = ("paper-s1", "paper-s2", "threat-obstacle", "threat-fault")
"""The scenarios whose ``@paper`` bytes the suite checks: the paper's own and its two threats
on the paper's airframe (``python tools/golden.py`` checks every ``@paper`` entry; the
others add about a minute to the suite for the same code path)."""
PAPER_LAW = sorted(
    k
    for k in GOLDEN["scenarios"]
    if k.endswith("@paper") and k[: -len("@paper")] in PAPER_LAW_SCENARIOS
)
"""``NAME@paper``: NAME under ``--avoidance-law paper``, the bytes recorded before the
protected law became the default (the paper's law flies the old code path)."""


@pytest.mark.slow
@pytest.mark.parametrize("name", list_bundled() + PAPER_LAW)
def test_bundled_scenario_gives_its_recorded_bytes(name: str, tmp_path: Path) -> None:
    scenario, _, law = name.partition("@")
    extra = ("--avoidance-law", law) if law else ()
    got = run_bundled(scenario, tmp_path / "a", extra)
    assert set(got) >= {"timeseries.csv", "events.jsonl", "vehicle-1.tlog"}
    if SAME_PLATFORM:
        assert got == GOLDEN["scenarios"][name]
    else:
        warnings.warn(
            f"golden hashes were recorded on {GOLDEN['fingerprint']}, this is {fingerprint()}: "
            "checking rerun identity instead",
            stacklevel=1,
        )
        assert run_bundled(scenario, tmp_path / "b", extra) == got
