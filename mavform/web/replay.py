"""A finished run, read from its output directory, as map frames at any time (``--replay``).

:func:`load_run` reads ``timeseries.csv`` (required), ``events.jsonl`` and
``metrics.json`` (optional) and the scenario (``--scenario``, else the one
metrics.json names when it is a bundled scenario); :meth:`RunReplay.frame_at`
gives the frame of :mod:`mavform.web.view` at a time, with each vehicle's
trail up to then, so the page draws a replay as it draws a live run. Slots
follow the run's ``slot_changed`` events and the avoidance partner its
``avoidance_start`` events. Anything unreadable raises :class:`ReplayError`
with one line naming the file.
"""

from __future__ import annotations

import bisect
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mavform.outputs.columns import TimeseriesColumns, read_timeseries_columns
from mavform.outputs.files import OutputError
from mavform.scenario.loader import Scenario, ScenarioError, list_bundled, load_scenario
from mavform.supervision.supervisor import event_payload, scenario_json
from mavform.web.view import FleetConfigView, config_view, event_view, fleet_frame, make_frame
from mavlayer.errors import MavformError

TRAIL_WINDOW_S = 120.0
"""A replay frame's trails reach this far back, s."""
TRAIL_POINTS = 240
"""At most this many points per trail."""

_COLUMNS = ("north_m", "east_m", "down_m", "heading_rad", "speed_mps", "bank_rad")
_FOLLOWER_COLUMNS = (
    "e_f_m",
    "e_l_m",
    "v_star_mps",
    "omega_star_rps",
    "v_v_mps",
    "omega_v_rps",
)
_COLUMNS_READ = (
    "time_s",
    "sysid",
    "role",
    "fault",
    "mode",
    "avoiding",
    "armed",
    "link_ok",
    *_COLUMNS,
    *_FOLLOWER_COLUMNS,
)
"""The time series columns the replay reads (as columns: a big run's file in a third
of the memory of a dict per row)."""


class ReplayError(MavformError):
    """A run directory that cannot be replayed (missing, or a broken file)."""


@dataclass
class _Track:
    """One vehicle's rows, as arrays over its own sample times."""

    role: str
    times_s: np.ndarray
    values: dict[str, np.ndarray]
    avoiding: np.ndarray
    fault: list[str]
    mode: list[str]
    armed: np.ndarray
    link_ok: np.ndarray


