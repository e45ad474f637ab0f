"""The demo's comparison with the paper: figures taken from the runs, causes measured."""

from __future__ import annotations

import math

import pytest

from mavform.outputs.metrics import paper_comparison
from mavform.running.demo import comparison_rows, format_markdown, format_table, gather_evidence
from mavform.running.inprocess import run_inprocess
from mavform.scenario.loader import load_scenario


@pytest.fixture(scope="module")
def demo_inputs():
    s1, s2 = load_scenario("paper-s1"), load_scenario("paper-s2")
    r1, r2 = run_inprocess(s1), run_inprocess(s2)
    return s1, s2, r1, r2, gather_evidence(s1, s2)


def test_evidence_isolates_the_causes(demo_inputs) -> None:
    s1, _s2, r1, r2, ev = demo_inputs
    # At the text's 10 m/s the paper's obstacle stays outside d_min even without avoidance.
    assert ev.s1_closest_without_avoidance_m is not None
    assert ev.s1_closest_without_avoidance_m > s1.avoidance.d_min_m
    # At 20 m/s the manoeuvre moves earlier, toward the paper's ~50 s.
    ours = paper_comparison(r1.rows, s1, sysid=2)["window_s"][0]
    assert ev.s1_fast_start_s is not None and ev.s1_fast_start_s < ours - 10.0
    # Without the MRAC the stuck aileron costs far more than with it.
    with_mrac = r2.metrics["faults"][0]["max_deviation_m"]
    assert ev.s2_baseline_deviation_m is not None
    assert ev.s2_baseline_deviation_m > 300.0 * with_mrac  # measured 1,202 m / 1.105 m


def test_rows_carry_the_run_figures(demo_inputs) -> None:
    s1, _s2, r1, r2, ev = demo_inputs
    rows = comparison_rows(s1, r1.rows, r1.metrics, r2.metrics, ev)
    by_figure = {r.figure: r for r in rows}
    cmp1 = paper_comparison(r1.rows, s1, sysid=2)
    e_f = by_figure["S1 Follower-1 max |e_f| during avoidance"].ours
    assert math.isclose(float(e_f.split()[0]), cmp1["max_abs_e_f_m"], abs_tol=0.05)
    dev = by_figure["S2 faulty Follower-2 max deviation"]
    assert math.isclose(
        float(dev.ours.split()[0]), r2.metrics["faults"][0]["max_deviation_m"], abs_tol=0.05
    )
    # Every row explains itself, and the causes quote the measured evidence.
    assert all(r.why for r in rows)
    assert f"{ev.s1_fast_start_s:.1f} s" in by_figure["S1 avoidance starts"].why
    text, md = format_table(rows), format_markdown(rows)
    assert "Differences and their causes:" in text
    assert md.count("\n") == len(rows) + 1


@pytest.mark.slow
def test_the_paper_law_alone_beside_the_default() -> None:
    from mavform.running.demo import format_law_table, law_comparison

    s1 = load_scenario("paper-s1")
    figures = {(f.law, f.speed_mps): f for f in law_comparison(s1)}
    assert set(figures) == {(law, v) for law in ("paper", "protected") for v in (10.0, 20.0)}
    for speed in (10.0, 20.0):
        paper, default = figures["paper", speed], figures["protected", speed]
        # measured: paper 4 reversals, 59/61 deg; default 0 reversals, 11/25 deg
        assert paper.bank_reversals is not None and paper.bank_reversals >= 3
        assert paper.peak_bank_deg is not None and paper.peak_bank_deg > 50.0
        assert default.bank_reversals is not None and default.bank_reversals <= 1
        assert default.peak_bank_deg is not None and default.peak_bank_deg <= 35.0
        # measured: the default starts 29 s / 28 s earlier and keeps 70.0 m / 59.8 m
        assert default.start_s is not None and paper.start_s is not None
        assert default.start_s < paper.start_s - 15.0
        assert default.closest_m is not None and default.closest_m >= s1.avoidance.d_min_m
    assert figures["paper", 20.0].closest_m < s1.avoidance.d_min_m  # measured 27.0 m
    assert format_law_table(list(figures.values())).count("\n| ") == 5
