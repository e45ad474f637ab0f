"""How a follower far from its slot rejoins, by the heading it starts on and the rejoin turn rate.

In-process (Fleet physics), paper-s1 without its obstacle (the leader at
10 m/s turning 0.5 deg/s), with Follower-2 (sysid 3) started 110 m behind its slot
(north -210 m, east 100 m) on a heading ``HEADINGS_DEG`` off the leader's.
Flown under the paper's law and under the protected law (the default) with
``[avoidance] rejoin_turn_rate_dps`` at each of ``RATES_DPS`` (10 is the
default). Per flight: the largest distance from the slot (|e| from eq 2), the
lowest speed commanded and the largest bank in the first 20 s, when the follower came within 10 m
of its slot for good, and |e| at 30 s and 50 s.

This is what a user saw on real ArduPlane SITL (docs/porting.md): a follower
the pre-flight leaves far behind and turned away first falls further behind.
Eq 8 projects the PI's forward demand on the follower's heading, so while the
heading is more than about 60 deg off it asks for the speed band's minimum;
the protected law bounds the turn toward the slot at ``rejoin_turn_rate_dps``,
so that heading lasts. Writes tools/results/rejoin_sweep.json, prints a table.

    python tools/rejoin_sweep.py
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from mavform.running.inprocess import run_inprocess
from mavform.scenario.loader import parse_scenario

RESULTS = Path(__file__).resolve().parent / "results" / "rejoin_sweep.json"
HEADINGS_DEG = (0, 45, 90, 135, 180)
RATES_DPS = (10.0, 20.0, 30.0)
DURATION_S = 120.0
SETTLED_M = 10.0
FOLLOWER = 3

SCENARIO = """
[scenario]
name = "rejoin"
duration_s = {duration}
description = "paper-s1 without its obstacle, Follower-2 (sysid 3) 110 m behind its slot"

[avoidance]
rejoin_turn_rate_dps = {rate}

[leader]
sysid = 1
start = {{ north_m = 0.0, east_m = 0.0, heading_deg = 0.0 }}
speed_mps = 10.0
turn_rate_dps = 0.5

[[follower]]
sysid = 2
leader = 1
start = {{ north_m = -100.0, east_m = -100.0, heading_deg = 0.0 }}
slot = {{ forward_m = -100.0, lateral_m = -100.0 }}

[[follower]]
sysid = 3
leader = 1
start = {{ north_m = -210.0, east_m = 100.0, heading_deg = {heading} }}
slot = {{ forward_m = -100.0, lateral_m = 100.0 }}
"""


def fly(heading_deg: float, law: str, rate_dps: float) -> dict[str, Any]:
    """One flight: Follower-2's (sysid 3) rejoin figures."""
    text = SCENARIO.format(duration=DURATION_S, rate=rate_dps, heading=float(heading_deg))
    result = run_inprocess(parse_scenario(text, "<rejoin>"), law=law)
    rows = [r for r in result.rows if r.sysid == FOLLOWER]
    err = [(r.time_s, math.hypot(r.e_f_m or 0.0, r.e_l_m or 0.0), r.v_cmd_mps) for r in rows]
    peak_bank_deg = max(abs(math.degrees(r.bank_rad)) for r in rows if r.time_s <= 20.0)
    settled_s = None
    for t, e, _v in reversed(err):
        if e >= SETTLED_M:
            break
        settled_s = t
    at = {round(t, 3): e for t, e, _v in err}
    return {
        "heading_off_deg": heading_deg,
        "law": law,
        "rejoin_turn_rate_dps": rate_dps if law == "protected" else None,
        "worst_error_m": round(max(e for _t, e, _v in err), 2),
        "lowest_speed_cmd_first_20s_mps": round(min(v for t, _e, v in err if t <= 20.0), 2),
        "peak_bank_first_20s_deg": round(peak_bank_deg, 1),
        "within_10m_from_s": settled_s,
        "error_at_30s_m": round(at[30.0], 2),
        "error_at_50s_m": round(at[50.0], 2),
    }


def main() -> None:
    records: list[dict[str, Any]] = []
    for heading in HEADINGS_DEG:
        records.append(fly(heading, "paper", RATES_DPS[0]))
        records.extend(fly(heading, "protected", rate) for rate in RATES_DPS)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(
        json.dumps({"duration_s": DURATION_S, "follower": FOLLOWER, "records": records}, indent=2)
        + "\n",
        encoding="utf-8",
    )
    print(
        "| heading off | law | worst abs(e) | lowest v_cmd (20 s) | peak bank (20 s) "
        "| within 10 m from | e at 30 s | e at 50 s |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in records:
        law = r["law"] if r["law"] == "paper" else f"protected, {r['rejoin_turn_rate_dps']:g} deg/s"
        within = "-" if r["within_10m_from_s"] is None else f"{r['within_10m_from_s']:.1f} s"
        print(
            f"| {r['heading_off_deg']} deg | {law} | {r['worst_error_m']:.1f} m | "
            f"{r['lowest_speed_cmd_first_20s_mps']:.2f} m/s | "
            f"{r['peak_bank_first_20s_deg']:.0f} deg | {within} | "
            f"{r['error_at_30s_m']:.1f} m | {r['error_at_50s_m']:.1f} m |"
        )
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
