"""Where paper-s1's forward error during avoidance comes from: v_v forced to zero, in-process.

Follower-1 falls about 20 m behind its slot while it avoids the paper's
obstacle under the paper's law. The README once blamed eq 13's ``v_v >= 0``.
This tool flies paper-s1 in-process (Fleet physics) under the paper's law
twice, once as printed and once with eq 13's speed increment ``v_v`` forced
to zero (the scalar kernel's source patched in memory, nothing on disk), and
once under the protected law; for each it prints Follower-1's largest
``|e_f|``, ``|e_l|`` in the avoidance window and, at the worst ``e_f``, the
heading error to the leader ``e_psi`` and the speeds. Writes
tools/results/forward_error.json.

    python tools/forward_error.py
"""

from __future__ import annotations

import json
import math
import sys
import types
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import mavform.laws.controller as controller_mod
import mavform.laws.interface as interface_mod
from mavform.outputs.metrics import paper_comparison
from mavform.running.inprocess import run_inprocess
from mavform.scenario.loader import load_scenario

RESULTS = Path(__file__).resolve().parent / "results" / "forward_error.json"
EQ13_V_V = "v_v = self.scale * max(y2, 0.0)"


def _controller_without_v_v() -> type:
    """FormationController whose scalar kernel (paper-s1's) commands v_v = 0."""
    source = Path(str(controller_mod.__file__)).read_text(encoding="utf-8")
    if source.count(EQ13_V_V) != 1:
        raise SystemExit("forward_error: the scalar kernel's v_v line moved; update the tool")
    mod = types.ModuleType("forward_error_controller")
    mod.__file__ = controller_mod.__file__
    sys.modules[mod.__name__] = mod
    exec(compile(source.replace(EQ13_V_V, "v_v = 0.0"), mod.__file__ or "", "exec"), mod.__dict__)
    cls: type = mod.FormationController
    return cls


def measure(law: str, v_v_zero: bool = False) -> dict[str, Any]:
    """Follower-1's errors in paper-s1's avoidance window under ``law``."""
    s = load_scenario("paper-s1").with_law(law)
    original = interface_mod.FormationController
    if v_v_zero:
        interface_mod.FormationController = _controller_without_v_v()  # type: ignore[misc,assignment]
    try:
        rows = run_inprocess(s).rows
    finally:
        interface_mod.FormationController = original  # type: ignore[misc]
    cmp = paper_comparison(rows, s, sysid=2)
    lo, hi = cmp["window_s"]
    mine = [r for r in rows if r.sysid == 2 and lo <= r.time_s <= hi and r.e_f_m is not None]
    lead = {r.time_s: r for r in rows if r.sysid == 1}
    worst = min(mine, key=lambda r: r.e_f_m if r.e_f_m is not None else math.inf)
    e_psi = math.remainder(worst.heading_rad - lead[worst.time_s].heading_rad, 2 * math.pi)
    return {
        "law": law,
        "v_v": "zero" if v_v_zero else "eq 13",
        "window_s": [lo, hi],
        "max_abs_e_f_m": cmp["max_abs_e_f_m"],
        "max_abs_e_l_m": cmp["max_abs_e_l_m"],
        "worst_e_f_m": worst.e_f_m,
        "worst_at_s": worst.time_s,
        "e_psi_deg_at_worst": math.degrees(e_psi),
        "v_star_mps_at_worst": worst.v_star_mps,
        "v_v_mps_at_worst": worst.v_v_mps,
        "speed_mps_at_worst": worst.speed_mps,
        "max_v_v_mps": max(r.v_v_mps or 0.0 for r in mine),
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Measure, write the JSON, print the table."""
    del argv
    records = [measure("paper"), measure("paper", v_v_zero=True), measure("protected")]
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(
        json.dumps({"tool": "forward_error", "records": records}, indent=1) + "\n",
        encoding="utf-8",
    )
    print(f"{'law':<10} {'v_v':<6} {'|e_f|':>7} {'|e_l|':>7} {'e_psi':>7} {'v*':>6} {'v':>6}")
    for r in records:
        print(
            f"{r['law']:<10} {r['v_v']:<6} {r['max_abs_e_f_m']:>7.1f} {r['max_abs_e_l_m']:>7.1f} "
            f"{r['e_psi_deg_at_worst']:>7.1f} {r['v_star_mps_at_worst']:>6.2f} "
            f"{r['speed_mps_at_worst']:>6.2f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
