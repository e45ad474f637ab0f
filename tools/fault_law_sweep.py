"""The MRAC's stuck-aileron envelope under each avoidance law, in-process.

paper-s2 with Follower-2's aileron stuck at 10, 20, 25 and 30 deg at 7.4 s
(the formation still converging), 30 s and 60 s (the paper's time), flown
60 s past the fault under the paper's law (``avoidance.law = "paper"``) and
under the default protected law. Prints a table and writes
``tools/results/fault_law_sweep.json``: for each case and law the faulty
follower's peak deviation and the time it is back within 2 m (None: never,
it departs). Usage: ``python tools/fault_law_sweep.py``.
"""

from __future__ import annotations

import json
import os
import tomllib
from pathlib import Path
from typing import Any

from mavform.running.inprocess import run_inprocess
from mavform.scenario.loader import read_scenario_text, scenario_from_dict

RESULTS = Path(__file__).resolve().parent / "results" / "fault_law_sweep.json"
FAULT_TIMES_S = (7.368, 30.0, 60.0)
STUCK_DEG = (10.0, 20.0, 25.0, 30.0)
LAWS = ("paper", "protected")


def _case(text: str, at_s: float, stuck_deg: float, law: str) -> dict[str, Any]:
    data = tomllib.loads(text)
    data["scenario"]["duration_s"] = at_s + 60.0
    data["fault"][0]["stuck_deg"] = stuck_deg
    data["fault"][0]["at_s"] = at_s
    data.setdefault("avoidance", {})["law"] = law
    fault = run_inprocess(scenario_from_dict(data)).metrics["faults"][0]
    return {"max_deviation_m": fault["max_deviation_m"], "recovered_at_s": fault["recovered_at_s"]}


def main() -> int:
    text, _source = read_scenario_text("paper-s2")
    rows = []
    print(f"{'fault at':>9} {'stuck':>6} | {'paper law':>22} | {'protected (default)':>22}")
    for at_s in FAULT_TIMES_S:
        for deg in STUCK_DEG:
            row: dict[str, Any] = {"at_s": at_s, "stuck_deg": deg}
            cells = []
            for law in LAWS:
                r = _case(text, at_s, deg, law)
                row[law] = r
                back = r["recovered_at_s"]
                where = "departs" if back is None else f"back at {back:.1f} s"
                cells.append(f"{r['max_deviation_m']:7.1f} m, {where:>12}")
            rows.append(row)
            print(f"{at_s:>7.1f} s {deg:>4.0f}deg | {cells[0]:>22} | {cells[1]:>22}")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    payload = {"load_1min": os.getloadavg()[0], "scenario": "paper-s2", "rows": rows}
    RESULTS.write_text(json.dumps(payload, indent=2) + "\n", encoding="utf-8")
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
