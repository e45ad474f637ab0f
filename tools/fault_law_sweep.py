"""The MRAC's stuck-aileron envelope under each avoidance law, in-process: how often it departs.

paper-s2 with Follower-2's aileron stuck at 20, 22, 25 and 30 deg, the fault
injected at every time from 5 to 60 s (``--step-s``, 1 s by default), flown
60 s past the fault, under three outer loops:

- ``paper``: the paper's law (``avoidance.law = "paper"``);
- ``protected``: the default protected law (a follower whose fault is
  reported flies its trim speed for ``avoidance.fault_trim_hold_s``, 2 s);
- ``cruise`` (25 deg only): a control that takes the outer loop out of the
  question, :class:`CruiseLaw` (every follower flies the leader's arc, one
  constant command, whatever happens). It does not hold the slot (the
  followers' arcs are translated copies of the leader's, so the slots
  drift), so only its departures count.

At 25 deg the default is also flown with other holds (``--holds``, 0 1 3 5
s; 0 is the law before the hold existed), and paper-s2 as bundled (20 deg at
60 s) with each: what the hold costs the paper's own case.

A vehicle has **departed** when it left the linear model's envelope and was
frozen there (its position does not change over the last second of the
run). For every case the faulty follower's peak deviation and the time it is
back within 2 m (``faults[0]`` of metrics.json) are kept too. With
``--speed-min-mps V`` the outer loop's speed band floor (``outer_loop.
speed_min_mps``, both laws) is raised to V for a second pass at 25 deg: the
speed floor tried as a fix.

Prints a table (departures per angle and law, which fault times depart under
one law only) and writes ``tools/results/fault_law_sweep.json``. About 10
min on 2 workers::

    python -m tools.fault_law_sweep [--step-s 1.0] [--workers 2] [--holds 0,1,3,5]
                                    [--speed-min-mps 8]
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import sys
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as a script: the repository root holds ``tools``
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mavform.laws.signals import Obstacle, VehicleState, VelocityCommand
from mavform.laws.spec import FormationSpec
from mavform.running.inprocess import run_inprocess
from mavform.scenario.loader import read_scenario_text, scenario_from_dict

RESULTS = Path(__file__).resolve().parent / "results" / "fault_law_sweep.json"
STUCK_DEG = (20.0, 22.0, 25.0, 30.0)
LAWS = ("paper", "protected")
CONTROL_DEG = 25.0
"""The stuck angle the cruise control and the speed-floor pass are flown at."""
NAMED_AT_S = (7.368, 30.0, 60.0)
"""The fault times of the first version of this sweep (7.368 s is injected at the 7.4 s tick)."""
FROZEN_S = 1.0
"""A departed vehicle's position is frozen: unchanged over this last stretch of the run, s."""


class CruiseLaw:
    """The control: every vehicle flies the leader's arc (v_L, omega_L), a constant command."""

    def __init__(self, scenario: FormationSpec, params: Mapping[str, Any]) -> None:
        self.speed_mps = float(scenario.leader.speed_mps)
        self.turn_rate_rps = float(scenario.leader.turn_rate_rps)
        self.sysids = scenario.sysids

    def step(
        self, t_s: float, states: Mapping[int, VehicleState], obstacles: Sequence[Obstacle]
    ) -> dict[int, VelocityCommand]:
        """The same command for every vehicle, every tick."""
        return {s: VelocityCommand(s, self.speed_mps, self.turn_rate_rps) for s in self.sysids}


Case = tuple[str, float, float, str, float | None, float | None, bool]
"""scenario text, fault time, stuck angle, law, speed floor, trim hold, as bundled."""


def _case(args: Case) -> dict[str, Any]:
    text, at_s, stuck_deg, law, speed_min_mps, hold_s, bundled = args
    data = tomllib.loads(text)
    if not bundled:
        data["scenario"]["duration_s"] = at_s + 60.0
        data["fault"][0]["stuck_deg"] = stuck_deg
        data["fault"][0]["at_s"] = at_s
    if hold_s is not None:
        data.setdefault("avoidance", {})["fault_trim_hold_s"] = hold_s
    if law == "cruise":
        data["law"] = {"class": "tools.fault_law_sweep:CruiseLaw"}
    else:
        data.setdefault("avoidance", {})["law"] = law
    if speed_min_mps is not None:
        data.setdefault("outer_loop", {})["speed_min_mps"] = speed_min_mps
    scenario = scenario_from_dict(data)
    result = run_inprocess(scenario)
    fault = result.metrics["faults"][0]
    sysid = fault["sysid"]
    track = [r for r in result.rows if r.sysid == sysid]
    end = track[-1]
    before = [r for r in track if r.time_s <= end.time_s - FROZEN_S][-1]
    frozen = (end.north_m, end.east_m) == (before.north_m, before.east_m)
    peak_bank = max(abs(r.bank_rad) for r in track if r.time_s >= at_s)
    return {
        "at_s": at_s,
        "stuck_deg": stuck_deg,
        "law": law,
        "speed_min_mps": speed_min_mps,
        "fault_trim_hold_s": hold_s,
        "bundled": bundled,
        "departed": frozen,
        "max_deviation_m": fault["max_deviation_m"],
        "recovered_at_s": fault["recovered_at_s"],
        "peak_bank_deg": math.degrees(peak_bank),
    }


