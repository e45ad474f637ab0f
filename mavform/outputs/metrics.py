"""metrics.json from a run's time series (docs/scenarios.md, "metrics.json").

Input rows are the columns of timeseries.csv (:data:`mavform.outputs.files.TIMESERIES_COLUMNS`),
as dicts (``read_timeseries``), :class:`mavform.outputs.files.TimeseriesRow`
objects, or the file as :class:`mavform.outputs.columns.TimeseriesColumns` (at
scale: the same values in a fraction of the memory); obstacle positions come
from the scenario's straight-line tracks.
Definitions where the paper is silent:

- ``followers.*.max_abs_e_*_m`` are taken after ``settle_s`` (default 30 s),
  so the initial convergence from the start positions (an e_f of D = 10 m at
  t = 0) does not mask what happens in flight.
- ``rms_e_last_50s_m`` is the RMS of the error norm ``sqrt(e_f^2 + e_l^2)``
  over the last 50 s.
- An avoidance episode is a run of ticks with ``avoiding = 1`` (gaps up to
  0.5 s merged): one encounter. Under the paper law ``closest_m`` is the
  smallest distance from the vehicle to any other UAV or obstacle during it,
  ``against`` the ident (``uav-<sysid>``, ``traffic-<icao>``) of the one at
  that distance. Under the protected law the time series names the obstacle
  avoided, and ``closest_m`` is the actual closest approach to it beside
  ``predicted_closest_m`` (see :func:`avoidance_episodes`).
- ``faults.*.max_deviation_m``: the largest formation error norm of the faulty
  follower from ``at_s`` to the end (for a faulty leader: the largest distance
  from the arc it would have flown from its state at ``at_s``).
  ``recovered_at_s``: the first time from which that error norm stays below
  :data:`RECOVERY_THRESHOLD_M` (2 m) to the end of the run; ``at_s`` if it
  never left; null if it never comes back (a fault the MRAC does not
  accommodate) and always null for a leader (no slot to regain).
"""

from __future__ import annotations

import functools
import math
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from mavform.laws.neighbours import closest_pair_m
from mavform.outputs.columns import TimeseriesColumns
from mavform.scenario.loader import Scenario

RECOVERY_THRESHOLD_M = 2.0
"""Formation error norm under which a faulty follower counts as recovered, m."""

SETTLE_S = 30.0
"""Initial convergence window excluded from the max formation errors, s."""

RMS_WINDOW_S = 50.0
"""Window of ``rms_e_last_50s_m``, s."""

PAPER_S1_ERRORS_M = {"e_f": 2.0, "e_l": 25.0}
"""The paper's Follower-1 formation errors during the Scenario 1 manoeuvre (Sec. IV)."""

EPISODE_GAP_S = 0.5
"""Avoidance episodes closer than this are merged into one, s."""

REJOIN_WINDOW_S = 30.0
"""Time after an avoidance episode counted as its rejoin (bank figures), s."""

REVERSAL_THRESHOLD_DEG = 10.0
"""A bank reversal counts when the bank goes from beyond +this to beyond -this (or back), deg."""

COMPARISON_TAIL_S = 10.0
"""Time after an avoidance episode still counted as "during the manoeuvre", s."""


def _get(row: Any, name: str) -> Any:
    if isinstance(row, Mapping):
        return row.get(name)
    return getattr(row, name, None)


def _num(value: Any) -> float:
    if value is None:
        return math.nan
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


class _Track:
    """One vehicle's series, sorted by time."""

    def __init__(self) -> None:
        self.t: list[float] = []
        self.north: list[float] = []
        self.east: list[float] = []
        self.heading: list[float] = []
        self.speed: list[float] = []
        self.turn: list[float] = []
        self.e_f: list[float] = []
        self.e_l: list[float] = []
        self.avoiding: list[bool] = []
        self.bank: list[float] = []
        self.cpa: list[float] = []
        self.t_cpa: list[float] = []
        self.against: list[str] = []

    def err_norm(self, i: int) -> float:
        return math.hypot(self.e_f[i], self.e_l[i])


