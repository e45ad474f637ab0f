"""summary.json: pass rates overall, per criterion and per axis value, and the worst runs.

Built from the rows of runs.csv (:func:`mavform.campaign.table.table_row`),
so it is as reproducible as the table. A grid axis is summarised per value;
a random axis per bin (:data:`RANDOM_BINS` equal-width bins over the drawn
range; a ``choice`` axis per value). ``worst`` lists up to
:data:`WORST_RUNS` runs: those that failed to run first, then failed runs,
each group by lowest separation, so the first entries are the ones to look
at (``mavform run <out>/scenarios/run-<index>.toml`` flies one alone).
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Mapping, Sequence
from typing import Any

from mavform import __version__
from mavform.campaign.spec import CampaignSpec, RandomAxis

RANDOM_BINS = 5
"""Bins per random axis in ``per_axis``."""
WORST_RUNS = 10
"""Runs listed under ``worst``."""


def _rate(passed: int, runs: int) -> float | None:
    return passed / runs if runs else None


def _group(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    passed = sum(1 for r in rows if r.get("pass"))
    return {"runs": len(rows), "passed": passed, "pass_rate": _rate(passed, len(rows))}


def _numeric(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _per_value(key: str, rows: Sequence[Mapping[str, Any]], values: Sequence[Any]) -> list[Any]:
    out = []
    for v in values:
        members = [r for r in rows if r.get(key) == v and type(r.get(key)) is type(v)]
        out.append({"value": v, **_group(members)})
    return out


def _per_bin(key: str, rows: Sequence[Mapping[str, Any]]) -> list[Any]:
    vals = [float(r[key]) for r in rows if _numeric(r.get(key))]
    if not vals:
        return []
    lo, hi = min(vals), max(vals)
    width = (hi - lo) / RANDOM_BINS
    out = []
    for b in range(RANDOM_BINS):
        a, z = lo + b * width, (hi if b == RANDOM_BINS - 1 else lo + (b + 1) * width)
        members = [
            r
            for r in rows
            if _numeric(r.get(key))
            and (a <= float(r[key]) < z or (b == RANDOM_BINS - 1 and float(r[key]) == z))
        ]
        out.append({"range": [a, z], **_group(members)})
    return out


def _random_groups(axis: RandomAxis, rows: Sequence[Mapping[str, Any]]) -> list[Any]:
    if axis.distribution == "choice":
        return _per_value(axis.key, rows, list(dict.fromkeys(axis.arguments)))
    return _per_bin(axis.key, rows)


def _stats(values: Sequence[Any]) -> dict[str, float | None]:
    vals = [v for v in values if v is not None and math.isfinite(v)]
    if not vals:
        return {"min": None, "median": None, "max": None}
    return {"min": min(vals), "median": statistics.median(vals), "max": max(vals)}


def _severity(row: Mapping[str, Any]) -> tuple[int, int, float, int]:
    sep = row.get("min_separation_m")
    return (
        0 if row.get("error") else 1,
        1 if row.get("pass") else 0,
        float(sep) if isinstance(sep, int | float) and not isinstance(sep, bool) else math.inf,
        int(row["index"]),
    )


def build_summary(spec: CampaignSpec, rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The summary.json document of a finished campaign's rows."""
    rows = sorted(rows, key=lambda r: int(r["index"]))
    errors = sum(1 for r in rows if r.get("error"))
    criteria = {}
    for name, threshold in spec.criteria:
        judged = [r for r in rows if not r.get("error")]
        passed = sum(1 for r in judged if r.get(f"pass.{name}"))
        criteria[name] = {
            "threshold": threshold,
            "runs": len(judged),
            "passed": passed,
            "pass_rate": _rate(passed, len(judged)),
        }
    per_axis: dict[str, Any] = {a.key: _per_value(a.key, rows, a.values) for a in spec.axes}
    per_axis.update({r.key: _random_groups(r, rows) for r in spec.randoms})
    worst = []
    for row in sorted(rows, key=_severity)[:WORST_RUNS]:
        worst.append(
            {
                "index": row["index"],
                "values": {k: row.get(k) for k in spec.axis_keys},
                "pass": row.get("pass"),
                "error": row.get("error") or None,
                "min_separation_m": row.get("min_separation_m"),
                "max_final_error_m": row.get("max_final_error_m"),
            }
        )
    whole = _group(rows)
    return {
        "campaign": spec.name,
        "scenario": spec.scenario,
        "mode": spec.mode,
        "seed": spec.seed,
        "version": __version__,
        "runs": whole["runs"],
        "passed": whole["passed"],
        "failed": whole["runs"] - whole["passed"],
        "errors": errors,
        "pass_rate": whole["pass_rate"],
        "criteria": criteria,
        "per_axis": per_axis,
        "metrics": {
            name: _stats([r.get(name) for r in rows if _numeric(r.get(name))])
            for name in ("min_separation_m", "max_final_error_m")
        },
        "worst": worst,
    }
