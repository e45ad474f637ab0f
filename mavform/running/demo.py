"""`mavform demo`: the paper's two scenarios end to end, set beside the paper's figures.

Both scenarios fly over the real path (sim-vehicle processes, MAVLink 2 over
loopback UDP, the traffic source, the manager). Each difference from the
paper comes with its cause, and the cause is measured, not asserted: three
in-process variants (no MAVLink, about a second each) isolate it:

- paper-s1 without avoidance: how close the paper's obstacle comes at all
  (at the text's 10 m/s it is no threat, docs/equations.md);
- paper-s1 at 20 m/s: the speed the paper's figures fit, which moves the
  manoeuvre to the paper's t = 50 s;
- paper-s2 with the fixed-gain baseline (``--no-ftc``): what the stuck
  aileron does without the MRAC.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mavform.outputs.files import read_timeseries
from mavform.outputs.metrics import paper_comparison
from mavform.running.inprocess import run_inprocess
from mavform.running.options import RunOptions
from mavform.running.runner import default_out_dir, run_scenario
from mavform.scenario.loader import Scenario, load_scenario

FOLLOWER_1 = 2
"""The paper's Follower-1 (sysid 2 in the bundled scenarios)."""
FOLLOWER_2 = 3
"""The paper's Follower-2, the faulty one in scenario 2."""
PAPER_FIGURE_SPEED_MPS = 20.0
"""The speed the paper's figures fit (about 3000 m in 200 s, docs/equations.md)."""


@dataclass(frozen=True)
class DemoRow:
    """One line of the comparison with the paper."""

    figure: str
    """What is compared."""
    ours: str
    """Our figure, with its unit."""
    paper: str
    """The paper's figure (read off its text and plots)."""
    why: str
    """The cause of the difference, with the measurement that shows it."""


@dataclass(frozen=True)
class Evidence:
    """In-process variants that isolate the causes of the differences."""

    s1_closest_without_avoidance_m: float | None
    """paper-s1, avoidance off: closest approach of the obstacle to a UAV."""
    s1_fast_start_s: float | None
    """paper-s1 at 20 m/s: when Follower-1's avoidance starts."""
    s1_fast_closest_m: float | None
    """paper-s1 at 20 m/s: closest approach of the obstacle."""
    s2_baseline_deviation_m: float | None
    """paper-s2 with the fixed-gain baseline: the faulty follower's deviation."""
    s2_baseline_recovered_s: float | None
    """paper-s2 with the fixed-gain baseline: when it regained its slot (None: never)."""


def gather_evidence(s1: Scenario, s2: Scenario) -> Evidence:
    """Run the three in-process variants (about 1 s each) and keep their figures."""
    without = run_inprocess(s1.with_avoidance(False)).metrics
    fast_s1 = dataclasses.replace(
        s1, leader=dataclasses.replace(s1.leader, speed_mps=PAPER_FIGURE_SPEED_MPS)
    )
    fast = run_inprocess(fast_s1)
    fast_cmp = paper_comparison(fast.rows, fast_s1, sysid=FOLLOWER_1)
    baseline = run_inprocess(s2.with_mrac(False)).metrics
    fault = baseline["faults"][0] if baseline["faults"] else {}
    return Evidence(
        s1_closest_without_avoidance_m=without["min_separation_m"]["uav_obstacle"],
        s1_fast_start_s=None if fast_cmp["window_s"] is None else fast_cmp["window_s"][0],
        s1_fast_closest_m=fast.metrics["min_separation_m"]["uav_obstacle"],
        s2_baseline_deviation_m=fault.get("max_deviation_m"),
        s2_baseline_recovered_s=fault.get("recovered_at_s"),
    )


def _m(value: float | None, unit: str = " m", digits: int = 1) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}{unit}"


