"""The protected law's rejoin from far off the slot (tools/rejoin_sweep.py, docs/outer-loop.md).

A follower started 110 m behind its slot and turned 135 deg away first falls
further behind under the default rejoin turn rate (10 deg/s), because eq 8
asks for the band's minimum speed while its heading is far off; a higher
rejoin rate shortens that. These pin the mechanism the docs quote.
"""

from __future__ import annotations

from tools.rejoin_sweep import fly


def test_a_follower_turned_away_first_falls_further_behind_at_the_default_rejoin_rate() -> None:
    r = fly(135, "protected", 10.0)
    assert r["lowest_speed_cmd_first_20s_mps"] == 5.0  # the speed band's minimum
    assert r["worst_error_m"] > 190.0  # measured 209.9 m; it started 110 m off
    assert r["within_10m_from_s"] is not None and 25.0 < r["within_10m_from_s"] < 40.0
    assert r["error_at_50s_m"] < 5.0


def test_a_faster_rejoin_turn_loses_less_and_settles_sooner() -> None:
    slow, fast = fly(135, "protected", 10.0), fly(135, "protected", 30.0)
    assert fast["worst_error_m"] < 160.0  # measured 147.2 m
    assert fast["worst_error_m"] < slow["worst_error_m"] - 40.0
    assert fast["within_10m_from_s"] < slow["within_10m_from_s"] - 8.0
    assert fast["peak_bank_first_20s_deg"] > slow["peak_bank_first_20s_deg"]


def test_the_paper_law_turns_back_at_its_bank_limit() -> None:
    r = fly(135, "paper", 10.0)
    assert r["peak_bank_first_20s_deg"] >= 59.0  # the airframe's 60 deg limit
    assert r["worst_error_m"] < 130.0  # measured 124.7 m
