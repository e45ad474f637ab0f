"""The protected law's choices where the paper is silent, one at a time, and their effect.

In-process (Fleet physics), on paper-s1 (Follower-1's encounter with the
paper's obstacle) and threat-head-on (a 15 m/s obstacle head-on on
Follower-1): the default protected law, then the same law with one choice
undone: the paper's damping of Phi^-1 (Table I's K_D, zeta about 0.32); the
turn-rate scale of eq 13's output raised to the paper law's 1.5 rad/s per
unit; the look-ahead reduced to a 1 s horizon (the core eq 9-13 alone, acting
inside d_max), with the default and with the paper's damping; no margin over
d_min; the bank limit of the avoidance at the airframe's 60 deg. For each:
the closest approach of the obstacle, Follower-1's peak bank and bank
reversals beyond 10 deg in its encounter, and the largest final formation
error. Writes tools/results/avoidance_choices.json, prints a table.

    python tools/avoidance_choices.py
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mavform.running.inprocess import run_inprocess
from mavform.scenario.loader import Scenario, load_scenario

RESULTS = Path(__file__).resolve().parent / "results" / "avoidance_choices.json"
SCENARIOS = ("paper-s1", "threat-head-on")
VARIANTS: dict[str, dict[str, Any]] = {
    "default": {},
    "paper damping (zeta 0.32)": {"damping_ratio": 0.32},
    "turn scale 1.5 rad/s": {"turn_scale_rps": 1.5},
    "look-ahead 1 s (core alone)": {"horizon_s": 1.0, "member_horizon_s": 1.0},
    "core alone, paper damping": {"horizon_s": 1.0, "member_horizon_s": 1.0, "damping_ratio": 0.32},
    "no margin over d_min": {"margin_m": 0.0},
    "avoidance bank limit 60 deg": {"bank_limit_deg": 60.0},
}
"""Variant name -> the [avoidance] keys it changes from the default."""


def variant(s: Scenario, keys: dict[str, Any]) -> Scenario:
    """``s`` under the protected law with ``keys`` of [avoidance] changed."""
    av = dataclasses.replace(s.avoidance, law="protected", **keys)
    return dataclasses.replace(s, avoidance=av)


def measure(name: str, label: str) -> dict[str, Any]:
    """One scenario under one variant: the figures of the module docstring."""
    s = variant(load_scenario(name), VARIANTS[label])
    m = run_inprocess(s).metrics
    eps = [
        e
        for e in m["avoidance"]
        if e["sysid"] == 2 and str(e["against"] or "").startswith("traffic-")
    ]
    finals = [math.hypot(f["final_e_f_m"], f["final_e_l_m"]) for f in m["followers"].values()]
    return {
        "scenario": name,
        "variant": label,
        "keys": VARIANTS[label],
        "closest_m": m["min_separation_m"]["uav_obstacle"],
        "uav_uav_m": m["min_separation_m"]["uav_uav"],
        "peak_bank_deg": max((e["peak_bank_deg"] for e in eps), default=None),
        "bank_reversals": max((e["bank_reversals"] for e in eps), default=None),
        "max_final_error_m": max(finals) if finals else None,
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Measure every variant on every scenario, write the JSON, print the table."""
    del argv
    load = os.getloadavg()[0]
    records = [measure(n, v) for n in SCENARIOS for v in VARIANTS]
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    doc = {"tool": "avoidance_choices", "load_1m": [load, os.getloadavg()[0]], "records": records}
    RESULTS.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    print(f"{'scenario':<15} {'variant':<29} {'closest':>8} {'bank':>6} {'rev':>4} {'final':>6}")
    for r in records:
        bank = "-" if r["peak_bank_deg"] is None else f"{r['peak_bank_deg']:.0f}"
        rev = "-" if r["bank_reversals"] is None else str(r["bank_reversals"])
        print(
            f"{r['scenario']:<15} {r['variant']:<29} {r['closest_m']:>8.1f} {bank:>6} {rev:>4} "
            f"{r['max_final_error_m']:>6.2f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