COLUMNS_READ = (
    "time_s",
    "sysid",
    "north_m",
    "east_m",
    "heading_rad",
    "speed_mps",
    "turn_rate_rps",
    "e_f_m",
    "e_l_m",
    "avoiding",
    "bank_rad",
    "cpa_m",
    "t_cpa_s",
    "against",
)
"""The time series columns the metrics read (``read_timeseries_columns(..., COLUMNS_READ)``)."""

_TRACK_FLOATS = {
    "north": "north_m",
    "east": "east_m",
    "heading": "heading_rad",
    "speed": "speed_mps",
    "turn": "turn_rate_rps",
    "e_f": "e_f_m",
    "e_l": "e_l_m",
    "bank": "bank_rad",
    "cpa": "cpa_m",
    "t_cpa": "t_cpa_s",
}
"""_Track's float series and the column each comes from."""


def _tracks_of_columns(
    cols: TimeseriesColumns,
) -> tuple[dict[int, _Track], dict[float, dict[int, tuple]]]:
    """:func:`_tracks` of a file read as columns: the same lists, the same order."""
    t = cols.floats("time_s")
    sysid = cols.numeric["sysid"]
    keep = np.isfinite(t)
    if not keep.all():
        cols = cols.select(keep)
        t, sysid = t[keep], sysid[keep]
    tracks: dict[int, _Track] = {}
    order, vehicles = cols.by_vehicle()
    floats = {attr: cols.floats(name)[order] for attr, name in _TRACK_FLOATS.items()}
    t_sorted = t[order]
    avoiding = cols.numeric["avoiding"][order] != 0 if cols.has("avoiding") else None
    against = cols.text.get("against")
    order_list = order.tolist()
    for sid, lo, hi in vehicles:
        tr = _Track()
        tr.t = t_sorted[lo:hi].tolist()
        for attr, values in floats.items():
            setattr(tr, attr, values[lo:hi].tolist())
        tr.avoiding = avoiding[lo:hi].tolist() if avoiding is not None else [False] * (hi - lo)
        tr.against = (
            [against[i] for i in order_list[lo:hi]] if against is not None else [""] * (hi - lo)
        )
        tracks[sid] = tr
    by_time: dict[float, dict[int, tuple[float, float]]] = defaultdict(dict)
    north, east = cols.floats("north_m"), cols.floats("east_m")
    placed = np.isfinite(north) & np.isfinite(east)
    for ti, si, n, e in zip(
        t[placed].tolist(),
        sysid[placed].tolist(),
        north[placed].tolist(),
        east[placed].tolist(),
        strict=True,
    ):
        by_time[ti][si] = (n, e)
    return tracks, dict(by_time)


def _tracks(
    rows: Iterable[Any] | TimeseriesColumns,
) -> tuple[dict[int, _Track], dict[float, dict[int, tuple]]]:
    if isinstance(rows, TimeseriesColumns):
        return _tracks_of_columns(rows)
    tracks: dict[int, _Track] = defaultdict(_Track)
    by_time: dict[float, dict[int, tuple[float, float]]] = defaultdict(dict)
    for row in rows:
        # A dict (read back from timeseries.csv, the common case) is read directly: the
        # Mapping check of _get costs more than the rest of the row at 250 UAVs.
        get = row.get if type(row) is dict else functools.partial(_get, row)
        t = _num(get("time_s"))
        sysid = get("sysid")
        n, e = _num(get("north_m")), _num(get("east_m"))
        if not math.isfinite(t) or sysid is None:
            continue
        sysid = int(sysid)
        tr = tracks[sysid]
        tr.t.append(t)
        tr.north.append(n)
        tr.east.append(e)
        tr.heading.append(_num(get("heading_rad")))
        tr.speed.append(_num(get("speed_mps")))
        tr.turn.append(_num(get("turn_rate_rps")))
        tr.e_f.append(_num(get("e_f_m")))
        tr.e_l.append(_num(get("e_l_m")))
        tr.avoiding.append(bool(int(get("avoiding") or 0)))
        tr.bank.append(_num(get("bank_rad")))
        tr.cpa.append(_num(get("cpa_m")))
        tr.t_cpa.append(_num(get("t_cpa_s")))
        tr.against.append(str(get("against") or ""))
        if math.isfinite(n) and math.isfinite(e):
            by_time[t][sysid] = (n, e)
    return dict(tracks), dict(by_time)


