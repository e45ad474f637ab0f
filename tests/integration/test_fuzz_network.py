"""tools.fuzz, socket share: the manager link and the traffic source over loopback, the CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tools import fuzz
from tools.fuzz.link_target import LinkTarget

ROOT = Path(__file__).resolve().parents[2]
SHARE = 2000


@pytest.mark.parametrize("name", ["link", "traffic"])
def test_bounded_share_survives(name: str) -> None:
    share = SHARE if name == "link" else SHARE // 2  # traffic is the slow one
    report = fuzz.run_target(name, share, seed=1)
    assert report.inputs == share
    assert report.crashes == 0, report.failures
    assert report.hangs == 0, report.failures
    assert report.invariant_failures == 0, report.failures
    assert report.accepted > share // 5
    assert report.rejected > share // 5


def test_link_keeps_a_finite_state_under_fuzz() -> None:
    target = LinkTarget()
    try:
        gen = fuzz.Generator(2, 5, target.profile, 1)
        for _ in range(1500):
            target.feed(gen.next()[1])
            assert target.check() is None
        # plenty of valid telemetry got through, and some of it was refused
        assert target.link.counters.rx_messages > 100
        assert target.link.counters.rx_bad > 100
    finally:
        target.close()


def test_traffic_survives_hostile_clock() -> None:
    """Step requests hours ahead are refused; the source's clock budget holds (no wall limit)."""
    report = fuzz.run_target("traffic", 10, seed=0, clock_probe=True)
    assert report.inputs == 10
    assert report.crashes == 0 and report.hangs == 0, report.failures
    assert report.invariant_failures == 0, report.failures
    assert report.rejected > 0


def test_cli_writes_results(tmp_path: Path) -> None:
    out = tmp_path / "fuzz.json"
    cmd = [sys.executable, "-m", "tools.fuzz", "--target", "codec"]
    proc = subprocess.run(
        [*cmd, "--count", "300", "--seed", "4", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr
    result = json.loads(out.read_text())
    assert result["targets"]["codec"]["inputs"] == 300
    assert result["crashes"] == 0 and result["missing"] == {}
    assert "codec" in proc.stdout
