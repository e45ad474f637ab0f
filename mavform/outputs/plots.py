"""The paper's figures from a run's time series (matplotlib, Agg canvas, no pyplot).

- ``trajectory.png``: the vehicles' ground tracks and the obstacles' (figs 4, 7);
- ``distances.png``: forward and lateral distance of each follower to its
  leader over time, d_f = e_f + d_f^d and d_l = e_l + d_l^d (eq 2; figs 5, 8);
- ``speed_bank.png``: speed and bank angle of every vehicle (figs 6, 9).

Up to :data:`PER_VEHICLE_MAX` followers every vehicle has its own line and
legend entry, as in the paper. Bigger fleets get figures of the distribution
instead (:func:`write_fleet_plots`): tracks in one colour map with the leader,
the obstacles and the :data:`WORST_K` worst followers highlighted by name;
the formation error ``|e| = hypot(e_f, e_l)`` as median, 90th percentile and
maximum over time; each vehicle's nearest-neighbour separation as a band
(minimum, 10th percentile, median) with ``d_min`` marked; speed and bank as
bands (min..max, 10th..90th percentile, median) with the leader's line.
The worst followers are those with the largest mean ``|e|`` over the last
10 % of the run (docs/scale.md).

Figures are drawn on :class:`matplotlib.figure.Figure` with the Agg canvas
directly: importing pyplot cost about half a second of every run.
"""

from __future__ import annotations

import contextlib
import math
import os
import select
import signal
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from mavform.outputs.columns import TimeseriesColumns
from mavlayer.errors import MavformError

PER_VEHICLE_MAX = 8
"""Followers up to which each vehicle gets its own line and legend entry."""
WORST_K = 5
"""Followers named in the fleet figures (the largest formation error at the end)."""

PLOT_NAMES = ("trajectory.png", "distances.png", "speed_bank.png")
"""The files :func:`write_plots` produces."""


class PlotError(MavformError):
    """A plot could not be drawn or saved."""


Row = Mapping[str, object]


_SERIES_KEYS = ("time_s", "north_m", "east_m", "e_f_m", "e_l_m", "speed_mps", "bank_rad")
"""The time series columns the figures draw (None read as NaN)."""


COLUMNS_READ = (*_SERIES_KEYS, "sysid", "role")
"""The time series columns the figures read (``read_timeseries_columns(..., COLUMNS_READ)``)."""


def _series_of_columns(cols: TimeseriesColumns) -> dict[int, dict[str, list[float]]]:
    """:func:`_series` of a file read as columns: the same lists, the same order."""
    order, vehicles = cols.by_vehicle()
    values = {key: cols.floats(key)[order] for key in _SERIES_KEYS}
    roles = cols.text.get("role")
    follower = (
        np.array([r == "follower" for r in roles], dtype=np.float64)[order]
        if roles is not None
        else np.zeros(len(order))
    )
    by_sysid: dict[int, dict[str, list[float]]] = {}
    for sid, lo, hi in vehicles:
        s = {key: values[key][lo:hi].tolist() for key in _SERIES_KEYS}
        s["_role_follower"] = follower[lo:hi].tolist()
        by_sysid[sid] = s
    return by_sysid


