"""Benchmark: the avoidance envelope, swept in-process, paper law alone beside the default.

Each encounter is the paper's formation (leader and two followers in their
slots at (-100, -100) and (-100, +100), 10 m/s, Table I parameters) flying
in-process with the Fleet physics (mavform.running.inprocess), and one
obstacle on a straight line at constant velocity aimed at one UAV ("the
target"):

- **bearing** (every 15 deg): the relative bearing, from the target's course,
  at which the obstacle approaches; on a collision course it stays there
  (constant bearing, decreasing range);
- **speed** (0.5, 1.0 and 1.5 x the UAV's speed): the obstacle's ground
  speed. A slower obstacle can only meet the UAV from ahead (|sin bearing| <=
  speed ratio, two courses each); one at the same speed never from abeam or
  behind. Combinations that cannot meet are counted, not flown;
- **miss** (-50, -25, 0, 25, 50 m): where the obstacle would pass the target
  flying without avoidance (0: a collision), d_min = 50 m at most;
- **target**: the leader, Follower-1 and Follower-2;
- **leader turn**: the leader flying straight, or turning at 1.5 deg/s;
- **first report**: ``--report-s`` (default 30 s) before the obstacle's
  closest approach to the first member it meets (its line passes within
  150 m of that member's track; usually the target).

The closest approach is placed at ``--cpa-s`` (70 s) on the target's own
trajectory flown without any obstacle, so every law meets the same obstacle.
The figure of merit is the smallest separation between the obstacle and any
UAV, and between UAVs, over the whole run (the obstacle may go on to meet
another member), against d_min = 50 m.

Writes tools/results/bench_encounters.json and prints the distribution for
each law. ``--quick`` flies a subset (every 45 deg, speeds 1.0 and 1.5, miss
0 and 25 m, one leader turn) for development.

    python tools/bench_encounters.py [--quick] [--workers 2] [--laws paper,protected]
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import math
import os
import platform
import statistics
import sys
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from mavform.outputs.metrics import bank_reversals
from mavform.running.inprocess import run_inprocess
from mavform.scenario.loader import ObstacleConfig, Scenario, load_scenario
from mavlayer.clock import wall_s

RESULTS = Path(__file__).resolve().parent / "results" / "bench_encounters.json"
D_MIN_M = 50.0
BEARINGS_DEG = tuple(range(0, 360, 15))
SPEED_RATIOS = (0.5, 1.0, 1.5)
MISSES_M = (-50.0, -25.0, 0.0, 25.0, 50.0)
TARGETS = (1, 2, 3)
LEADER_TURNS_DPS = (0.0, 1.5)
NAMES = {1: "leader", 2: "Follower-1", 3: "Follower-2"}


@dataclasses.dataclass(frozen=True)
class Encounter:
    """One sampled encounter of the envelope."""

    target: int
    bearing_deg: float
    speed_ratio: float
    course: int
    """0, or 1 for the second course a slower obstacle can meet the target on."""
    miss_m: float
    leader_turn_dps: float
    report_s: float
    cpa_s: float

    @property
    def label(self) -> str:
        """Short name for tables."""
        c = "b" if self.course else ""
        return (
            f"{NAMES[self.target]} brg {self.bearing_deg:.0f}{c} x{self.speed_ratio:g} "
            f"miss {self.miss_m:+.0f} turn {self.leader_turn_dps:g}"
        )


def base_scenario(leader_turn_dps: float, duration_s: float, speed_mps: float = 10.0) -> Scenario:
    """paper-s1's formation without its obstacle, the leader on the given turn."""
    s = load_scenario("paper-s1")
    return dataclasses.replace(
        s,
        info=dataclasses.replace(s.info, name="encounter", duration_s=duration_s),
        leader=dataclasses.replace(s.leader, turn_rate_dps=leader_turn_dps, speed_mps=speed_mps),
        obstacles=(),
    )


