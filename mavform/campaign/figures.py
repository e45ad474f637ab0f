"""A campaign's figures (matplotlib, Agg backend), from the rows of runs.csv.

- ``heatmap.png``: the pass rate, or a chosen metric (``[figures] metric``,
  combined by ``aggregate``), over two axes (``[figures] heatmap``, default
  the first two); a random axis is cut into
  :data:`mavform.campaign.summary.RANDOM_BINS` bins. Drawn when the campaign
  has two axes.
- ``min_separation.png``: distributions of the smallest UAV-UAV and
  UAV-obstacle distance per run, with the ``min_separation_m`` criterion.
- ``formation_error.png``: distributions of the largest final formation error
  and the largest |e_f|, |e_l| after the first 30 s per run.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

from mavform.campaign.spec import CampaignSpec
from mavform.campaign.summary import RANDOM_BINS
from mavform.campaign.table import format_cell

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # the backend is chosen above, before this import

FIGURE_NAMES = ("heatmap.png", "min_separation.png", "formation_error.png")
"""The files :func:`write_figures` may produce."""


def _num(v: object) -> float | None:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        return None
    return float(v)


def _categories(
    spec: CampaignSpec, key: str, rows: Sequence[Mapping[str, Any]]
) -> tuple[list[str], list[Any]]:
    """Labels and a membership test per cell of one heat-map axis."""
    for axis in spec.axes:
        if axis.key == key:
            return [format_cell(v) for v in axis.values], [
                (lambda r, v=v: r.get(key) == v and type(r.get(key)) is type(v))
                for v in axis.values
            ]
    rnd = next(r for r in spec.randoms if r.key == key)
    if rnd.distribution == "choice":
        vals = list(dict.fromkeys(rnd.arguments))
        return [format_cell(v) for v in vals], [
            (lambda r, v=v: r.get(key) == v and type(r.get(key)) is type(v)) for v in vals
        ]
    nums = [x for x in (_num(r.get(key)) for r in rows) if x is not None]
    lo, hi = (min(nums), max(nums)) if nums else (0.0, 1.0)
    width = (hi - lo) / RANDOM_BINS or 1.0
    labels, tests = [], []
    for b in range(RANDOM_BINS):
        a, z = lo + b * width, lo + (b + 1) * width
        last = b == RANDOM_BINS - 1
        labels.append(f"{a:.3g}..{z:.3g}")
        tests.append(
            lambda r, a=a, z=z, last=last: (
                (x := _num(r.get(key))) is not None and (a <= x < z or (last and x == z))
            )
        )
    return labels, tests


def _aggregate(values: Sequence[float], how: str) -> float:
    if not values:
        return math.nan
    if how == "median":
        return float(statistics.median(values))
    if how == "min":
        return min(values)
    if how == "max":
        return max(values)
    return sum(values) / len(values)


def heatmap(spec: CampaignSpec, rows: Sequence[Mapping[str, Any]], path: Path) -> Path | None:
    """The heat map (module docstring); None when the campaign has fewer than two axes."""
    keys = spec.figures.heatmap or (spec.axis_keys[:2] if len(spec.axis_keys) >= 2 else None)
    if keys is None:
        return None
    kx, ky = keys
    x_labels, x_tests = _categories(spec, kx, rows)
    y_labels, y_tests = _categories(spec, ky, rows)
    metric = spec.figures.metric
    grid = [[math.nan] * len(x_labels) for _ in y_labels]
    for j, ty in enumerate(y_tests):
        for i, tx in enumerate(x_tests):
            cell = [r for r in rows if tx(r) and ty(r)]
            if metric == "pass":
                vals = [1.0 if r.get("pass") else 0.0 for r in cell]
                grid[j][i] = _aggregate(vals, "mean")
            else:
                vals = [x for x in (_num(r.get(metric)) for r in cell) if x is not None]
                grid[j][i] = _aggregate(vals, spec.figures.aggregate)
    label = "pass rate" if metric == "pass" else f"{spec.figures.aggregate} {metric}"
    fig, ax = plt.subplots(figsize=(1.2 * len(x_labels) + 3.0, 0.8 * len(y_labels) + 2.5))
    try:
        kwargs: dict[str, Any] = {"vmin": 0.0, "vmax": 1.0} if metric == "pass" else {}
        image = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis", **kwargs)
        fig.colorbar(image, ax=ax, label=label)
        ax.set_xticks(range(len(x_labels)), x_labels, rotation=30, ha="right")
        ax.set_yticks(range(len(y_labels)), y_labels)
        ax.set_xlabel(kx)
        ax.set_ylabel(ky)
        lo, hi = image.get_clim()
        for j, line in enumerate(grid):
            for i, v in enumerate(line):
                if math.isfinite(v):
                    light = hi > lo and (v - lo) / (hi - lo) > 0.6  # viridis: yellow at the top
                    ax.text(i, j, f"{v:.2g}", ha="center", va="center", fontsize=8,
                            color="k" if light else "w")  # fmt: skip
        ax.set_title(f"{spec.name}: {label}")
        fig.tight_layout()
        fig.savefig(path, dpi=100)
    finally:
        plt.close(fig)
    return path


def _histograms(
    series: Sequence[tuple[str, Sequence[float]]],
    xlabel: str,
    title: str,
    path: Path,
    threshold: float | None = None,
) -> Path:
    fig, ax = plt.subplots(figsize=(7.0, 4.0))
    try:
        drawn = False
        for name, values in series:
            if values:
                ax.hist(values, bins=min(30, max(5, len(values))), alpha=0.6, label=name)
                drawn = True
        if threshold is not None:
            ax.axvline(threshold, color="k", linestyle="--", label=f"criterion {threshold:g}")
        if drawn or threshold is not None:
            ax.legend()
        ax.set_xlabel(xlabel)
        ax.set_ylabel("runs")
        ax.set_title(title)
        fig.tight_layout()
        fig.savefig(path, dpi=100)
    finally:
        plt.close(fig)
    return path


def write_figures(
    spec: CampaignSpec, rows: Sequence[Mapping[str, Any]], out_dir: Path
) -> list[Path]:
    """Every figure of the campaign into ``out_dir``; returns the files written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    hm = heatmap(spec, rows, out_dir / "heatmap.png")
    if hm is not None:
        written.append(hm)
    criteria = dict(spec.criteria)

    def column(name: str) -> list[float]:
        return [x for x in (_num(r.get(name)) for r in rows) if x is not None]

    written.append(
        _histograms(
            [
                ("UAV-UAV", column("min_separation_m.uav_uav")),
                ("UAV-obstacle", column("min_separation_m.uav_obstacle")),
            ],
            "minimum separation, m",
            f"{spec.name}: minimum separation per run",
            out_dir / "min_separation.png",
            criteria.get("min_separation_m"),
        )
    )
    max_errors = []
    for r in rows:
        vals = [
            x
            for k, v in r.items()
            if k.startswith("followers.") and ".max_abs_e_" in k and (x := _num(v)) is not None
        ]
        if vals:
            max_errors.append(max(vals))
    written.append(
        _histograms(
            [
                ("final |(e_f, e_l)|", column("max_final_error_m")),
                ("max |e_f|, |e_l| after 30 s", max_errors),
            ],
            "largest formation error over the followers, m",
            f"{spec.name}: formation error per run",
            out_dir / "formation_error.png",
            criteria.get("final_error_m"),
        )
    )
    return written