def _series(rows: Sequence[Row] | TimeseriesColumns) -> dict[int, dict[str, list[float]]]:
    """Each vehicle's :data:`_SERIES_KEYS` as float lists, and ``_role_follower`` (1.0/0.0)."""
    if isinstance(rows, TimeseriesColumns):
        return _series_of_columns(rows)
    by_sysid: dict[int, dict[str, list[float]]] = {}
    nan = math.nan
    for row in rows:
        sysid = int(row["sysid"])  # type: ignore[call-overload]
        s = by_sysid.get(sysid)
        if s is None:
            s = by_sysid[sysid] = {key: [] for key in (*_SERIES_KEYS, "_role_follower")}
        for key in _SERIES_KEYS:
            value = row.get(key)
            s[key].append(nan if value is None else float(value))  # type: ignore[arg-type]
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
    rows: Sequence[Row] | TimeseriesColumns,
    out_dir: Path,
    *,
    slots: Mapping[int, tuple[float, float]] | None = None,
    obstacle_tracks: Sequence[Sequence[tuple[float, float]]] = (),
    title: str = "",
    d_min_m: float | None = None,
) -> list[Path]:
    """Draw the three figures into ``out_dir``; returns the files written.

    ``slots`` maps follower sysid -> (d_f^d, d_l^d) to plot distances rather
    than errors; ``obstacle_tracks`` are (north_m, east_m) polylines; ``d_min_m``
    (eq 11's) is marked on the fleet figures' separation band.
    """
    if not rows:
        raise PlotError("no time series rows to plot")
    data = _series(rows)
    labels = _labels(data)
    slots = slots or {}
    followers = [sid for sid, s in data.items() if any(s["_role_follower"])]
    if len(followers) > PER_VEHICLE_MAX:
        return write_fleet_plots(
            data, labels, out_dir, obstacle_tracks=obstacle_tracks, title=title, d_min_m=d_min_m
        )
    pending: list[tuple[Figure, Path]] = []
    fig, ax = _subplots(figsize=(7, 6))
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
    pending.append((fig, out_dir / "trajectory.png"))

    fig, (ax_f, ax_l) = _subplots(2, 1, figsize=(8, 6), sharex=True)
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
    pending.append((fig, out_dir / "distances.png"))

    fig, (ax_v, ax_b) = _subplots(2, 1, figsize=(8, 6), sharex=True)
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
    pending.append((fig, out_dir / "speed_bank.png"))
    return save_figures(pending)


def _subplots(nrows: int = 1, ncols: int = 1, **kwargs: Any) -> tuple[Figure, Any]:
    """pyplot's ``subplots`` on a bare Figure with an Agg canvas."""
    sharex = kwargs.pop("sharex", False)
    fig = Figure(**kwargs)
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, sharex=sharex)
    return fig, axes


def _matrix(
    data: Mapping[int, Mapping[str, list[float]]], sysids: Sequence[int], key: str
) -> tuple[np.ndarray, np.ndarray]:
    """(times, values[time, vehicle]) of ``key`` on the union of the rows' times (NaN: none)."""
    times = sorted({t for sid in sysids for t in data[sid]["time_s"]})
    index = {t: i for i, t in enumerate(times)}
    out = np.full((len(times), len(sysids)), np.nan)
    for j, sid in enumerate(sysids):
        s = data[sid]
        column = s.get(key, [])
        rows = [index[t] for t in s["time_s"]]
        if column:
            out[rows, j] = column
    return np.asarray(times), out


def _quantiles(values: np.ndarray, qs: Sequence[float]) -> list[np.ndarray]:
    """Per row (time) quantiles ignoring NaN; rows with no value give NaN."""
    out = []
    valid = ~np.all(np.isnan(values), axis=1)
    for q in qs:
        col = np.full(values.shape[0], np.nan)
        if valid.any():
            col[valid] = np.nanquantile(values[valid], q, axis=1)
        out.append(col)
    return out


def nearest_separation_m(north: np.ndarray, east: np.ndarray) -> np.ndarray:
    """Each vehicle's distance to its nearest other vehicle, per time (rows) (cKDTree)."""
    from scipy.spatial import cKDTree

    out = np.full(north.shape, np.nan)
    for i in range(north.shape[0]):
        ok = ~(np.isnan(north[i]) | np.isnan(east[i]))
        if ok.sum() < 2:
            continue
        pts = np.column_stack((north[i, ok], east[i, ok]))
        dist, _idx = cKDTree(pts).query(pts, k=2)
        out[i, ok] = dist[:, 1]
    return out


def worst_followers(
    times: np.ndarray, error: np.ndarray, sysids: Sequence[int], k: int = WORST_K
) -> list[int]:
    """The ``k`` followers with the largest mean ``|e|`` over the last 10 % of the run."""
    if not len(times):
        return []
    tail = times >= times[0] + 0.9 * (times[-1] - times[0])
    with np.errstate(all="ignore"):
        score = np.nanmean(np.where(np.isnan(error[tail]), np.nan, error[tail]), axis=0)
    score = np.where(np.isnan(score), -np.inf, score)
    order = np.argsort(-score, kind="stable")
    return [sysids[j] for j in order[:k]]