def _closest_at(
    t: float,
    sysid: int,
    by_time: Mapping[float, Mapping[int, tuple[float, float]]],
    scenario: Scenario,
) -> tuple[float, str | None]:
    here = by_time.get(t, {})
    if sysid not in here:
        return math.inf, None
    n, e = here[sysid]
    best, who = math.inf, None
    for other, (on, oe) in here.items():
        if other != sysid:
            d = math.hypot(on - n, oe - e)
            if d < best:
                best, who = d, f"uav-{other}"
    for ob in scenario.obstacles:
        on, oe = ob.position_m(t)
        d = math.hypot(on - n, oe - e)
        if d < best:
            best, who = d, ob.ident
    return best, who


def bank_reversals(bank_deg: Iterable[float], threshold_deg: float = REVERSAL_THRESHOLD_DEG) -> int:
    """How often the bank reverses beyond ``threshold_deg``: +12, -15, +11 deg is 2 reversals.

    Excursions past +threshold and past -threshold are taken in order; each
    change of side between successive excursions counts once. Smaller
    wiggles in between do not count.
    """
    side = 0
    count = 0
    for b in bank_deg:
        if b > threshold_deg:
            if side < 0:
                count += 1
            side = 1
        elif b < -threshold_deg:
            if side > 0:
                count += 1
            side = -1
    return count


def _finite_max(values: Iterable[float]) -> float | None:
    vals = [abs(v) for v in values if math.isfinite(v)]
    return max(vals) if vals else None


def _opt(value: float) -> float | None:
    return value if math.isfinite(value) else None


def _distance_to(
    ident: str,
    t: float,
    sysid: int,
    by_time: Mapping[float, Mapping[int, tuple[float, float]]],
    scenario: Scenario,
) -> float:
    """Distance at ``t`` from UAV ``sysid`` to the obstacle named ``ident`` (inf: unknown)."""
    here = by_time.get(t, {})
    if sysid not in here:
        return math.inf
    n, e = here[sysid]
    name = ident.split("#", 1)[0]  # a split track (duplicate address) is the same aircraft
    if name.startswith("uav-"):
        try:
            other = here.get(int(name[4:]))
        except ValueError:
            other = None
        return math.inf if other is None else math.hypot(other[0] - n, other[1] - e)
    for ob in scenario.obstacles:
        if ob.ident == name:
            on, oe = ob.position_m(t)
            return math.hypot(on - n, oe - e)
    return math.inf


def avoidance_episodes(
    tracks: Mapping[int, _Track],
    by_time: Mapping[float, Mapping[int, tuple[float, float]]],
    scenario: Scenario,
) -> list[dict[str, Any]]:
    """Runs of consecutive avoiding ticks per vehicle (one per encounter), in time order.

    Under the paper law ``against`` is whatever came closest during the run
    and ``closest_m`` its distance. Under the protected law the time series
    names the obstacle avoided (``against`` column): ``against`` is the one
    named most often, ``closest_m`` the actual closest approach to it, and
    ``predicted_closest_m`` / ``predicted_at_s`` what the look-ahead predicted
    when the encounter started (the closest approach and its time had the UAV
    flown on unchanged). ``peak_bank_deg`` and ``bank_reversals`` (beyond
    :data:`REVERSAL_THRESHOLD_DEG`) cover the run and the rejoin after it
    (:data:`REJOIN_WINDOW_S`, up to the vehicle's next run).
    """
    episodes: list[dict[str, Any]] = []
    for sysid in sorted(tracks):
        tr = tracks[sysid]
        runs: list[tuple[int, int]] = []
        i = 0
        while i < len(tr.t):
            if not tr.avoiding[i]:
                i += 1
                continue
            j = i
            k = i + 1
            # Extend over consecutive avoiding ticks and over short inactive gaps.
            while k < len(tr.t) and (tr.avoiding[k] or tr.t[k] - tr.t[j] <= EPISODE_GAP_S + 1e-9):
                if tr.avoiding[k]:
                    j = k
                k += 1
            runs.append((i, j))
            i = j + 1
        for r, (i, j) in enumerate(runs):
            named = [tr.against[k] for k in range(i, j + 1) if tr.against[k]]
            predicted: float | None = None
            predicted_at: float | None = None
            if named:
                named_who = max(set(named), key=named.count)
                who: str | None = named_who
                best = min(
                    _distance_to(named_who, tr.t[k], sysid, by_time, scenario)
                    for k in range(i, j + 1)
                )
                first = next(k for k in range(i, j + 1) if tr.against[k] == named_who)
                if math.isfinite(tr.cpa[first]):
                    predicted = tr.cpa[first]
                    if math.isfinite(tr.t_cpa[first]):
                        predicted_at = tr.t[first] + tr.t_cpa[first]
            else:
                best, who = math.inf, None
                for k in range(i, j + 1):
                    d, w = _closest_at(tr.t[k], sysid, by_time, scenario)
                    if d < best:
                        best, who = d, w
            t_end = tr.t[j] + REJOIN_WINDOW_S
            if r + 1 < len(runs):
                t_end = min(t_end, tr.t[runs[r + 1][0]])
            banks = [
                math.degrees(tr.bank[k])
                for k in range(i, len(tr.t))
                if tr.t[k] <= t_end and math.isfinite(tr.bank[k])
            ]
            episodes.append(
                {
                    "sysid": sysid,
                    "start_s": tr.t[i],
                    "end_s": tr.t[j],
                    "closest_m": _opt(best),
                    "against": who,
                    "predicted_closest_m": predicted,
                    "predicted_at_s": predicted_at,
                    "peak_bank_deg": max((abs(b) for b in banks), default=None),
                    "bank_reversals": bank_reversals(banks),
                }
            )
    episodes.sort(key=lambda ep: (ep["start_s"], ep["sysid"]))
    return episodes


