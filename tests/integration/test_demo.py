"""Integration: `mavform demo` as a user runs it, a real process end to end."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path


def test_demo_flies_both_paper_scenarios_and_compares(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "mavform.cli", "demo", "--no-bus", "--runs", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=240,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert "Differences and their causes:" in out
    # one table line and one cause line per figure compared
    assert out.count("\n- ") >= 7, out
    for name in ("paper-s1", "paper-s2"):
        (run_dir,) = tmp_path.glob(f"{name}-*")
        metrics = json.loads((run_dir / "metrics.json").read_text())
        assert metrics["scenario"] == name
        assert metrics["min_separation_m"]["uav_uav"] >= 50.0
        for png in ("trajectory.png", "distances.png", "speed_bank.png"):
            assert (run_dir / png).stat().st_size > 10_000
    # the causes quote measured figures (the 20 m/s variant's avoidance start time)
    assert "in-process" in out and "starts at" in out