def comparison_rows(
    s1: Scenario,
    rows_s1: Sequence[Any],
    metrics_s1: dict[str, Any],
    metrics_s2: dict[str, Any],
    evidence: Evidence,
) -> list[DemoRow]:
    """Our figures beside the paper's, each with its measured cause."""
    cmp1 = paper_comparison(rows_s1, s1, sysid=FOLLOWER_1)
    window = cmp1["window_s"]
    start = None if window is None else window[0]
    faults = [f for f in metrics_s2["faults"] if f["sysid"] == FOLLOWER_2]
    fault = faults[0] if faults else {}
    sep1 = metrics_s1["min_separation_m"]
    baseline = (
        "never regains its slot"
        if evidence.s2_baseline_recovered_s is None
        else f"regains it at {evidence.s2_baseline_recovered_s:.0f} s"
    )
    return [
        DemoRow(
            "S1 Follower-1 max |e_f| during avoidance",
            _m(cmp1["max_abs_e_f_m"]),
            "~2 m",
            "eq 13 gives v_v >= 0 only, and the turn away costs progress along the "
            "leader's track; the paper's force-to-command scaling is unstated (ours 1.5)",
        ),
        DemoRow(
            "S1 Follower-1 max |e_l| during avoidance",
            _m(cmp1["max_abs_e_l_m"]),
            "~25 m",
            "close to the paper: the lateral error is the avoidance turn itself",
        ),
        DemoRow(
            "S1 avoidance starts",
            _m(start, " s", 0),
            "~50 s",
            f"at the text's 10 m/s the obstacle reaches d_max later; at the "
            f"{PAPER_FIGURE_SPEED_MPS:.0f} m/s the paper's figures fit it starts at "
            f"{_m(evidence.s1_fast_start_s, ' s')} (in-process)",
        ),
        DemoRow(
            "S1 closest approach of the obstacle",
            _m(sep1["uav_obstacle"]),
            "avoided",
            f"without avoidance {_m(evidence.s1_closest_without_avoidance_m)} (in-process): "
            "at 10 m/s the paper's obstacle is no threat (at 20 m/s: "
            f"{_m(evidence.s1_fast_closest_m)} with avoidance); threat-obstacle is the "
            "scenario where it is",
        ),
        DemoRow(
            "S2 faulty Follower-2 max deviation",
            _m(fault.get("max_deviation_m")),
            "deviates",
            f"the MRAC absorbs the 20 deg stuck aileron; the fixed-gain baseline deviates "
            f"{_m(evidence.s2_baseline_deviation_m)} and {baseline} (in-process)",
        ),
        DemoRow(
            "S2 faulty Follower-2 back in its slot (< 2 m)",
            _m(fault.get("recovered_at_s"), " s", 0),
            "after a period",
            "never leaves the 2 m band, so it counts as recovered at the fault time",
        ),
        DemoRow(
            "S2 min separation between UAVs",
            _m(metrics_s2["min_separation_m"]["uav_uav"]),
            "F1 manoeuvres",
            "a deviation of a few metres never brings Follower-2 within d_max of Follower-1; "
            "threat-fault (a stuck rudder) is the scenario where it does",
        ),
    ]


def format_table(rows: Sequence[DemoRow]) -> str:
    """The comparison as plain text: a table, then one line of cause per row."""
    width = max(len(r.figure) for r in rows)
    lines = [f"{'figure':{width}s}  {'ours':>10s}  {'paper':>14s}"]
    lines += [f"{r.figure:{width}s}  {r.ours:>10s}  {r.paper:>14s}" for r in rows]
    lines.append("")
    lines.append("Differences and their causes:")
    lines += [f"- {r.figure}: {r.why}" for r in rows]
    return "\n".join(lines)


def format_markdown(rows: Sequence[DemoRow]) -> str:
    """The comparison as a Markdown table (for the README)."""

    def cell(text: str) -> str:
        return text.replace("|", "\\|")

    lines = ["| figure | ours | paper | why (measured) |", "| --- | --- | --- | --- |"]
    lines += [
        f"| {cell(r.figure)} | {cell(r.ours)} | {cell(r.paper)} | {cell(r.why)} |" for r in rows
    ]
    return "\n".join(lines)


@dataclass(frozen=True)
class DemoResult:
    """What the demo produced."""

    rows: list[DemoRow]
    """The comparison with the paper."""
    run_dirs: dict[str, Path]
    """Run directory of each scenario."""


def _fly_default(scenario: Scenario, out_dir: Path) -> dict[str, Any]:
    return run_scenario(scenario, out_dir, RunOptions())


def run_demo(
    runs_root: Path,
    run: Callable[[Scenario, Path], dict[str, Any]] | None = None,
) -> DemoResult:
    """Fly paper-s1 and paper-s2 end to end under ``runs_root`` and compare with the paper.

    ``run(scenario, out_dir) -> metrics`` flies one scenario (default:
    :func:`mavform.running.runner.run_scenario` with the default
    :class:`~mavform.running.options.RunOptions`); the CLI passes one
    that publishes on the bus.
    """
    fly = run if run is not None else _fly_default
    s1, s2 = load_scenario("paper-s1"), load_scenario("paper-s2")
    out1 = default_out_dir(s1.name, runs_root)
    m1 = fly(s1, out1)
    out2 = default_out_dir(s2.name, runs_root)
    m2 = fly(s2, out2)
    rows_s1 = read_timeseries(out1 / "timeseries.csv")
    evidence = gather_evidence(s1, s2)
    rows = comparison_rows(s1, rows_s1, m1, m2, evidence)
    return DemoResult(rows=rows, run_dirs={s1.name: out1, s2.name: out2})
