"""The protected law's input path for traffic and members: clean tracks from doubtful reports.

ADS-B reports (``ADSB_VEHICLE``) arrive late, thinned, sometimes wrong. Before
the look-ahead uses them, :class:`TrafficInput` turns each tick's reports into
tracks it can trust for a bounded time:

- a report with a non-finite position is ignored (counted ``bad_position``);
- a non-finite velocity or one faster than ``max_speed_mps`` (100 m/s by
  default) is not believed (counted ``bad_velocity``): the track's velocity is
  estimated from its successive positions instead (zero until two exist);
- a report stamped in the future is taken as current (counted ``future``); one
  older than ``coast_s`` is ignored (counted ``stale``);
- several reports under one ICAO address in a tick (counted ``duplicates``)
  or one far from where the address's track should be become separate tracks
  (``<ident>#2``, ...): a spoofed or mis-coded address never hides a real
  aircraft, each is avoided until its own reports stop;
- a track whose reports stop is dead-reckoned (straight line, last velocity)
  for ``coast_s`` seconds after its last report, then dropped (counted
  ``expired``).

:class:`MemberVelocity` estimates a formation member's ground velocity from
its successive positions: a departed UAV that spirals in place still reports
its airspeed and heading, but it does not move.

Pure and deterministic; the clock is the tick time passed in.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

from mavform.laws.signals import Obstacle


@dataclass(frozen=True)
class TrafficInputConfig:
    """Limits of what the input path believes."""

    max_speed_mps: float = 100.0
    """Reported velocities faster than this are not believed, m/s."""
    coast_s: float = 5.0
    """A track is dead-reckoned for this long after its last report, then dropped, s."""
    gate_m: float = 100.0
    """A report farther than this from its address's predicted track starts a new track, m."""
    min_baseline_s: float = 0.2
    """Shortest time between two positions used to estimate a velocity, s."""


@dataclass
class TrafficCounters:
    """What the input path refused or repaired, since the start (monotonic counts)."""

    reports: int = 0
    """Reports seen."""
    bad_position: int = 0
    """Ignored: non-finite position."""
    bad_velocity: int = 0
    """Velocity not believed (non-finite or above max_speed_mps): estimated instead."""
    stale: int = 0
    """Ignored: older than coast_s when it arrived."""
    future: int = 0
    """Stamped after the tick time: taken as current."""
    duplicates: int = 0
    """Extra reports under an address already reported this tick."""
    split: int = 0
    """Tracks started under an address that already had one (duplicate or jump)."""
    expired: int = 0
    """Tracks dropped after coast_s without a report."""
    coasting: int = 0
    """Tracks dead-reckoned without a report this tick (summed over ticks)."""

    def as_dict(self) -> dict[str, int]:
        """The counters by name."""
        return dict(self.__dict__)


@dataclass
class _Track:
    ident: str
    address: str
    time_s: float
    north_m: float
    east_m: float
    north_mps: float
    east_mps: float
    velocity_known: bool
    updated: bool = field(default=False)

    def at(self, t_s: float) -> tuple[float, float]:
        dt = t_s - self.time_s
        return self.north_m + self.north_mps * dt, self.east_m + self.east_mps * dt