def _summary(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    departed = [r["at_s"] for r in rows if r["departed"]]
    held = [r for r in rows if not r["departed"]]
    devs = [r["max_deviation_m"] for r in held if r["max_deviation_m"] is not None]
    back = [r["recovered_at_s"] - r["at_s"] for r in held if r["recovered_at_s"] is not None]
    return {
        "runs": len(rows),
        "departed": len(departed),
        "departed_at_s": departed,
        "max_deviation_m_held": max(devs) if devs else None,
        "longest_recovery_s": max(back) if back else None,
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--step-s", type=float, default=1.0, help="fault time step, s")
    parser.add_argument("--workers", type=int, default=2, help="processes")
    parser.add_argument("--speed-min-mps", type=float, default=None, help="speed floor pass")
    parser.add_argument("--holds", default="0,1,3,5", help="trim holds at 25 deg, s (or '')")
    args = parser.parse_args(argv)
    try:
        holds = [float(h) for h in args.holds.split(",") if h.strip()]
    except ValueError:
        holds = [-1.0]
    if not (args.step_s > 0.0 and args.workers >= 1 and all(h >= 0.0 for h in holds)):
        print(
            "fault_law_sweep: --step-s must be > 0, --workers >= 1, --holds numbers >= 0",
            file=sys.stderr,
        )
        return 2
    text, _source = read_scenario_text("paper-s2")
    n_times = math.floor(55.0 / args.step_s + 1e-9) + 1
    times = sorted({round(5.0 + k * args.step_s, 6) for k in range(n_times)} | set(NAMED_AT_S))
    cases: list[Case] = []
    for deg in STUCK_DEG:
        for law in LAWS:
            cases += [(text, t, deg, law, None, None, False) for t in times]
    cases += [(text, t, CONTROL_DEG, "cruise", None, None, False) for t in times]
    for hold in holds:
        cases += [(text, t, CONTROL_DEG, "protected", None, hold, False) for t in times]
    if args.speed_min_mps is not None:
        for law in LAWS:
            cases += [(text, t, CONTROL_DEG, law, args.speed_min_mps, None, False) for t in times]
    bundled_cases: list[Case] = [(text, 60.0, 20.0, "paper", None, None, True)]
    bundled_cases += [(text, 60.0, 20.0, "protected", None, h, True) for h in (None, *holds)]
    load_before = os.getloadavg()[0]
    with multiprocessing.get_context("fork").Pool(args.workers) as pool:
        rows = pool.map(_case, cases, chunksize=1)
        bundled = pool.map(_case, bundled_cases, chunksize=1)
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        floor = "" if r["speed_min_mps"] is None else f" floor {r['speed_min_mps']:g} m/s"
        tag = "" if r["fault_trim_hold_s"] is None else f" hold {r['fault_trim_hold_s']:g} s"
        groups.setdefault(f"{r['stuck_deg']:g} deg {r['law']}{floor}{tag}", []).append(r)
    summary = {key: _summary(g) for key, g in groups.items()}
    print(f"paper-s2, Follower-2 aileron stuck, {len(times)} fault times from 5 to 60 s")
    print(f"{'case':<34} {'departed':>9} {'max dev held':>13} {'longest back':>13}")
    for key, s in summary.items():
        dev = s["max_deviation_m_held"]
        back = s["longest_recovery_s"]
        dev_s = "-" if dev is None else f"{dev:.1f} m"
        back_s = "-" if back is None else f"{back:.1f} s"
        print(f"{key:<34} {s['departed']:>4} / {s['runs']:<3} {dev_s:>13} {back_s:>13}")
    pairs: dict[str, Any] = {}
    for deg in STUCK_DEG:
        paper = {r["at_s"]: r["departed"] for r in groups[f"{deg:g} deg paper"]}
        prot = {r["at_s"]: r["departed"] for r in groups[f"{deg:g} deg protected"]}
        pairs[f"{deg:g}"] = {
            "both": sum(paper[t] and prot[t] for t in times),
            "paper_only": [t for t in times if paper[t] and not prot[t]],
            "protected_only": [t for t in times if prot[t] and not paper[t]],
        }
        p = pairs[f"{deg:g}"]
        print(
            f"{deg:g} deg: both depart at {p['both']}, only the paper's law at "
            f"{len(p['paper_only'])}, only the default at {len(p['protected_only'])}"
        )
    print("paper-s2 as bundled (20 deg at 60 s): Follower-2's peak deviation, back within 2 m")
    for r in bundled:
        tag = "" if r["fault_trim_hold_s"] is None else f" hold {r['fault_trim_hold_s']:g} s"
        print(f"  {r['law']}{tag}: {r['max_deviation_m']:.2f} m, back at {r['recovered_at_s']} s")
    named = [
        r
        for r in rows
        if r["at_s"] in NAMED_AT_S and r["speed_min_mps"] is None and r["law"] != "cruise"
    ]
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "scenario": "paper-s2",
        "load_1min_before": load_before,
        "load_1min_after": os.getloadavg()[0],
        "fault_times_s": times,
        "summary": summary,
        "pairs": pairs,
        "named": named,
        "bundled": bundled,
        "rows": rows,
    }
    RESULTS.write_text(json.dumps(payload, indent=1) + "\n", encoding="utf-8")
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
