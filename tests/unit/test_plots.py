"""Unit tests of mavform.outputs.plots: the three figures are written and bad input is refused."""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import numpy as np
import pytest

from mavform.outputs import plots
from mavform.outputs.plots import (
    PLOT_NAMES,
    PlotError,
    nearest_separation_m,
    worst_followers,
    write_plots,
)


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


def _fleet_rows(n_followers: int) -> list[dict[str, object]]:
    rows: list[dict[str, object]] = []
    for i in range(40):
        t = i * 0.5
        for sysid in range(1, n_followers + 2):
            follower = sysid > 1
            rows.append(
                {
                    "time_s": t,
                    "sysid": sysid,
                    "role": "follower" if follower else "leader",
                    "north_m": 10.0 * t - 120.0 * (sysid - 1),
                    "east_m": 0.0,
                    "speed_mps": 10.0,
                    "bank_rad": 0.0,
                    # follower sysid k ends with an error of k metres: the worst are the last
                    "e_f_m": float(sysid) if follower else None,
                    "e_l_m": 0.0 if follower else None,
                }
            )
    return rows


def test_a_big_fleet_gets_distribution_figures_naming_the_worst(tmp_path: Path) -> None:
    written = write_plots(_fleet_rows(30), tmp_path, d_min_m=50.0, title="fleet")
    assert [p.name for p in written] == list(PLOT_NAMES)
    for p in written:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_worst_followers_and_nearest_separation() -> None:
    times = np.array([0.0, 1.0, 2.0])
    error = np.array([[9.0, 1.0, 5.0], [9.0, 1.0, 5.0], [0.0, 3.0, 7.0]])
    assert worst_followers(times, error, [2, 3, 4], k=2) == [4, 3]
    north = np.array([[0.0, 100.0, 300.0]])
    east = np.zeros((1, 3))
    assert nearest_separation_m(north, east).tolist() == [[100.0, 100.0, 200.0]]


def _write(tmp_path: Path, name: str, rows: list[dict[str, object]]) -> list[Path]:
    out = tmp_path / name
    out.mkdir()
    return write_plots(rows, out, slots={2: (-100.0, -100.0)}, title="t")


@pytest.mark.parametrize("n_followers", [1, 20])
def test_figures_saved_by_children_are_the_same_bytes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, n_followers: int
) -> None:
    # Each figure after the first is saved by a forked child; without fork this process
    # saves them all. Both give the same files, in the same order.
    rows = _rows() if n_followers == 1 else _fleet_rows(n_followers)
    forked = _write(tmp_path, "forked", rows)
    original = plots.save_figures
    monkeypatch.setattr(plots, "save_figures", lambda pending: original(pending, fork=False))
    alone = _write(tmp_path, "alone", rows)
    assert [p.name for p in forked] == [p.name for p in alone] == list(PLOT_NAMES)
    for a, b in zip(forked, alone, strict=True):
        assert a.read_bytes() == b.read_bytes()


def test_a_child_that_cannot_save_raises_its_plot_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The last figure goes to a directory that does not exist: its child fails, and the
    # parent raises that child's PlotError with the path in it.
    original = plots._save

    def save(fig: object, path: Path) -> Path:
        if path.name == PLOT_NAMES[-1]:
            path = tmp_path / "missing" / path.name
        return original(fig, path)  # type: ignore[arg-type]

    monkeypatch.setattr(plots, "_save", save)
    with pytest.raises(PlotError, match="missing"):
        _write(tmp_path, "out", _rows())


def test_a_child_past_its_deadline_is_killed_and_its_figure_saved_here(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    parent = os.getpid()
    original = plots._save
    children: list[int] = []

    def save(fig: object, path: Path) -> Path:
        if os.getpid() != parent:
            time.sleep(30.0)  # a stuck child (killed long before this ends)
        return original(fig, path)  # type: ignore[arg-type]

    real_fork = os.fork

    def fork() -> int:
        pid = real_fork()
        if pid:
            children.append(pid)
        return pid

    monkeypatch.setattr(plots, "_save", save)
    monkeypatch.setattr(plots, "CHILD_DEADLINE_S", 0.2)
    monkeypatch.setattr(os, "fork", fork)
    written = _write(tmp_path, "out", _rows())
    assert [p.name for p in written] == list(PLOT_NAMES)
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in written)
    assert len(children) == len(PLOT_NAMES) - 1
    for pid in children:  # reaped by the parent: no such child any more
        with pytest.raises(ChildProcessError):
            os.waitpid(pid, os.WNOHANG)


def test_a_child_reaped_elsewhere_is_judged_by_its_pipe(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Another reaper (a SIGCHLD handler, waitpid(-1)) took the child's status first: the
    # closed pipe without a message still says it saved, and the run goes on.
    real_waitpid = os.waitpid

    def waitpid(pid: int, options: int) -> tuple[int, int]:
        real_waitpid(pid, options)
        raise ChildProcessError(10, "No child processes")

    monkeypatch.setattr(os, "waitpid", waitpid)
    written = _write(tmp_path, "out", _rows())
    assert [p.name for p in written] == list(PLOT_NAMES)
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in written)
