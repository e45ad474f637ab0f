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

The runs fly the default avoidance law (``protected``). A second table sets
the paper's law alone (``--avoidance-law paper``) beside it on paper-s1, at
the text's 10 m/s and at the 20 m/s the paper's figures fit (in-process):
Follower-1's errors, peak bank and bank reversals in its encounter, when its
avoidance starts and how close the obstacle comes.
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


@dataclass(frozen=True)
class LawFigures:
    """paper-s1 under one avoidance law at one speed (in-process): Follower-1's encounter."""

    law: str
    """``paper`` (eq 9-13 alone) or ``protected`` (the default)."""
    speed_mps: float
    """The formation's speed, m/s."""
    max_abs_e_f_m: float | None
    """Follower-1's max |e_f| from the start of its avoidance to 20 s after its end, m."""
    max_abs_e_l_m: float | None
    """... and max |e_l|, m."""
    peak_bank_deg: float | None
    """Follower-1's peak |bank| in the encounter, deg."""
    bank_reversals: int | None
    """Reversals of its bank beyond 10 deg in the encounter (one turn away and back: <= 1)."""
    start_s: float | None
    """When its avoidance starts, s."""
    closest_m: float | None
    """Closest approach of the obstacle to any UAV, m."""


def law_figures(s1: Scenario, law: str, speed_mps: float) -> LawFigures:
    """Fly paper-s1 in-process under ``law`` at ``speed_mps``; Follower-1's figures."""
    s = dataclasses.replace(
        s1.with_law(law), leader=dataclasses.replace(s1.leader, speed_mps=speed_mps)
    )
    r = run_inprocess(s)
    cmp = paper_comparison(r.rows, s, sysid=FOLLOWER_1)
    eps = [e for e in r.metrics["avoidance"] if e["sysid"] == FOLLOWER_1]
    traffic = [e for e in eps if str(e["against"] or "").startswith("traffic-")]
    ep = (traffic or eps or [None])[0]
    return LawFigures(
        law=law,
        speed_mps=speed_mps,
        max_abs_e_f_m=cmp["max_abs_e_f_m"],
        max_abs_e_l_m=cmp["max_abs_e_l_m"],
        peak_bank_deg=None if ep is None else ep.get("peak_bank_deg"),
        bank_reversals=None if ep is None else ep.get("bank_reversals"),
        start_s=None if cmp["window_s"] is None else cmp["window_s"][0],
        closest_m=r.metrics["min_separation_m"]["uav_obstacle"],
    )


def law_comparison(s1: Scenario) -> list[LawFigures]:
    """The paper's law alone beside the default on paper-s1, at 10 m/s and 20 m/s."""
    return [
        law_figures(s1, law, speed)
        for speed in (s1.leader.speed_mps, PAPER_FIGURE_SPEED_MPS)
        for law in ("paper", "protected")
    ]