def closing_speeds(bearing_rad: float, ratio: float, speed_mps: float) -> list[float]:
    """Relative speeds |w| at which an obstacle of ``ratio`` x speed approaches from the bearing.

    With the UAV at ``v`` on course 0 and the relative velocity ``w`` pointing
    from the bearing toward the UAV, ``|v + w| = ratio v`` gives
    ``|w| = v (cos b +- sqrt(ratio^2 - sin^2 b))``; only positive roots meet.
    """
    c, s = math.cos(bearing_rad), math.sin(bearing_rad)
    disc = ratio * ratio - s * s
    if disc < 0.0:
        return []
    root = math.sqrt(disc)
    out = [speed_mps * (c + root), speed_mps * (c - root)]
    return sorted({round(r, 9) for r in out if r > 1e-6}, reverse=True)


def envelope(
    bearings: Sequence[float] = BEARINGS_DEG,
    ratios: Sequence[float] = SPEED_RATIOS,
    misses: Sequence[float] = MISSES_M,
    targets: Sequence[int] = TARGETS,
    turns: Sequence[float] = LEADER_TURNS_DPS,
    report_s: float = 30.0,
    cpa_s: float = 70.0,
    speed_mps: float = 10.0,
) -> tuple[list[Encounter], int]:
    """The sampled encounters, and how many combinations cannot meet at all."""
    out: list[Encounter] = []
    impossible = 0
    for turn in turns:
        for target in targets:
            for b in bearings:
                for k in ratios:
                    roots = closing_speeds(math.radians(b), k, speed_mps)
                    if not roots:
                        impossible += 1
                        continue
                    for course in range(len(roots)):
                        for m in misses:
                            out.append(Encounter(target, b, k, course, m, turn, report_s, cpa_s))
    return out, impossible


_NOMINAL: dict[tuple[float, float, float], dict[int, np.ndarray]] = {}


def nominal_tracks(leader_turn_dps: float, duration_s: float, speed_mps: float) -> dict[int, Any]:
    """Every UAV's rows ``(t, north, east, heading, speed)`` flown without an obstacle."""
    key = (leader_turn_dps, duration_s, speed_mps)
    if key not in _NOMINAL:
        s = base_scenario(leader_turn_dps, duration_s, speed_mps)
        rows = run_inprocess(s, law="paper").rows
        tracks: dict[int, list[tuple[float, ...]]] = {}
        for r in rows:
            tracks.setdefault(r.sysid, []).append(
                (r.time_s, r.north_m, r.east_m, r.heading_rad, r.speed_mps)
            )
        _NOMINAL[key] = {sid: np.array(v) for sid, v in tracks.items()}
    return _NOMINAL[key]


MEMBER_CONCERN_M = 150.0
"""A member the obstacle's line passes closer than this counts for the first report, m."""


def encounter_scenario(e: Encounter, duration_s: float, speed_mps: float = 10.0) -> Scenario:
    """The scenario of encounter ``e``: the obstacle placed on the target's nominal track.

    It is first reported ``report_s`` before its closest approach to the first
    member whose nominal track it passes within :data:`MEMBER_CONCERN_M` (the
    target, or one it meets on the way), or at t = 0 when that approach comes
    sooner than ``report_s`` (then the sample is outside the envelope:
    :func:`first_member_cpa_s`).
    """
    start_n, start_e, on, oe, first = _placement(e, duration_s, speed_mps)
    ob = ObstacleConfig(
        north_m=start_n,
        east_m=start_e,
        north_mps=on,
        east_mps=oe,
        icao_address=0xE00001,
        reported_from_s=max(0.0, first - e.report_s),
    )
    return dataclasses.replace(
        base_scenario(e.leader_turn_dps, duration_s, speed_mps), obstacles=(ob,)
    )


def first_member_cpa_s(e: Encounter, duration_s: float, speed_mps: float = 10.0) -> float:
    """When the obstacle of ``e`` passes closest to the first member it meets, s.

    A sample is inside the stated envelope only if this is at least ``report_s``
    (it is first reported ``report_s`` before it).
    """
    return _placement(e, duration_s, speed_mps)[4]