class TrafficInput:
    """Tracks from traffic reports (module docstring); ``update`` once per tick."""

    def __init__(self, config: TrafficInputConfig | None = None) -> None:
        self.config = config or TrafficInputConfig()
        self.counters = TrafficCounters()
        self._tracks: dict[str, list[_Track]] = {}
        self._serial: dict[str, int] = {}

    def _velocity_ok(self, report: Obstacle) -> bool:
        vn, ve = report.north_mps, report.east_mps
        return (
            math.isfinite(vn)
            and math.isfinite(ve)
            and math.hypot(vn, ve) <= self.config.max_speed_mps
        )

    def update(self, t_s: float, reports: Sequence[Obstacle]) -> list[Obstacle]:
        """This tick's reports in; every live track out, dead-reckoned to ``t_s``."""
        cfg = self.config
        c = self.counters
        for tracks in self._tracks.values():
            for tr in tracks:
                tr.updated = False
        seen: dict[str, int] = {}
        for report in reports:
            c.reports += 1
            if not (math.isfinite(report.north_m) and math.isfinite(report.east_m)):
                c.bad_position += 1
                continue
            stamp = t_s if report.time_s is None else report.time_s
            if not math.isfinite(stamp):
                stamp = t_s
            if stamp > t_s:
                c.future += 1
                stamp = t_s
            if t_s - stamp > cfg.coast_s:
                c.stale += 1
                continue
            address = report.ident
            seen[address] = seen.get(address, 0) + 1
            if seen[address] > 1:
                c.duplicates += 1
            believed = self._velocity_ok(report)
            if not believed:
                c.bad_velocity += 1
            self._assign(address, stamp, report, believed)
        out: list[Obstacle] = []
        for address in sorted(self._tracks):
            keep: list[_Track] = []
            for tr in self._tracks[address]:
                if t_s - tr.time_s > cfg.coast_s:
                    c.expired += 1
                    continue
                keep.append(tr)
                if not tr.updated:
                    c.coasting += 1
                n, e = tr.at(t_s)
                out.append(Obstacle(tr.ident, "traffic", n, e, tr.north_mps, tr.east_mps, t_s))
            if keep:
                self._tracks[address] = keep
            else:
                del self._tracks[address]
        return out

    def _assign(self, address: str, stamp: float, report: Obstacle, believed: bool) -> None:
        cfg = self.config
        tracks = self._tracks.setdefault(address, [])
        best: _Track | None = None
        best_d = cfg.gate_m
        for tr in tracks:
            if tr.updated:
                continue  # one report per track and tick; a second one is a duplicate
            pn, pe = tr.at(stamp)
            d = math.hypot(report.north_m - pn, report.east_m - pe)
            if d <= best_d:
                best, best_d = tr, d
        if best is None:
            n_made = self._serial.get(address, 0) + 1
            self._serial[address] = n_made
            if tracks:
                self.counters.split += 1
            ident = address if n_made == 1 else f"{address}#{n_made}"
            vn, ve = (report.north_mps, report.east_mps) if believed else (0.0, 0.0)
            tracks.append(
                _Track(ident, address, stamp, report.north_m, report.east_m, vn, ve, believed, True)
            )
            return
        if stamp < best.time_s:  # an older report than the track's: nothing new
            best.updated = True
            return
        if believed:
            vn, ve, known = report.north_mps, report.east_mps, True
        else:
            dt = stamp - best.time_s
            if dt >= cfg.min_baseline_s:
                vn = (report.north_m - best.north_m) / dt
                ve = (report.east_m - best.east_m) / dt
                if math.hypot(vn, ve) > cfg.max_speed_mps:
                    vn, ve = best.north_mps, best.east_mps
            else:
                vn, ve = best.north_mps, best.east_mps
            known = best.velocity_known
        best.time_s = stamp
        best.north_m, best.east_m = report.north_m, report.east_m
        best.north_mps, best.east_mps = vn, ve
        best.velocity_known = known
        best.updated = True


class MemberVelocity:
    """Ground velocity of formation members from their positions over ``window_s``.

    ``update(key, t, north, east, reported)`` returns the velocity to predict
    with: the reported one (speed along heading) while it agrees with the
    positions' to within ``tolerance_mps``, else the positions' own.
    """

    def __init__(self, window_s: float = 1.0, tolerance_mps: float = 2.0) -> None:
        self.window_s = window_s
        self.tolerance_mps = tolerance_mps
        self._history: dict[int, list[tuple[float, float, float]]] = {}

    def forget(self, key: int) -> None:
        """Drop a member's history (its link returned after a gap)."""
        self._history.pop(key, None)

    def update(
        self,
        key: int,
        t_s: float,
        north_m: float,
        east_m: float,
        reported: tuple[float, float],
    ) -> tuple[float, float]:
        """Record a sample at ``t_s`` and return the velocity ``(north, east)`` to use, m/s."""
        hist = self._history.setdefault(key, [])
        if not hist or t_s > hist[-1][0]:
            hist.append((t_s, north_m, east_m))
        elif t_s == hist[-1][0]:
            hist[-1] = (t_s, north_m, east_m)
        else:  # time went back: start over
            hist[:] = [(t_s, north_m, east_m)]
        while len(hist) > 2 and hist[1][0] <= t_s - self.window_s:
            hist.pop(0)
        t0, n0, e0 = hist[0]
        dt = t_s - t0
        if dt < 0.5 * self.window_s:
            return reported
        vn, ve = (north_m - n0) / dt, (east_m - e0) / dt
        if math.hypot(vn - reported[0], ve - reported[1]) <= self.tolerance_mps:
            return reported
        return vn, ve


def with_time(obstacle: Obstacle, t_s: float) -> Obstacle:
    """``obstacle`` stamped at ``t_s`` (a report without a time is current)."""
    return obstacle if obstacle.time_s is not None else replace(obstacle, time_s=t_s)