def _arc_distance(tr: _Track, i0: int, i: int) -> float:
    """Distance at sample ``i`` from the arc flown from sample ``i0`` (constant v, omega)."""
    dt = tr.t[i] - tr.t[i0]
    v, w, psi0 = tr.speed[i0], tr.turn[i0], tr.heading[i0]
    if not all(math.isfinite(x) for x in (v, w, psi0)):
        return math.nan
    if abs(w * dt) > 1e-9:
        dn = v / w * (math.sin(psi0 + w * dt) - math.sin(psi0))
        de = v / w * (math.cos(psi0) - math.cos(psi0 + w * dt))
    else:
        dn, de = v * dt * math.cos(psi0), v * dt * math.sin(psi0)
    return math.hypot(tr.north[i] - tr.north[i0] - dn, tr.east[i] - tr.east[i0] - de)


def fault_metrics(tracks: Mapping[int, _Track], scenario: Scenario) -> list[dict[str, Any]]:
    """``faults`` entries: deviation after the fault and time of recovery (module doc)."""
    out: list[dict[str, Any]] = []
    for fault in scenario.faults:
        entry: dict[str, Any] = {
            "sysid": fault.sysid,
            "at_s": fault.at_s,
            "actuator": fault.actuator,
            "stuck_deg": fault.stuck_deg,
            "max_deviation_m": None,
            "recovered_at_s": None,
        }
        tr = tracks.get(fault.sysid)
        idx = [i for i, t in enumerate(tr.t) if t >= fault.at_s] if tr else []
        if tr is not None and idx:
            if fault.sysid == scenario.leader.sysid:
                devs = [_arc_distance(tr, idx[0], i) for i in idx]
                entry["max_deviation_m"] = _finite_max(devs)
            else:
                norms = [tr.err_norm(i) for i in idx]
                entry["max_deviation_m"] = _finite_max(norms)
                recovered: float | None = None
                for i, norm in zip(idx, norms, strict=True):
                    if not (math.isfinite(norm) and norm < RECOVERY_THRESHOLD_M):
                        recovered = None
                    elif recovered is None:
                        recovered = tr.t[i]
                if recovered is not None:
                    recovered = max(recovered, fault.at_s)
                entry["recovered_at_s"] = recovered
        out.append(entry)
    return out


