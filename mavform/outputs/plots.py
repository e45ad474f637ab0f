"""The paper's figures from a run's time series (matplotlib, Agg backend).

- ``trajectory.png``: the vehicles' ground tracks and the obstacles' (figs 4, 7);
- ``distances.png``: forward and lateral distance of each follower to its
  leader over time, d_f = e_f + d_f^d and d_l = e_l + d_l^d (eq 2; figs 5, 8);
- ``speed_bank.png``: speed and bank angle of every vehicle (figs 6, 9).
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

from mavlayer.errors import MavformError

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # the backend is chosen above, before this import

PLOT_NAMES = ("trajectory.png", "distances.png", "speed_bank.png")
"""The files :func:`write_plots` produces."""


class PlotError(MavformError):
    """A plot could not be drawn or saved."""


Row = Mapping[str, object]


def _series(rows: Sequence[Row]) -> dict[int, dict[str, list[float]]]:
    by_sysid: dict[int, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for row in rows:
        sysid = int(row["sysid"])  # type: ignore[call-overload]
        s = by_sysid[sysid]
        for key, value in row.items():
            if isinstance(value, float | int) and not isinstance(value, bool):
                s[key].append(float(value))
            elif value is None:
                s[key].append(math.nan)
        s["_role_follower"].append(1.0 if row.get("role") == "follower" else 0.0)
    return by_sysid


def _labels(series: Mapping[int, Mapping[str, list[float]]]) -> dict[int, str]:
    """The paper's names: "Leader", "Follower-1", "Follower-2", ... (followers in sysid order)."""
    labels: dict[int, str] = {}
    k = 0
    for sysid in sorted(series):
        if any(series[sysid]["_role_follower"]):
            k += 1
            labels[sysid] = f"Follower-{k} (sysid {sysid})"
        else:
            labels[sysid] = f"Leader (sysid {sysid})"
    return labels


def write_plots(
    rows: Sequence[Row],
    out_dir: Path,
    *,
    slots: Mapping[int, tuple[float, float]] | None = None,
    obstacle_tracks: Sequence[Sequence[tuple[float, float]]] = (),
    title: str = "",
) -> list[Path]:
    """Draw the three figures into ``out_dir``; returns the files written.

    ``slots`` maps follower sysid -> (d_f^d, d_l^d) to plot distances rather
    than errors; ``obstacle_tracks`` are (north_m, east_m) polylines.
    """
    if not rows:
        raise PlotError("no time series rows to plot")
    data = _series(rows)
    labels = _labels(data)
    slots = slots or {}
    written: list[Path] = []
    try:
        fig, ax = plt.subplots(figsize=(7, 6))
        for sysid, s in sorted(data.items()):
            ax.plot(s["east_m"], s["north_m"], label=labels[sysid], linewidth=1.2)
        for k, track in enumerate(obstacle_tracks):
            if track:
                ax.plot(
                    [p[1] for p in track],
                    [p[0] for p in track],
                    "k--",
                    linewidth=1.0,
                    label="obstacle" if k == 0 else None,
                )
        ax.set_xlabel("east (m)")
        ax.set_ylabel("north (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best")
        ax.set_title(f"{title} trajectories".strip())
        written.append(_save(fig, out_dir / "trajectory.png"))

        fig, (ax_f, ax_l) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        for sysid, s in sorted(data.items()):
            if not any(s["_role_follower"]):
                continue
            fwd, lat = slots.get(sysid, (0.0, 0.0))
            ax_f.plot(s["time_s"], [e + fwd for e in s["e_f_m"]], label=labels[sysid])
            ax_l.plot(s["time_s"], [e + lat for e in s["e_l_m"]], label=labels[sysid])
        what = "distance" if slots else "error"
        ax_f.set_ylabel(f"forward {what} (m)")
        ax_l.set_ylabel(f"lateral {what} (m)")
        ax_l.set_xlabel("time (s)")
        for a in (ax_f, ax_l):
            a.grid(True, alpha=0.3)
            a.legend(loc="best")
        ax_f.set_title(f"{title} distances to the leader".strip())
        written.append(_save(fig, out_dir / "distances.png"))

        fig, (ax_v, ax_b) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        for sysid, s in sorted(data.items()):
            ax_v.plot(s["time_s"], s["speed_mps"], label=labels[sysid])
            ax_b.plot(s["time_s"], [math.degrees(b) for b in s["bank_rad"]], label=labels[sysid])
        ax_v.set_ylabel("speed (m/s)")
        ax_b.set_ylabel("bank (deg)")
        ax_b.set_xlabel("time (s)")
        for a in (ax_v, ax_b):
            a.grid(True, alpha=0.3)
            a.legend(loc="best")
        ax_v.set_title(f"{title} speed and bank".strip())
        written.append(_save(fig, out_dir / "speed_bank.png"))
    finally:
        plt.close("all")
    return written


def _save(fig: plt.Figure, path: Path) -> Path:
    try:
        fig.tight_layout()
        fig.savefig(path, dpi=100)
    except (OSError, ValueError) as exc:
        raise PlotError(f"cannot save {path}: {exc}") from exc
    return path