@dataclass
class RunReplay:
    """A run's time series, events and scenario, ready to be framed at any time."""

    run_dir: Path
    """Where it was read from."""
    fleet: str
    """The name the frames give the fleet (the scenario's)."""
    tracks: dict[int, _Track]
    """Every vehicle's samples."""
    events: list[dict[str, Any]]
    """``mavform.event/1`` objects of events.jsonl, in time order."""
    config: FleetConfigView | None
    """The scenario's view (None: unknown, no obstacles or slots shown)."""
    metrics: dict[str, Any] | None
    """metrics.json (None when the run has none)."""
    warnings: list[str] = field(default_factory=list)
    """What could not be shown, one line each (the page lists them)."""
    home_alt_m: float = 0.0
    """Home altitude above mean sea level, m (0 when the scenario is unknown)."""

    @property
    def start_s(self) -> float:
        """First sample time, s."""
        return min(float(t.times_s[0]) for t in self.tracks.values())

    @property
    def end_s(self) -> float:
        """Last sample time, s."""
        return max(float(t.times_s[-1]) for t in self.tracks.values())

    def _slots_at(self, t_s: float) -> dict[int, tuple[float, float]]:
        slots = dict(self.config.slots) if self.config is not None else {}
        for e in self.events:
            if e["t_s"] > t_s:
                break
            d = e.get("data") or {}
            if e["kind"] == "slot_changed" and e.get("sysid") is not None:
                fwd, lat = d.get("forward_m"), d.get("lateral_m")
                if isinstance(fwd, int | float) and isinstance(lat, int | float):
                    slots[int(e["sysid"])] = (float(fwd), float(lat))
        return slots

    def _against_at(self, t_s: float) -> dict[int, str]:
        against: dict[int, str] = {}
        for e in self.events:
            if e["t_s"] > t_s:
                break
            sid = e.get("sysid")
            if e["kind"] == "avoidance_start" and sid is not None:
                who = (e.get("data") or {}).get("against")
                if who:
                    against[int(sid)] = str(who)
        return against

    def frame_at(self, t_s: float) -> dict[str, Any]:
        """The frame at ``t_s`` (clamped to the run): the last sample of each vehicle by then."""
        t_s = min(max(float(t_s), self.start_s), self.end_s)
        states: dict[int, dict[str, Any]] = {}
        trails: dict[int, list[tuple[float, float]]] = {}
        followers = []
        slots = self._slots_at(t_s)
        against = self._against_at(t_s)
        alt0 = self.home_alt_m
        for sid, tr in self.tracks.items():
            i = int(np.searchsorted(tr.times_s, t_s + 1e-9, side="right")) - 1
            if i < 0:
                continue
            val = {k: float(a[i]) for k, a in tr.values.items()}
            fault = tr.fault[i]
            states[sid] = {
                "schema": "mavform.state/1",
                "sysid": sid,
                "t_s": float(tr.times_s[i]),
                "north_m": val["north_m"],
                "east_m": val["east_m"],
                "alt_m": alt0 - val["down_m"],
                "heading_rad": val["heading_rad"],
                "speed_mps": val["speed_mps"],
                "bank_rad": val["bank_rad"],
                "mode": tr.mode[i] or "unknown",
                "armed": bool(tr.armed[i]),
                "link": {"ok": bool(tr.link_ok[i])},
                "mrac": {"enabled": bool(self.config.mrac) if self.config else False},
                "role": tr.role,
                "faults": fault.split("+") if fault else [],
            }
            j0 = int(np.searchsorted(tr.times_s, t_s - TRAIL_WINDOW_S, side="left"))
            step = max(1, (i + 1 - j0) // TRAIL_POINTS)
            idx = list(range(i, j0 - 1, -step))[::-1]
            trails[sid] = [
                (float(tr.values["north_m"][k]), float(tr.values["east_m"][k])) for k in idx
            ]
            if tr.role == "follower":
                slot = slots.get(sid, (math.nan, math.nan))
                avoiding = bool(tr.avoiding[i])
                followers.append(
                    {
                        "sysid": sid,
                        "leader": self.config.leader if self.config else None,
                        "slot_forward_m": slot[0],
                        "slot_lateral_m": slot[1],
                        **{k: val[k] for k in _FOLLOWER_COLUMNS},
                        "avoidance_active": avoiding,
                        "avoidance_against": [against[sid]] if avoiding and sid in against else [],
                    }
                )
        leader = self.config.leader if self.config is not None else None
        if leader is None:
            leader = next((s for s, tr in self.tracks.items() if tr.role == "leader"), None)
        formation = {"t_s": t_s, "leader": leader, "followers": followers}
        fleet = fleet_frame(self.fleet, states, formation, self.config, trails=trails)
        fleet["t_s"] = round(t_s, 3)
        times = [e["t_s"] for e in self.events]
        last = bisect.bisect_right(times, t_s)
        events = [event_view(self.fleet, i + 1, e) for i, e in enumerate(self.events[:last])]
        return make_frame(
            "replay",
            [fleet],
            events[-200:],
            full=True,
            extra={"replay": self.info()},
        )

    def info(self) -> dict[str, Any]:
        """What the page's slider needs: the run's span, its name and the warnings."""
        return {
            "run_dir": str(self.run_dir),
            "start_s": round(self.start_s, 3),
            "end_s": round(self.end_s, 3),
            "step_s": self.step_s,
            "fleet": self.fleet,
            "warnings": list(self.warnings),
            "metrics": self.metrics,
        }

    @property
    def step_s(self) -> float:
        """The run's tick (the smallest step between two samples of a vehicle), s."""
        tr = next(iter(self.tracks.values()))
        if len(tr.times_s) < 2:
            return 0.1
        return round(float(np.min(np.diff(tr.times_s))), 6) or 0.1


def _read_events(path: Path) -> list[dict[str, Any]]:
    out = []
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise ReplayError(f"cannot read {path}: {exc}") from exc
    for no, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            obj = json.loads(line)
        except ValueError as exc:
            raise ReplayError(f"{path}:{no}: not a JSON object: {exc}") from exc
        if not isinstance(obj, dict):
            raise ReplayError(f"{path}:{no}: not a JSON object")
        try:
            out.append(event_payload(obj).to_dict())
        except (MavformError, TypeError, ValueError) as exc:
            raise ReplayError(f"{path}:{no}: bad event: {exc}") from exc
    out.sort(key=lambda e: e["t_s"])
    return out


def _tracks(cols: TimeseriesColumns, path: Path) -> dict[int, _Track]:
    """Each vehicle's rows, in file order, as arrays (NaN for empty cells); sysid order."""
    order, vehicles = cols.by_vehicle()
    roles, faults, modes = cols.text["role"], cols.text["fault"], cols.text["mode"]
    names = ("time_s", *_COLUMNS, *_FOLLOWER_COLUMNS, "avoiding", "armed", "link_ok")
    arrays = {name: cols.floats(name)[order] for name in names}
    tracks = {}
    for sid, lo, hi in sorted(vehicles):
        rows = order[lo:hi].tolist()
        times = arrays["time_s"][lo:hi]
        if not np.all(np.isfinite(times)) or np.any(np.diff(times) < 0):
            raise ReplayError(f"{path}: vehicle {sid}'s times are missing or not increasing")
        tracks[sid] = _Track(
            role=roles[rows[0]] or "follower",
            times_s=times,
            values={c: arrays[c][lo:hi] for c in (*_COLUMNS, *_FOLLOWER_COLUMNS)},
            avoiding=arrays["avoiding"][lo:hi],
            fault=[faults[i] for i in rows],
            mode=[modes[i] for i in rows],
            armed=arrays["armed"][lo:hi],
            link_ok=arrays["link_ok"][lo:hi],
        )
    return tracks


def load_run(run_dir: str | Path, scenario: str | Path | None = None) -> RunReplay:
    """Read ``run_dir`` for replay; raise :class:`ReplayError` (one line) on bad input.

    ``scenario`` (a file or a bundled name) gives the obstacles, slots and
    d_min, d_max; without it the scenario metrics.json names is used when it
    is bundled, else the replay shows vehicles and events only (and says so).
    """
    d = Path(run_dir)
    if not d.is_dir():
        raise ReplayError(f"{d}: no such run directory")
    ts = d / "timeseries.csv"
    if not ts.is_file():
        raise ReplayError(f"{d}: no timeseries.csv (not a run directory?)")
    try:
        cols = read_timeseries_columns(ts, _COLUMNS_READ)
    except OutputError as exc:
        raise ReplayError(str(exc)) from exc
    if not len(cols):
        raise ReplayError(f"{ts}: no samples")
    tracks = _tracks(cols, ts)
    events = _read_events(d / "events.jsonl") if (d / "events.jsonl").is_file() else []
    metrics = None
    mpath = d / "metrics.json"
    if mpath.is_file():
        try:
            metrics = json.loads(mpath.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise ReplayError(f"{mpath}: not valid JSON: {exc}") from exc
        if not isinstance(metrics, dict):
            raise ReplayError(f"{mpath}: not a JSON object")
    warnings = []
    named = metrics.get("scenario") if metrics else None
    sc: Scenario | None = None
    try:
        if scenario is not None:
            sc = load_scenario(scenario)
        elif isinstance(named, str) and named in list_bundled():
            sc = load_scenario(named)
        else:
            warnings.append(
                "scenario unknown (give --scenario): obstacles, slots and rings not shown"
            )
    except ScenarioError as exc:
        raise ReplayError(str(exc)) from exc
    if sc is not None and isinstance(named, str) and named != sc.name:
        warnings.append(f"the run flew {named!r}, the replay draws {sc.name!r}'s obstacles")
    if metrics is None:
        warnings.append("no metrics.json: the run may not have finished")
    config = config_view(scenario_json(sc)) if sc is not None else None
    fleet = sc.name if sc is not None else (named if isinstance(named, str) else d.name)
    return RunReplay(
        run_dir=d,
        fleet=fleet,
        tracks=tracks,
        events=events,
        config=config,
        metrics=metrics,
        warnings=warnings,
        home_alt_m=sc.home.alt_m if sc is not None else 0.0,
    )


def frame_summary(frame: Mapping[str, Any]) -> dict[int, tuple[float, float]]:
    """``{sysid: (north_m, east_m)}`` of a frame's first fleet (for tests and tools)."""
    fleets = frame.get("fleets") or []
    if not fleets:
        return {}
    return {
        v["sysid"]: (v["north_m"], v["east_m"])
        for v in fleets[0]["vehicles"]
        if v["north_m"] is not None
    }