def write_fleet_plots(
    data: Mapping[int, Mapping[str, list[float]]],
    labels: Mapping[int, str],
    out_dir: Path,
    *,
    obstacle_tracks: Sequence[Sequence[tuple[float, float]]] = (),
    title: str = "",
    d_min_m: float | None = None,
) -> list[Path]:
    """The three figures for a big fleet: distributions, the worst followers by name."""
    followers = sorted(sid for sid, s in data.items() if any(s["_role_follower"]))
    leaders = sorted(sid for sid in data if sid not in followers)
    everyone = sorted(data)
    times, e_f = _matrix(data, followers, "e_f_m")
    _t, e_l = _matrix(data, followers, "e_l_m")
    error = np.hypot(e_f, e_l)
    worst = worst_followers(times, error, followers)
    pending: list[tuple[Figure, Path]] = []
    n = len(followers)

    fig, ax = _subplots(figsize=(7, 6))
    cmap = matplotlib_colormap("viridis")
    for j, sid in enumerate(followers):
        s = data[sid]
        ax.plot(s["east_m"], s["north_m"], color=cmap(j / max(1, n - 1)), linewidth=0.5)
    for sid in worst:
        s = data[sid]
        ax.plot(s["east_m"], s["north_m"], color="tab:red", linewidth=1.4, label=labels[sid])
    for sid in leaders:
        s = data[sid]
        ax.plot(s["east_m"], s["north_m"], color="black", linewidth=2.2, label=labels[sid])
    for k, track in enumerate(obstacle_tracks):
        if track:
            ax.plot(
                [p[1] for p in track],
                [p[0] for p in track],
                "--",
                color="tab:orange",
                linewidth=1.5,
                label="obstacle" if k == 0 else None,
            )
    ax.plot([], [], color=cmap(0.5), linewidth=0.8, label=f"{n} followers (colour: sysid order)")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small", title=f"worst {len(worst)} in red")
    ax.set_title(f"{title} trajectories ({len(everyone)} UAVs)".strip())
    pending.append((fig, out_dir / "trajectory.png"))

    fig, (ax_e, ax_s) = _subplots(2, 1, figsize=(8, 6.5), sharex=True)
    med, p90, top = _quantiles(error, (0.5, 0.9, 1.0))
    ax_e.fill_between(times, med, top, color="tab:blue", alpha=0.15, label="median..max")
    ax_e.plot(times, med, color="tab:blue", label="median")
    ax_e.plot(times, p90, color="tab:purple", label="90th percentile")
    ax_e.plot(times, top, color="tab:red", linewidth=0.8, label="maximum")
    for sid in worst[:3]:
        j = followers.index(sid)
        ax_e.plot(times, error[:, j], linewidth=0.6, linestyle=":", label=labels[sid])
    ax_e.set_yscale("symlog", linthresh=1.0)
    ax_e.set_ylabel("formation error |e| (m)")
    ax_e.grid(True, alpha=0.3)
    ax_e.legend(loc="upper right", fontsize="x-small", ncols=2)
    ax_e.set_title(f"{title} formation error and separation, {n} followers".strip())
    t_all, north = _matrix(data, everyone, "north_m")
    _t, east = _matrix(data, everyone, "east_m")
    sep = nearest_separation_m(north, east)
    lo, p10, mid = _quantiles(sep, (0.0, 0.1, 0.5))
    ax_s.fill_between(t_all, lo, mid, color="tab:green", alpha=0.2, label="min..median")
    ax_s.plot(t_all, lo, color="tab:green", label="minimum")
    ax_s.plot(t_all, p10, color="tab:olive", linewidth=0.8, label="10th percentile")
    if d_min_m is not None:
        ax_s.axhline(d_min_m, color="tab:red", linestyle="--", label=f"d_min = {d_min_m:g} m")
    ax_s.set_ylabel("nearest-neighbour separation (m)")
    ax_s.set_xlabel("time (s)")
    ax_s.grid(True, alpha=0.3)
    ax_s.legend(loc="best", fontsize="x-small")
    pending.append((fig, out_dir / "distances.png"))

    fig, (ax_v, ax_b) = _subplots(2, 1, figsize=(8, 6), sharex=True)
    for ax_x, key, scale, unit in (
        (ax_v, "speed_mps", 1.0, "speed (m/s)"),
        (ax_b, "bank_rad", 180.0 / math.pi, "bank (deg)"),
    ):
        t_f, values = _matrix(data, followers, key)
        values = values * scale
        q0, q10, q50, q90, q100 = _quantiles(values, (0.0, 0.1, 0.5, 0.9, 1.0))
        ax_x.fill_between(t_f, q0, q100, color="tab:blue", alpha=0.12, label="followers min..max")
        ax_x.fill_between(t_f, q10, q90, color="tab:blue", alpha=0.3, label="10th..90th pct")
        ax_x.plot(t_f, q50, color="tab:blue", linewidth=1.0, label="median")
        for sid in leaders:
            s = data[sid]
            ax_x.plot(s["time_s"], [v * scale for v in s[key]], color="black", label=labels[sid])
        ax_x.set_ylabel(unit)
        ax_x.grid(True, alpha=0.3)
        ax_x.legend(loc="best", fontsize="x-small")
    ax_b.set_xlabel("time (s)")
    ax_v.set_title(f"{title} speed and bank, {n} followers".strip())
    pending.append((fig, out_dir / "speed_bank.png"))
    return save_figures(pending)


