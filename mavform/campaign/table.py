"""runs.csv: one row per run, the same bytes whatever the workers or finishing order.

Columns, in order: ``index``; every axis key (grid axes, then random axes,
file order); the metrics of metrics.json flattened (:func:`metric_columns`:
``duration_s``, ``min_separation_m`` = the smaller of ``.uav_uav`` and
``.uav_obstacle``, ``max_final_error_m`` = the largest final formation error
norm, ``followers.<sysid>.*``, ``avoidance.episodes`` and ``.closest_m``,
``faults[<i>].max_deviation_m`` and ``.recovered_at_s``,
``vehicles_lost``); ``pass.<criterion>`` per ``[criteria]`` entry; ``pass``;
``error``. Wall-clock figures (``wall_s``, ``realtime_factor``) are left out:
they differ from one machine and one load to the next, and the table must
not. Rows are sorted by index; floats are written with ``repr`` (exact),
missing values as empty cells, booleans as ``true``/``false``. A run with an
error has empty metric and criterion cells and ``pass = false``.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from mavform.campaign.spec import (
    CRITERIA,
    CampaignSpec,
    RunSpec,
    largest_final_error_m,
    lowest_separation_m,
)
from mavform.scenario.loader import Scenario

_FOLLOWER_KEYS = (
    "max_abs_e_f_m",
    "max_abs_e_l_m",
    "final_e_f_m",
    "final_e_l_m",
    "rms_e_last_50s_m",
)


def metric_columns(scenario: Scenario) -> tuple[str, ...]:
    """The flattened metrics.json columns of a run of ``scenario`` (module docstring)."""
    cols = ["duration_s", "min_separation_m", "min_separation_m.uav_uav"]
    if scenario.obstacles:
        cols.append("min_separation_m.uav_obstacle")
    cols.append("max_final_error_m")
    for f in scenario.followers:
        cols += [f"followers.{f.sysid}.{k}" for k in _FOLLOWER_KEYS]
    cols += ["avoidance.episodes", "avoidance.closest_m"]
    for i in range(len(scenario.faults)):
        cols += [f"faults[{i}].max_deviation_m", f"faults[{i}].recovered_at_s"]
    cols.append("vehicles_lost")
    return tuple(cols)


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


def flatten_metrics(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """metrics.json as one flat mapping of :func:`metric_columns` names."""
    out: dict[str, Any] = {"duration_s": metrics.get("duration_s")}
    sep = metrics.get("min_separation_m") or {}
    out["min_separation_m"] = _finite_or_none(lowest_separation_m(metrics))
    out["min_separation_m.uav_uav"] = sep.get("uav_uav")
    out["min_separation_m.uav_obstacle"] = sep.get("uav_obstacle")
    out["max_final_error_m"] = _finite_or_none(largest_final_error_m(metrics))
    for sysid, f in (metrics.get("followers") or {}).items():
        for k in _FOLLOWER_KEYS:
            out[f"followers.{sysid}.{k}"] = f.get(k)
    episodes = metrics.get("avoidance") or []
    out["avoidance.episodes"] = len(episodes)
    closest = [e["closest_m"] for e in episodes if e.get("closest_m") is not None]
    out["avoidance.closest_m"] = min(closest) if closest else None
    for i, f in enumerate(metrics.get("faults") or []):
        out[f"faults[{i}].max_deviation_m"] = f.get("max_deviation_m")
        out[f"faults[{i}].recovered_at_s"] = f.get("recovered_at_s")
    out["vehicles_lost"] = len(metrics.get("vehicles_lost") or [])
    return out


def judge(criteria: Sequence[tuple[str, Any]], metrics: Mapping[str, Any]) -> dict[str, bool]:
    """``{criterion: passed}`` for one run's metrics."""
    return {name: bool(CRITERIA[name].check(metrics, value)) for name, value in criteria}


def format_cell(value: Any) -> str:
    """One cell: ``repr`` floats, ``true``/``false``, empty for None."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def table_columns(spec: CampaignSpec, scenario: Scenario) -> list[str]:
    """The header of runs.csv."""
    return [
        "index",
        *spec.axis_keys,
        *metric_columns(scenario),
        *(f"pass.{name}" for name, _ in spec.criteria),
        "pass",
        "error",
    ]


def table_row(spec: CampaignSpec, run: RunSpec, result: Mapping[str, Any]) -> dict[str, Any]:
    """One run's row as values (not yet formatted), keyed by column."""
    row: dict[str, Any] = {"index": run.index}
    row.update(dict(run.values))
    error = str(result.get("error") or "")
    metrics = result.get("metrics")
    if not error and isinstance(metrics, Mapping):
        row.update(flatten_metrics(metrics))
        verdicts = judge(spec.criteria, metrics)
        row.update({f"pass.{k}": v for k, v in verdicts.items()})
        row["pass"] = all(verdicts.values())
    else:
        row["pass"] = False
    row["error"] = error
    return row


def render_table(columns: Sequence[str], rows: Sequence[Mapping[str, Any]]) -> str:
    """runs.csv text of ``rows`` (sorted by index here)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for row in sorted(rows, key=lambda r: int(r["index"])):
        writer.writerow([format_cell(row.get(c)) for c in columns])
    return buf.getvalue()


def write_table(path: Path, columns: Sequence[str], rows: Sequence[Mapping[str, Any]]) -> None:
    """Write runs.csv (whole, then renamed into place)."""
    tmp = path.with_suffix(".csv.tmp")
    tmp.write_text(render_table(columns, rows), encoding="utf-8")
    tmp.replace(path)


def read_table(path: Path) -> list[dict[str, str]]:
    """runs.csv back as rows of strings (tests, figures from a finished campaign)."""
    with path.open(encoding="utf-8", newline="") as f:
        return list(csv.DictReader(f))
