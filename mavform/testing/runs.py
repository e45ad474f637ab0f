"""One scenario flown for a test: its metrics and time series back, in process or end to end.

:func:`fly` takes a scenario (a bundled name, a path or a
:class:`~mavform.scenario.loader.Scenario`), optionally a user's law (``"module:Class"``
or the class itself, whose module must be importable, as a test module is)
with its parameters, and flies it in-process (the vehicle physics and the
law, no MAVLink; fast) or end to end (``mode="e2e"``: ``sim-vehicle``
processes, MAVLink over loopback, lockstep; the law runs in this process).
It returns a :class:`RunRecord`: metrics.json's document, the time series as
rows of timeseries.csv columns, and the run directory end to end.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from mavform.scenario.loader import LawConfig, Scenario, load_scenario

Row = Mapping[str, Any]
"""One timeseries.csv row (column name -> value)."""


@dataclass(frozen=True)
class RunRecord:
    """What a run gave a test."""

    scenario: Scenario
    """The scenario as flown (law, avoidance and duration applied)."""
    metrics: dict[str, Any]
    """metrics.json's document (docs/scenarios.md)."""
    rows: list[dict[str, Any]]
    """The time series: one row per tick and vehicle, timeseries.csv's columns."""
    mode: Literal["inprocess", "e2e"]
    """How it flew."""
    out_dir: Path | None = None
    """The run directory (end to end only)."""

    def series(self, sysid: int, column: str) -> tuple[list[float], list[float]]:
        """``(time_s, column)`` of one vehicle (None and missing values as NaN)."""
        t, v = [], []
        for row in self.rows:
            if int(row["sysid"]) == sysid:
                t.append(float(row["time_s"]))
                value = row.get(column)
                v.append(math.nan if value is None or value == "" else float(value))
        return t, v

    def errors_m(self, sysid: int) -> tuple[list[float], list[float]]:
        """``(time_s, |(e_f, e_l)|)`` of one follower (eq 2's formation error norm)."""
        t, e_f = self.series(sysid, "e_f_m")
        _, e_l = self.series(sysid, "e_l_m")
        return t, [math.hypot(a, b) for a, b in zip(e_f, e_l, strict=True)]


def law_path(law: str | type) -> str:
    """``"module:Class"`` of a law given by name or as a class."""
    if isinstance(law, str):
        return law
    return f"{law.__module__}:{law.__qualname__}"


def prepare(
    scenario: str | Path | Scenario,
    *,
    law: str | type | None = None,
    params: Mapping[str, Any] | None = None,
    duration_s: float | None = None,
    avoidance: bool | None = None,
    ftc: bool | None = None,
) -> Scenario:
    """The scenario with the law, its parameters, the duration and the switches applied."""
    s = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if law is not None or params is not None:
        path = law_path(law) if law is not None else s.law.class_path
        s = dataclasses.replace(s, law=LawConfig(path, tuple((params or {}).items())))
    if duration_s is not None:
        s = dataclasses.replace(s, info=dataclasses.replace(s.info, duration_s=float(duration_s)))
    if avoidance is not None:
        s = s.with_avoidance(avoidance)
    if ftc is not None:
        s = s.with_mrac(ftc)
    return s


def fly(
    scenario: str | Path | Scenario,
    *,
    mode: Literal["inprocess", "e2e"] = "inprocess",
    law: str | type | None = None,
    params: Mapping[str, Any] | None = None,
    duration_s: float | None = None,
    avoidance: bool | None = None,
    ftc: bool | None = None,
    out_dir: Path | None = None,
    vehicles_per_process: int = 1,
    signing_key_file: Path | None = None,
) -> RunRecord:
    """Fly a scenario (module docstring); ``out_dir`` is required end to end."""
    s = prepare(
        scenario, law=law, params=params, duration_s=duration_s, avoidance=avoidance, ftc=ftc
    )
    if mode == "inprocess":
        from mavform.running.inprocess import run_inprocess

        result = run_inprocess(s)
        return RunRecord(s, result.metrics, [dataclasses.asdict(r) for r in result.rows], mode)
    if mode != "e2e":
        raise ValueError(f"mode: expected inprocess or e2e, got {mode!r}")
    if out_dir is None:
        raise ValueError("an end-to-end run needs out_dir")
    from mavform.outputs.files import read_timeseries
    from mavform.running.options import RunOptions
    from mavform.running.runner import run_scenario

    options = RunOptions(
        avoidance=s.avoidance.enabled,
        ftc=s.inner_loop.mrac,
        force=True,
        make_plots=False,
        orphan_timeout_s=30.0,
        vehicles_per_process=vehicles_per_process,
        signing_key_file=signing_key_file,
    )
    metrics = run_scenario(s, out_dir, options)
    rows = [dict(r) for r in read_timeseries(out_dir / "timeseries.csv")]
    return RunRecord(s, metrics, rows, mode, out_dir)


def separations(record: RunRecord) -> list[tuple[float, str, str, float]]:
    """Every tick's closest pair: ``(time_s, a, b, distance_m)`` (UAVs ``uav-<sysid>``, obstacles
    by ident), one entry per tick in time order."""
    by_time: dict[float, dict[int, tuple[float, float]]] = {}
    for row in record.rows:
        n, e = row.get("north_m"), row.get("east_m")
        if n is None or e is None:
            continue
        by_time.setdefault(float(row["time_s"]), {})[int(row["sysid"])] = (float(n), float(e))
    out = []
    for t in sorted(by_time):
        here = by_time[t]
        best = (math.inf, "", "")
        ids = sorted(here)
        for i, a in enumerate(ids):
            for b in ids[i + 1 :]:
                d = math.hypot(here[a][0] - here[b][0], here[a][1] - here[b][1])
                best = min(best, (d, f"uav-{a}", f"uav-{b}"))
            for ob in record.scenario.obstacles:
                on, oe = ob.position_m(t)
                d = math.hypot(here[a][0] - on, here[a][1] - oe)
                best = min(best, (d, f"uav-{a}", ob.ident))
        out.append((t, best[1], best[2], best[0]))
    return out


def worst(values: Sequence[tuple[float, str, str, float]]) -> tuple[float, str, str, float]:
    """The entry of :func:`separations` with the smallest distance."""
    return min(values, key=lambda v: v[3])