def compute_metrics(
    rows: Iterable[Any] | TimeseriesColumns,
    scenario: Scenario,
    *,
    wall_s: float,
    vehicles_lost: Sequence[int] = (),
    crashed: Sequence[int] = (),
    settle_s: float = SETTLE_S,
) -> dict[str, Any]:
    """The metrics.json document (docs/scenarios.md); ``crashed``: the vehicles whose
    airframe reached the ground (their "crashed" events)."""
    tracks, by_time = _tracks(rows)
    times = sorted(by_time)
    duration_s = times[-1] if times else 0.0

    uav_uav = math.inf
    uav_obs = math.inf
    for t in times:
        pos = list(by_time[t].values())
        uav_uav = min(uav_uav, closest_pair_m(pos))
        for ob in scenario.obstacles:
            on, oe = ob.position_m(t)
            for n, e in pos:
                uav_obs = min(uav_obs, math.hypot(on - n, oe - e))

    followers: dict[str, dict[str, float | None]] = {}
    for f in scenario.followers:
        tr = tracks.get(f.sysid)
        if tr is None or not tr.t:
            followers[str(f.sysid)] = {
                "max_abs_e_f_m": None,
                "max_abs_e_l_m": None,
                "final_e_f_m": None,
                "final_e_l_m": None,
                "rms_e_last_50s_m": None,
            }
            continue
        after = [i for i, t in enumerate(tr.t) if t >= settle_s] or list(range(len(tr.t)))
        last = [i for i, t in enumerate(tr.t) if t >= tr.t[-1] - RMS_WINDOW_S]
        sq = [tr.err_norm(i) ** 2 for i in last if math.isfinite(tr.err_norm(i))]
        followers[str(f.sysid)] = {
            "max_abs_e_f_m": _finite_max(tr.e_f[i] for i in after),
            "max_abs_e_l_m": _finite_max(tr.e_l[i] for i in after),
            "final_e_f_m": _opt(tr.e_f[-1]),
            "final_e_l_m": _opt(tr.e_l[-1]),
            "rms_e_last_50s_m": math.sqrt(sum(sq) / len(sq)) if sq else None,
        }

    return {
        "scenario": scenario.name,
        "duration_s": duration_s,
        "wall_s": wall_s,
        "realtime_factor": duration_s / wall_s if wall_s > 0.0 else None,
        "min_separation_m": {
            "uav_uav": _opt(uav_uav),
            "uav_obstacle": _opt(uav_obs) if scenario.obstacles else None,
        },
        "followers": followers,
        "avoidance": avoidance_episodes(tracks, by_time, scenario),
        "faults": fault_metrics(tracks, scenario),
        "vehicles_lost": sorted(int(s) for s in vehicles_lost),
        "crashed": sorted({int(s) for s in crashed}),
    }


def paper_comparison(
    rows: Iterable[Any] | TimeseriesColumns,
    scenario: Scenario,
    sysid: int = 2,
    tail_s: float = COMPARISON_TAIL_S,
) -> dict[str, Any]:
    """Follower ``sysid``'s max |e_f|, |e_l| during its first avoidance manoeuvre.

    The window runs from the start of the follower's first avoidance episode
    against traffic (any episode if there is none) to ``tail_s`` after its end;
    the paper reports about 2 m forward and 25 m lateral around t = 50 s.
    """
    tracks, by_time = _tracks(rows)
    eps = [e for e in avoidance_episodes(tracks, by_time, scenario) if e["sysid"] == sysid]
    traffic = [e for e in eps if str(e["against"] or "").startswith("traffic-")]
    chosen: dict[str, Any] | None = (traffic or eps)[0] if (traffic or eps) else None
    result: dict[str, Any] = {
        "sysid": sysid,
        "window_s": None,
        "max_abs_e_f_m": None,
        "max_abs_e_l_m": None,
        "closest_m": None,
        "paper_e_f_m": PAPER_S1_ERRORS_M["e_f"],
        "paper_e_l_m": PAPER_S1_ERRORS_M["e_l"],
    }
    tr = tracks.get(sysid)
    if chosen is None or tr is None:
        return result
    t0, t1 = chosen["start_s"], chosen["end_s"] + tail_s
    idx = [i for i, t in enumerate(tr.t) if t0 <= t <= t1]
    result.update(
        window_s=[t0, t1],
        max_abs_e_f_m=_finite_max(tr.e_f[i] for i in idx),
        max_abs_e_l_m=_finite_max(tr.e_l[i] for i in idx),
        closest_m=chosen["closest_m"],
    )
    return result
