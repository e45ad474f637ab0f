"""Unit tests of mavform.outputs.plots: the three figures are written and bad input is refused."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from mavform.outputs.plots import PLOT_NAMES, PlotError, write_plots


def _rows() -> list[dict[str, object]]:
    rows: list[dict[str, object]] = []
    for i in range(100):
        t = i * 0.5
        for sysid, role in ((1, "leader"), (2, "follower")):
            rows.append(
                {
                    "time_s": t,
                    "sysid": sysid,
                    "role": role,
                    "north_m": 10.0 * t,
                    "east_m": -100.0 * (sysid - 1),
                    "speed_mps": 10.0,
                    "bank_rad": 0.1 * math.sin(t),
                    "e_f_m": None if sysid == 1 else math.exp(-t),
                    "e_l_m": None if sysid == 1 else 0.0,
                }
            )
    return rows


def test_writes_the_three_figures(tmp_path: Path) -> None:
    written = write_plots(
        _rows(),
        tmp_path,
        slots={2: (-100.0, -100.0)},
        obstacle_tracks=[[(500.0, 0.0), (0.0, 0.0)]],
        title="t",
    )
    assert [p.name for p in written] == list(PLOT_NAMES)
    for p in written:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert p.stat().st_size > 5000


def test_refuses_empty_series(tmp_path: Path) -> None:
    with pytest.raises(PlotError):
        write_plots([], tmp_path)
