"""Assertions on a flown run (:class:`mavform.testing.runs.RunRecord`) with messages that say why.

- :func:`assert_separation_kept`: no two UAVs, and no UAV and obstacle, closer
  than a distance (default the scenario's ``avoidance.d_min_m``) at any tick;
- :func:`assert_in_slot`: a follower's formation error norm ``|(e_f, e_l)|``
  (eq 2) stays within a bound from a time on;
- :func:`assert_fault_recovered`: a fault's follower is back in its slot
  (metrics.json's ``recovered_at_s``), optionally within a time.

Each raises ``AssertionError`` naming the time, the vehicles and the figure,
so a failing test reads like a finding.
"""

from __future__ import annotations

import math

from mavform.outputs.metrics import RECOVERY_THRESHOLD_M
from mavform.testing.runs import RunRecord, separations, worst


def assert_separation_kept(run: RunRecord, min_m: float | None = None) -> float:
    """Every tick's closest pair is at least ``min_m`` apart; returns the smallest distance."""
    bound = run.scenario.avoidance.d_min_m if min_m is None else float(min_m)
    ticks = separations(run)
    if not ticks:
        raise AssertionError(f"{run.scenario.name}: no positions in the time series")
    t, a, b, d = worst(ticks)
    if not d >= bound:
        raise AssertionError(
            f"{run.scenario.name}: {a} and {b} came within {d:.2f} m at t = {t:.2f} s "
            f"(separation to keep: {bound:.2f} m)"
        )
    return d


def assert_in_slot(
    run: RunRecord, sysid: int, within_m: float = RECOVERY_THRESHOLD_M, from_s: float | None = None
) -> float:
    """Follower ``sysid``'s ``|(e_f, e_l)|`` stays within ``within_m`` from ``from_s`` on.

    ``from_s`` defaults to the last quarter of the run. Returns the largest
    error in that window.
    """
    t, err = run.errors_m(sysid)
    if not t:
        raise AssertionError(f"{run.scenario.name}: no rows of vehicle {sysid}")
    start = t[-1] * 0.75 if from_s is None else float(from_s)
    window = [(ti, e) for ti, e in zip(t, err, strict=True) if ti >= start - 1e-9]
    if not window:
        raise AssertionError(
            f"{run.scenario.name}: the run ends at {t[-1]:.1f} s, before {start} s"
        )
    bad = [(ti, e) for ti, e in window if not (math.isfinite(e) and e <= within_m)]
    if bad:
        ti, e = max(bad, key=lambda x: x[1] if math.isfinite(x[1]) else math.inf)
        raise AssertionError(
            f"{run.scenario.name}: follower {sysid} is {e:.2f} m from its slot at t = {ti:.2f} s "
            f"({len(bad)} of {len(window)} ticks from {start:.1f} s beyond {within_m} m)"
        )
    return max(e for _, e in window)


def assert_fault_recovered(
    run: RunRecord, sysid: int | None = None, within_s: float | None = None
) -> float:
    """The fault (of ``sysid``; default: every fault) is recovered from; returns the latest
    recovery time after its fault, s.

    Recovered means metrics.json's ``recovered_at_s``: the follower is back
    within 2 m of its slot and stays there to the end.
    """
    faults = [f for f in run.metrics.get("faults") or [] if sysid is None or f["sysid"] == sysid]
    if not faults:
        raise AssertionError(f"{run.scenario.name}: no fault of vehicle {sysid}")
    latest = 0.0
    for f in faults:
        rec = f.get("recovered_at_s")
        what = f"{run.scenario.name}: vehicle {f['sysid']}'s {f['actuator']} stuck at {f['at_s']} s"
        if rec is None:
            dev = f.get("max_deviation_m")
            raise AssertionError(f"{what} is never recovered from (max deviation {dev} m)")
        took = float(rec) - float(f["at_s"])
        if within_s is not None and took > within_s:
            raise AssertionError(f"{what} took {took:.1f} s to recover (allowed {within_s} s)")
        latest = max(latest, took)
    return latest