def matplotlib_colormap(name: str) -> Any:
    """A named colour map (matplotlib's registry, no pyplot)."""
    import matplotlib

    return matplotlib.colormaps[name]


def _save(fig: Figure, path: Path) -> Path:
    # Fixed margins: tight_layout draws the whole figure once more to measure it.
    try:
        fig.subplots_adjust(left=0.11, right=0.97, bottom=0.09, top=0.93, hspace=0.12)
        fig.savefig(path, dpi=100)
    except (OSError, ValueError) as exc:
        raise PlotError(f"cannot save {path}: {exc}") from exc
    return path


CHILD_DEADLINE_S = 120.0
"""How long :func:`save_figures` waits for a child before it saves that child's figure."""


def save_figures(pending: Sequence[tuple[Figure, Path]], *, fork: bool = True) -> list[Path]:
    """Save the built figures; returns their paths in order.

    Drawing and PNG encoding are most of a figure's cost. With ``fork`` (and
    ``os.fork``), each figure after the first is saved by a forked child while
    this process saves the first: the cores draw at once (docs/scale-history.md,
    "Outputs"). The files are the same bytes either way. A child that fails
    raises its :class:`PlotError` here; one that has not finished after
    :data:`CHILD_DEADLINE_S` is killed and its figure is saved here.
    """
    children = [_fork_saver(item) if fork else None for item in pending[1:]]
    written = [_save(fig, path) for fig, path in pending[:1]]
    failures = []
    for (fig, path), child in zip(pending[1:], children, strict=True):
        failure = "" if child is None else _wait_child(*child, CHILD_DEADLINE_S)
        if failure is None:
            written.append(path)
        elif failure:
            failures.append(failure)
        else:  # no child, or killed at the deadline: saved here
            written.append(_save(fig, path))
    if failures:
        raise PlotError(failures[0])
    return written


def _fork_saver(figure: tuple[Figure, Path]) -> tuple[int, int] | None:
    """Fork a child that saves ``figure`` and leaves; (pid, read end of its error pipe)."""
    if not hasattr(os, "fork"):
        return None
    read_fd, write_fd = os.pipe()
    try:
        pid = os.fork()
    except OSError:
        os.close(read_fd)
        os.close(write_fd)
        return None
    if pid == 0:  # the child: save, report a failure on the pipe, leave without teardown
        code = 0
        try:
            os.close(read_fd)
            _save(*figure)
        except BaseException as exc:  # reported to the parent, which raises it
            code = 1
            os.write(write_fd, (str(exc) or type(exc).__name__).encode()[:4000])
        finally:
            os._exit(code)
    os.close(write_fd)
    return pid, read_fd


def _wait_child(pid: int, read_fd: int, deadline_s: float) -> str | None:
    """Wait for the saving child: None (it saved), its failure, or "" (killed at the deadline)."""
    message = b""
    end = time.monotonic() + deadline_s
    try:
        while True:
            left = end - time.monotonic()
            if left <= 0.0:
                with contextlib.suppress(ProcessLookupError, ChildProcessError):
                    os.kill(pid, signal.SIGKILL)
                    os.waitpid(pid, 0)
                return ""
            ready, _w, _x = select.select([read_fd], [], [], left)
            if ready:
                chunk = os.read(read_fd, 4096)
                if not chunk:  # the child closed its end: it has left
                    break
                message += chunk
    finally:
        os.close(read_fd)
    try:
        _pid, status = os.waitpid(pid, 0)
        code = os.waitstatus_to_exitcode(status)
    except ChildProcessError:  # reaped by someone else: the pipe alone tells
        code = 0
    if code == 0 and not message:
        return None
    return message.decode(errors="replace") or f"the plotting child failed (exit {code})"
