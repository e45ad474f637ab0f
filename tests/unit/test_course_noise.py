"""tools/course_noise.py on a hand-made timeseries.csv: it finds the course noise put in."""

from __future__ import annotations

import math
import random
from pathlib import Path

import pytest

from mavform.outputs.files import TIMESERIES_COLUMNS, format_row
from tools.course_noise import analyse, main

SD_RAD = 3e-4


def _write(path: Path) -> None:
    """A leader flying north with SD_RAD of course noise, followers at 200 m and 2 km
    beside it whose lateral error is that noise times their distance."""
    rng = random.Random(7)
    lines = [",".join(TIMESERIES_COLUMNS) + "\n"]
    for k in range(201):
        t = k * 0.05
        noise = rng.gauss(0.0, SD_RAD)
        for sysid, east_m in ((1, 0.0), (2, 200.0), (3, 2000.0)):
            leader = sysid == 1
            row = {name: 0.0 for name in TIMESERIES_COLUMNS}
            row.update(
                time_s=round(t, 3),
                sysid=sysid,
                role="leader" if leader else "follower",
                north_m=10.0 * t,
                east_m=east_m,
                heading_rad=noise if leader else 0.0,
                e_f_m=None if leader else 0.0,
                e_l_m=None if leader else east_m * noise,
                fault="",
                mode="OFFBOARD",
            )
            for name in ("v_star_mps", "omega_star_rps", "v_v_mps", "omega_v_rps"):
                row[name] = None if leader else 0.0
            row["avoiding"] = row["armed"] = row["link_ok"] = 0
            lines.append(format_row([row[c] for c in TIMESERIES_COLUMNS]))
    path.write_text("".join(lines), encoding="ascii")


def test_the_course_noise_and_its_spread_by_distance_are_found(tmp_path: Path) -> None:
    _write(tmp_path / "timeseries.csv")
    out = analyse(tmp_path, window_s=10.0)
    assert math.isclose(out["leader_course_residual_sd_mrad"], SD_RAD * 1e3, rel_tol=0.15)
    far = next(f for f in out["followers"] if f["sysid"] == 3)
    near = next(f for f in out["followers"] if f["sysid"] == 2)
    assert math.isclose(far["e_l_sd_m"] / near["e_l_sd_m"], 10.0, rel_tol=1e-6)
    assert math.isclose(out["e_l_sd_per_distance_mrad"], SD_RAD * 1e3, rel_tol=0.15)


def test_a_directory_without_a_run_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main([str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no timeseries.csv" in err[0]
