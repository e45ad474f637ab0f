"""Every bundled scenario still gives its recorded lockstep bytes (tools/golden.py).

The hashes in tests/data/golden-lockstep.json were recorded at the commit
before the restructuring of issue 8 and are re-recorded only for a deliberate
change of behaviour. A refactoring that moves a single bit of a time series,
a tlog or an event log fails here. The file holds hashes per platform (numpy,
scipy, jsbsim, the CPU's SIMD kernels: the bytes differ between AVX-512 and
AVX2 machines); on a platform it holds none for, the test checks instead that
two runs of each scenario agree byte for byte, and warns.
Entries ``NAME@paper`` fly NAME with ``--avoidance-law paper``: they keep the bytes
every scenario gave before the protected law became the default.

The runs are real ``mavform run --lockstep`` processes, flown two at a time
(one per core, at most two) by a module fixture before the first check: in
lockstep a run's manager and vehicles work in series, so a second run fills
the other core, and lockstep bytes do not depend on timing (which is what
this test checks). Each parameter still checks, and fails, on its own run.
"""

from __future__ import annotations

import os
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from mavform.scenario.loader import list_bundled
from tools.golden import fingerprint, hashes_for, load_golden, run_bundled

PLATFORMS = load_golden()
HASHES = hashes_for(PLATFORMS, fingerprint())
"""This platform's recorded hashes (empty on a platform none were recorded on)."""


PAPER_LAW_SCENARIOS = ("paper-s1", "paper-s2", "threat-obstacle", "threat-fault")
"""The scenarios whose ``@paper`` bytes the suite checks: the paper's own and its two threats
on the paper's airframe (``python tools/golden.py`` checks every ``@paper`` entry; the
others add about a minute to the suite for the same code path)."""
PAPER_LAW = sorted(
    {
        k
        for entry in PLATFORMS
        for k in entry["scenarios"]
        if k.endswith("@paper") and k[: -len("@paper")] in PAPER_LAW_SCENARIOS
    }
)
"""``NAME@paper``: NAME under ``--avoidance-law paper``, the bytes recorded before the
protected law became the default (the paper's law flies the old code path)."""


TEST_NAME = "test_bundled_scenario_gives_its_recorded_bytes"
PARALLEL_RUNS = max(1, min(2, os.cpu_count() or 1))
"""Golden runs in flight at once."""


def _extra(name: str) -> tuple[str, ...]:
    _, _, law = name.partition("@")
    return ("--avoidance-law", law) if law else ()


def _fly(name: str, out: Path) -> dict[str, str] | Exception:
    try:
        return run_bundled(name.partition("@")[0], out, _extra(name))
    except Exception as exc:  # handed to the parameter's own check
        return exc


@pytest.fixture(scope="module")
def golden_runs(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> dict[str, dict[str, str] | Exception]:
    """The hashes of every selected parameter's run, flown PARALLEL_RUNS at a time."""
    names = [
        item.callspec.params["name"]
        for item in request.session.items
        if getattr(item, "originalname", None) == TEST_NAME and hasattr(item, "callspec")
    ]
    root = tmp_path_factory.mktemp("golden")
    outs = [root / name.replace("@", "-") for name in names]
    with ThreadPoolExecutor(max_workers=PARALLEL_RUNS) as pool:
        return dict(zip(names, pool.map(_fly, names, outs), strict=True))


@pytest.mark.slow
@pytest.mark.timeout(1200)  # the first parameter waits for the fixture's runs
@pytest.mark.parametrize("name", list_bundled() + PAPER_LAW)
def test_bundled_scenario_gives_its_recorded_bytes(
    name: str, golden_runs: dict[str, dict[str, str] | Exception], tmp_path: Path
) -> None:
    scenario = name.partition("@")[0]
    extra = _extra(name)
    got = golden_runs[name]
    if isinstance(got, Exception):
        raise got
    assert set(got) >= {"timeseries.csv", "events.jsonl", "vehicle-1.tlog"}
    if name in HASHES:
        assert got == HASHES[name]
    else:
        recorded_on = [entry["fingerprint"] for entry in PLATFORMS if name in entry["scenarios"]]
        warnings.warn(
            f"{name}: golden hashes were recorded on {recorded_on}, this is {fingerprint()}: "
            "checking rerun identity instead",
            stacklevel=1,
        )
        assert run_bundled(scenario, tmp_path / "b", extra) == got