def format_law_table(figures: Sequence[LawFigures]) -> str:
    """The law comparison as a Markdown table, then the causes of the differences."""
    head = (
        "| paper-s1, Follower-1 | speed | max \\|e_f\\| | max \\|e_l\\| | peak bank "
        "| bank reversals | avoidance starts | closest approach |"
    )
    lines = [head, "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for f in figures:
        name = "paper's law alone" if f.law == "paper" else "default (protected)"
        rev = "n/a" if f.bank_reversals is None else str(f.bank_reversals)
        lines.append(
            f"| {name} | {f.speed_mps:.0f} m/s | {_m(f.max_abs_e_f_m)} | {_m(f.max_abs_e_l_m)} "
            f"| {_m(f.peak_bank_deg, ' deg', 0)} | {rev} | {_m(f.start_s, ' s', 1)} "
            f"| {_m(f.closest_m)} |"
        )
    lines += [
        "",
        "Why they differ (docs/outer-loop.md): the paper's law acts only inside d_max = 100 m "
        "and its lightly damped impedance (zeta about 0.32) with the obstacle flipping sides "
        "rings at the 60 deg bank limit; the default predicts the closest approach from the "
        "traffic's velocity and turns once, early, at up to 30 deg, with the side held for "
        "the encounter. Follower-1's forward error under the paper's law is not eq 13's "
        "v_v >= 0 (with v_v forced to 0 it is still 19.2 m at 10 m/s, tools/forward_error.py): "
        "the turn away puts Follower-1 about 34 deg off its leader's heading, where eq 8's "
        "M^-1 sends the along-track demand partly into the turn rate and the speed it "
        "commands (15 m/s) is not flown (12.2 m/s), so it falls behind its slot.",
    ]
    return "\n".join(lines)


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
    laws: Sequence[LawFigures] = (),
) -> list[DemoRow]:
    """Our figures (the default law) beside the paper's, each with its measured cause.

    ``laws`` (:func:`law_comparison`) quotes the paper's law alone where it explains a row.
    """
    alone = next((f for f in laws if f.law == "paper" and f.speed_mps == s1.leader.speed_mps), None)
    alone_e_f = "" if alone is None else f" (the paper's law alone: {_m(alone.max_abs_e_f_m)})"
    alone_e_l = "" if alone is None else f" (the paper's law alone: {_m(alone.max_abs_e_l_m)})"
    alone_start = "" if alone is None else f"; the paper's law alone {_m(alone.start_s, ' s')}"
    fast = next(
        (f for f in laws if f.law == "paper" and f.speed_mps == PAPER_FIGURE_SPEED_MPS), None
    )
    alone_fast = "" if fast is None else f", {_m(fast.closest_m)} with the paper's law alone"
    alone_fast_start = (
        "" if fast is None else f", the paper's law alone at {_m(fast.start_s, ' s')}"
    )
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
            "the default law turns once, early and at <= 30 deg bank, so Follower-1 stays "
            f"near its slot{alone_e_f}; the paper's law falls behind not because of eq 13's "
            "v_v >= 0 (forced to 0: still 19.2 m, tools/forward_error.py) but because at "
            "its turn's 34 deg heading error eq 8's M^-1 sends the along-track demand partly "
            "into the turn rate and the commanded speed is not flown",
        ),
        DemoRow(
            "S1 Follower-1 max |e_l| during avoidance",
            _m(cmp1["max_abs_e_l_m"]),
            "~25 m",
            f"the lateral error is the avoidance turn itself{alone_e_l}: the default's "
            "turn is gentler and starts earlier",
        ),
        DemoRow(
            "S1 avoidance starts",
            _m(start, " s", 0),
            "~50 s",
            "the default acts on the predicted closest approach (inside d_min + 10 m within "
            f"30 s), not on d_max{alone_start}; at the "
            f"{PAPER_FIGURE_SPEED_MPS:.0f} m/s the paper's figures fit the default starts at "
            f"{_m(evidence.s1_fast_start_s, ' s')}{alone_fast_start} (in-process)",
        ),
        DemoRow(
            "S1 closest approach of the obstacle",
            _m(sep1["uav_obstacle"]),
            "avoided",
            f"without avoidance {_m(evidence.s1_closest_without_avoidance_m)} (in-process): "
            "at 10 m/s the paper's obstacle is no threat (at 20 m/s: "
            f"{_m(evidence.s1_fast_closest_m)} with the default law{alone_fast}); "
            "threat-obstacle, threat-head-on, threat-leader and threat-crossing are the "
            "scenarios where it is",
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
            "threat-fault (a stuck rudder; under the paper's law) is the scenario where it does",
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
    laws: list[LawFigures] = dataclasses.field(default_factory=list)
    """paper-s1: the paper's law alone beside the default, 10 and 20 m/s (in-process)."""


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
    laws = law_comparison(s1)
    rows = comparison_rows(s1, rows_s1, m1, m2, evidence, laws)
    return DemoResult(rows=rows, run_dirs={s1.name: out1, s2.name: out2}, laws=laws)