def _placement(
    e: Encounter, duration_s: float, speed_mps: float
) -> tuple[float, float, float, float, float]:
    """(start north, start east, velocity north, velocity east, first member CPA time)."""
    tracks = nominal_tracks(e.leader_turn_dps, duration_s, speed_mps)
    tr = tracks[e.target]
    k = int(np.argmin(np.abs(tr[:, 0] - e.cpa_s)))
    _, n, east, psi, v = tr[k]
    b = math.radians(e.bearing_deg)
    w = closing_speeds(b, e.speed_ratio, speed_mps)[e.course]
    ux, uy = math.cos(psi + b), math.sin(psi + b)  # toward the obstacle
    wn, we = -w * ux, -w * uy  # relative velocity: from the obstacle toward the target
    on, oe = v * math.cos(psi) + wn, v * math.sin(psi) + we
    # Offset across the relative track: positive passes the target's right-hand side.
    px, py = -uy, ux
    cn, ce = n + e.miss_m * px, east + e.miss_m * py
    start_n, start_e = cn - on * e.cpa_s, ce - oe * e.cpa_s
    first = e.cpa_s
    for track in tracks.values():
        t = track[:, 0]
        d = np.hypot(start_n + on * t - track[:, 1], start_e + oe * t - track[:, 2])
        j = int(np.argmin(d))
        if d[j] < MEMBER_CONCERN_M:
            first = min(first, float(t[j]))
    return float(start_n), float(start_e), float(on), float(oe), first


def fly(args: tuple[Encounter, str, float, float]) -> dict[str, Any]:
    """Fly one encounter under one law; its figures."""
    e, law, duration_s, speed_mps = args
    s = encounter_scenario(e, duration_s, speed_mps)
    r = run_inprocess(s, law=law)
    m = r.metrics
    seps = [x for x in m["min_separation_m"].values() if x is not None]
    banks: dict[int, list[float]] = {}
    t_report = s.obstacles[0].reported_from_s
    for row in r.rows:
        if row.time_s >= t_report:  # the encounter, not the start from the slots
            banks.setdefault(row.sysid, []).append(math.degrees(row.bank_rad))
    reversals = {sid: bank_reversals(b, 10.0) for sid, b in banks.items()}
    finals = [
        math.hypot(f["final_e_f_m"], f["final_e_l_m"])
        for f in m["followers"].values()
        if f["final_e_f_m"] is not None and f["final_e_l_m"] is not None
    ]
    first = first_member_cpa_s(e, duration_s, speed_mps)
    return {
        "encounter": dataclasses.asdict(e),
        "label": e.label,
        "law": law,
        "first_member_cpa_s": first,
        "in_envelope": first >= e.report_s - 1e-9,
        "min_separation_m": min(seps) if seps else None,
        "uav_obstacle_m": m["min_separation_m"]["uav_obstacle"],
        "uav_uav_m": m["min_separation_m"]["uav_uav"],
        "peak_bank_deg": max(max(abs(x) for x in b) for b in banks.values()),
        "max_bank_reversals": max(reversals.values()) if reversals else 0,
        "final_error_m": max(finals) if finals else None,
        "wall_s": r.wall_s,
    }


def summarise(records: Sequence[dict[str, Any]], law: str) -> dict[str, Any]:
    """Distribution of the minimum separations of one law."""
    seps = sorted(r["min_separation_m"] for r in records if r["law"] == law)
    if not seps:
        return {"law": law, "n": 0}
    below = [r for r in records if r["law"] == law and r["min_separation_m"] < D_MIN_M]
    q = np.percentile(seps, [0, 5, 25, 50])
    return {
        "law": law,
        "n": len(seps),
        "min_m": float(q[0]),
        "p5_m": float(q[1]),
        "p25_m": float(q[2]),
        "median_m": float(q[3]),
        "below_d_min": len(below),
        "below_d_min_by_target": {
            NAMES[t]: sum(1 for r in below if r["encounter"]["target"] == t) for t in TARGETS
        },
        "worst": [r["label"] for r in sorted(below, key=lambda r: r["min_separation_m"])[:10]],
        "max_bank_reversals": max(r["max_bank_reversals"] for r in records if r["law"] == law),
        "median_peak_bank_deg": statistics.median(
            r["peak_bank_deg"] for r in records if r["law"] == law
        ),
        "final_error_over_2m": sum(
            1
            for r in records
            if r["law"] == law and r["final_error_m"] is not None and r["final_error_m"] >= 2.0
        ),
    }


def histogram(records: Sequence[dict[str, Any]], law: str) -> list[tuple[str, int]]:
    """Counts of minimum separation per 10 m bin (and >= 100 m)."""
    edges = [0, 10, 20, 30, 40, 50, 60, 70, 80, 100]
    seps = [r["min_separation_m"] for r in records if r["law"] == law]
    out = []
    for lo, hi in itertools.pairwise(edges):
        out.append((f"{lo}-{hi} m", sum(1 for x in seps if lo <= x < hi)))
    out.append((">= 100 m", sum(1 for x in seps if x >= 100)))
    return out


def _jobs(
    encounters: Sequence[Encounter],
    laws: Sequence[str],
    duration_s: float,
    speed_mps: float,
    paper_turns: Sequence[float] | None = None,
) -> Iterator[tuple[Encounter, str, float, float]]:
    for e in encounters:
        for law in laws:
            if law == "paper" and paper_turns is not None and e.leader_turn_dps not in paper_turns:
                continue
            yield (e, law, duration_s, speed_mps)


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(x) for x in text.split(",") if x.strip())


def annotate(path: Path) -> int:
    """Mark every record of the JSON at ``path`` in or outside the envelope; resummarise."""
    doc = json.loads(path.read_text(encoding="utf-8"))
    duration_s = doc["cpa_s"] + doc["after_s"]
    for r in doc["records"]:
        e = Encounter(**r["encounter"])
        first = first_member_cpa_s(e, duration_s, doc["speed_mps"])
        r["first_member_cpa_s"] = first
        r["in_envelope"] = first >= e.report_s - 1e-9
    laws = [s["law"] for s in doc["summary"]]
    doc["summary_in_envelope"] = [
        summarise([r for r in doc["records"] if r["in_envelope"]], law) for law in laws
    ]
    path.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    for s in doc["summary_in_envelope"]:
        if s["n"]:
            print(
                f"in the envelope, {s['law']:<10} n {s['n']:>4}  min {s['min_m']:6.1f} m  "
                f"< d_min {s['below_d_min']}"
            )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run the sweep, write the JSON, print the table."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="a subset, for development")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--laws", default="paper,protected")
    p.add_argument("--report-s", type=float, default=30.0, help="first report before CPA, s")
    p.add_argument("--cpa-s", type=float, default=70.0, help="time of the closest approach, s")
    p.add_argument("--after-s", type=float, default=70.0, help="flown after the CPA, s")
    p.add_argument("--speed", type=float, default=10.0, help="the formation's speed, m/s")
    p.add_argument("--misses", default=None, help="miss distances, m (default -50,-25,0,25,50)")
    p.add_argument("--targets", default=None, help="target sysids (default 1,2,3)")
    p.add_argument("--turns", default=None, help="leader turn rates, deg/s (default 0,1.5)")
    p.add_argument(
        "--paper-turns", default=None, help="fly the paper's law only at these leader turns"
    )
    p.add_argument("--out", type=Path, default=RESULTS)
    p.add_argument(
        "--annotate",
        action="store_true",
        help="fly nothing: mark --out's records in or outside the envelope (first report "
        "at least --report-s before the first member's closest approach) and resummarise",
    )
    args = p.parse_args(argv)
    if args.annotate:
        return annotate(args.out)
    laws = [x.strip() for x in args.laws.split(",") if x.strip()]
    if args.quick:
        encounters, impossible = envelope(
            bearings=range(0, 360, 45),
            ratios=(1.0, 1.5),
            misses=_floats(args.misses) if args.misses else (0.0, 25.0),
            targets=tuple(int(x) for x in _floats(args.targets)) if args.targets else TARGETS,
            turns=_floats(args.turns) if args.turns else (0.0,),
            report_s=args.report_s,
            cpa_s=args.cpa_s,
            speed_mps=args.speed,
        )
    else:
        encounters, impossible = envelope(
            misses=_floats(args.misses) if args.misses else MISSES_M,
            targets=tuple(int(x) for x in _floats(args.targets)) if args.targets else TARGETS,
            turns=_floats(args.turns) if args.turns else LEADER_TURNS_DPS,
            report_s=args.report_s,
            cpa_s=args.cpa_s,
            speed_mps=args.speed,
        )
    duration_s = args.cpa_s + args.after_s
    for turn in sorted({e.leader_turn_dps for e in encounters}):
        nominal_tracks(turn, duration_s, args.speed)  # once, before the pool forks
    load_start = os.getloadavg()[0]
    start = wall_s()
    paper_turns = _floats(args.paper_turns) if args.paper_turns else None
    jobs = list(_jobs(encounters, laws, duration_s, args.speed, paper_turns))
    # Collision courses first, then wider misses: a sweep stopped early (its JSON is
    # written every few runs, "complete": false) holds the hardest encounters.
    jobs.sort(key=lambda j: (abs(j[0].miss_m), j[0].leader_turn_dps))
    records: list[dict[str, Any]] = []

    def document(complete: bool) -> dict[str, Any]:
        flown = {(r["encounter"]["miss_m"], r["encounter"]["leader_turn_dps"]) for r in records}
        return {
            "benchmark": "bench_encounters",
            "python": platform.python_version(),
            "numpy": np.__version__,
            "machine": platform.machine(),
            "quick": args.quick,
            "argv": list(argv) if argv is not None else sys.argv[1:],
            "complete": complete,
            "planned_runs": len(jobs),
            "load_1m": [load_start, os.getloadavg()[0]],
            "misses_m": sorted({e.miss_m for e in encounters}),
            "misses_flown_m": sorted({m for m, _ in flown}),
            "leader_turns_dps": sorted({e.leader_turn_dps for e in encounters}),
            "paper_turns_dps": None if paper_turns is None else list(paper_turns),
            "speed_mps": args.speed,
            "report_s": args.report_s,
            "cpa_s": args.cpa_s,
            "after_s": args.after_s,
            "d_min_m": D_MIN_M,
            "encounters": len(encounters),
            "impossible_combinations": impossible,
            "wall_s": wall_s() - start,
            "summary": [summarise(records, law) for law in laws],
            "summary_in_envelope": [
                summarise([r for r in records if r.get("in_envelope")], law) for law in laws
            ],
            "histogram": {law: histogram(records, law) for law in laws},
            "records": sorted(records, key=lambda r: (r["label"], r["law"])),
        }

    args.out.parent.mkdir(parents=True, exist_ok=True)

    def save(complete: bool) -> dict[str, Any]:
        doc = document(complete)
        args.out.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
        return doc

    if args.workers > 1:
        with ProcessPoolExecutor(max_workers=args.workers) as pool:
            for k, rec in enumerate(pool.map(fly, jobs, chunksize=2), 1):
                records.append(rec)
                if k % 10 == 0:
                    save(False)
    else:
        for k, job in enumerate(jobs, 1):
            records.append(fly(job))
            if k % 10 == 0:
                save(False)
    doc = save(True)
    elapsed = doc["wall_s"]
    summary = doc["summary"]
    print(
        f"{len(encounters)} encounters ({impossible} combinations cannot meet), "
        f"{len(records)} runs in {elapsed:.0f} s (load {load_start:.1f} -> "
        f"{os.getloadavg()[0]:.1f})"
    )
    print(f"{'law':<10} {'n':>5} {'min':>7} {'p5':>7} {'p25':>7} {'median':>7} {'< d_min':>8}")
    for s in summary:
        if s["n"]:
            print(
                f"{s['law']:<10} {s['n']:>5} {s['min_m']:>7.1f} {s['p5_m']:>7.1f} "
                f"{s['p25_m']:>7.1f} {s['median_m']:>7.1f} {s['below_d_min']:>8}"
            )
    for law in laws:
        print(f"\n{law}: minimum separation, count per bin")
        for name, count in histogram(records, law):
            print(f"  {name:>10} {count:>5}")
        s = next(x for x in summary if x["law"] == law)
        if s.get("worst"):
            print("  worst:", *s["worst"][:5], sep="\n    ")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
