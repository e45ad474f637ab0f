"""What a campaign is: its axes, its runs, the run options it may vary, its pass criteria.

Frozen records built by :mod:`mavform.campaign.loader` from a campaign file
(docs/campaigns.md) and expanded into :class:`RunSpec` rows by
:mod:`mavform.campaign.grid`. Two tables make the key space:

- :data:`RUN_KEYS`: the ``mavform run`` options a campaign varies, under
  ``run.<name>`` (``run.no_ftc``, ``run.link_loss``, ...). A new option of
  ``mavform run`` (``--airframe``, ``--autopilot``) is one more entry here
  and one more field of :class:`RunSettings`.
- :data:`CRITERIA`: what a run must hold to pass, under ``[criteria]``.

Every other axis key is a path into the scenario's TOML tables
(``fault[0].stuck_deg``, ``obstacle[0].velocity.east_mps``), checked by the
scenario loader itself.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

Mode = Literal["inprocess", "e2e"]
"""How a campaign's runs fly: in-process (physics + law, no MAVLink) or end to end."""
MODES: tuple[Mode, ...] = ("inprocess", "e2e")

Value = bool | int | float | str
"""An axis value (a TOML scalar)."""


def _probability(value: Any) -> str | None:
    return None if 0.0 <= value <= 1.0 else f"must be a probability in [0, 1], got {value}"


def _non_negative(value: Any) -> str | None:
    return None if value >= 0 else f"must be >= 0, got {value}"


def _profile(value: Any) -> str | None:
    ok = value in ("velocity", "attitude")
    return None if ok else f"must be velocity or attitude, got {value!r}"


@dataclass(frozen=True)
class RunKey:
    """One ``run.<name>`` key: a ``mavform run`` option as a campaign sees it.

    Where the value goes when a run flies: ``option`` names the
    :class:`~mavform.running.options.RunOptions` field it sets (``invert``:
    to ``not value``), ``link`` the :class:`~mavform.link.impairment.ImpairmentConfig`
    field. A new ``mavform run`` option is one more entry of :data:`RUN_KEYS`.
    """

    name: str
    """The key after ``run.`` (the flag's name with ``_``: ``no_ftc`` for ``--no-ftc``)."""
    kind: type
    """``bool``, ``int``, ``float`` or ``str``: the TOML type of its values."""
    default: Value
    """The value of ``mavform run`` without the flag."""
    doc: str
    """What it does (docs/campaigns.md lists these)."""
    modes: tuple[Mode, ...] = MODES
    """The modes it applies to (link options need links: end to end only)."""
    check: Callable[[Any], str | None] | None = None
    """Extra check of a value: an error message, or None."""
    option: str | None = None
    """The RunOptions field it sets (None: not a RunOptions field)."""
    invert: bool = False
    """Set ``option`` to ``not value`` (``no_ftc`` -> ``ftc``)."""
    link: str | None = None
    """The ImpairmentConfig field it sets, both directions of every link."""


RUN_KEYS: dict[str, RunKey] = {
    k.name: k
    for k in (
        RunKey("no_avoidance", bool, False, "--no-avoidance: outer loop without eq 9-13",
               option="avoidance", invert=True),
        RunKey("no_ftc", bool, False, "--no-ftc: fixed-gain inner loop (MRAC off)",
               option="ftc", invert=True),
        RunKey("pipeline", bool, False,
               "--pipeline: the law beside the vehicles' step, setpoints one tick later",
               option="pipeline"),
        RunKey("profile", str, "velocity", "--profile velocity|attitude: setpoint profile",
               modes=("e2e",), check=_profile, option="profile"),
        RunKey("link_loss", float, 0.0, "--link-loss P: datagram loss, each way",
               modes=("e2e",), check=_probability, link="loss"),
        RunKey("link_delay_ms", float, 0.0, "--link-delay-ms MS: one-way delay",
               modes=("e2e",), check=_non_negative, link="delay_ms"),
        RunKey("link_jitter_ms", float, 0.0, "--link-jitter-ms MS: delay spread",
               modes=("e2e",), check=_non_negative, link="jitter_ms"),
        RunKey("link_duplicate", float, 0.0, "--link-duplicate P: duplicates",
               modes=("e2e",), check=_probability, link="duplicate"),
        RunKey("link_reorder", float, 0.0, "--link-reorder P: reordering",
               modes=("e2e",), check=_probability, link="reorder"),
        RunKey("vehicles_per_process", int, 1,
               "--vehicles-per-process K: UAVs per sim-vehicle process (0: all in one)",
               modes=("e2e",), check=_non_negative, option="vehicles_per_process"),
    )
}  # fmt: skip
"""Every ``run.<name>`` key a campaign accepts (axes and the ``[run]`` table)."""


@dataclass(frozen=True)
class RunSettings:
    """The ``mavform run`` options of one run: the :data:`RUN_KEYS` values that differ
    from ``mavform run``'s defaults, sorted by name (so they hash the same however set)."""

    values: tuple[tuple[str, Value], ...] = ()
    """(name, value) of every option set to other than its default."""

    def get(self, name: str) -> Value:
        """The value of ``run.<name>`` (its default when not set)."""
        return dict(self.values).get(name, RUN_KEYS[name].default)

    def with_value(self, name: str, value: Value) -> RunSettings:
        """These settings with ``run.<name> = value`` (an already checked value)."""
        key = RUN_KEYS[name]
        if key.kind is float:
            value = float(value)
        rest = {k: v for k, v in self.values if k != name}
        if value != key.default:
            rest[name] = value
        return RunSettings(tuple(sorted(rest.items())))

    def as_dict(self) -> dict[str, Value]:
        """The options set, by name (hashed into the run key)."""
        return dict(self.values)

    def run_options(self) -> dict[str, Value]:
        """Keyword arguments of :class:`~mavform.running.options.RunOptions` for every key
        with an ``option`` (defaults included)."""
        out: dict[str, Value] = {}
        for key in RUN_KEYS.values():
            if key.option is not None:
                value = self.get(key.name)
                out[key.option] = (not value) if key.invert else value
        return out

    def link_impairment(self) -> dict[str, float]:
        """Keyword arguments of :class:`~mavform.link.impairment.ImpairmentConfig` (set ones)."""
        out: dict[str, float] = {}
        for name, value in self.values:
            link = RUN_KEYS[name].link
            if link is not None:
                out[link] = float(value)
        return out


def _lowest_separation(m: Mapping[str, Any]) -> float:
    sep = m.get("min_separation_m") or {}
    vals = [v for v in (sep.get("uav_uav"), sep.get("uav_obstacle")) if v is not None]
    return min(vals) if vals else math.inf


def _final_errors(m: Mapping[str, Any]) -> list[float]:
    out = []
    for f in (m.get("followers") or {}).values():
        e_f, e_l = f.get("final_e_f_m"), f.get("final_e_l_m")
        out.append(math.inf if e_f is None or e_l is None else math.hypot(e_f, e_l))
    return out


def _max_errors(m: Mapping[str, Any]) -> list[float]:
    out = []
    for f in (m.get("followers") or {}).values():
        vals = [f.get("max_abs_e_f_m"), f.get("max_abs_e_l_m")]
        out.append(math.inf if None in vals else max(vals))
    return out


def _rms_errors(m: Mapping[str, Any]) -> list[float]:
    return [
        math.inf if f.get("rms_e_last_50s_m") is None else f["rms_e_last_50s_m"]
        for f in (m.get("followers") or {}).values()
    ]


def _recovery_times(m: Mapping[str, Any]) -> list[float]:
    out = []
    for f in m.get("faults") or []:
        rec = f.get("recovered_at_s")
        out.append(math.inf if rec is None else rec - f["at_s"])
    return out


@dataclass(frozen=True)
class Criterion:
    """One ``[criteria]`` key: a threshold a run's metrics.json must meet."""

    name: str
    """The key in ``[criteria]`` (and the ``pass.<name>`` column)."""
    kind: type
    """``float`` (a threshold) or ``bool`` (``true``: checked; ``false``: not)."""
    doc: str
    """What passes."""
    check: Callable[[Mapping[str, Any], Any], bool]
    """(metrics, threshold) -> passed."""


CRITERIA: dict[str, Criterion] = {
    c.name: c
    for c in (
        Criterion("min_separation_m", float,
                  "the smallest UAV-UAV and UAV-obstacle distance is at least this, m",
                  lambda m, x: _lowest_separation(m) >= x),
        Criterion("final_error_m", float,
                  "every follower ends within this of its slot (|(e_f, e_l)| at the end), m",
                  lambda m, x: all(e <= x for e in _final_errors(m))),
        Criterion("max_error_m", float,
                  "no follower's |e_f| or |e_l| exceeds this after the first 30 s, m",
                  lambda m, x: all(e <= x for e in _max_errors(m))),
        Criterion("rms_error_m", float,
                  "every follower's RMS formation error over the last 50 s is at most this, m",
                  lambda m, x: all(e <= x for e in _rms_errors(m))),
        Criterion("fault_recovered", bool,
                  "every faulty follower is back within 2 m of its slot and stays (recovered_at_s)",
                  lambda m, x: all(math.isfinite(t) for t in _recovery_times(m))),
        Criterion("recovery_time_s", float,
                  "every fault is recovered from within this many seconds of its at_s",
                  lambda m, x: all(t <= x for t in _recovery_times(m))),
        Criterion("no_vehicle_lost", bool, "no vehicle's link was lost",
                  lambda m, x: not m.get("vehicles_lost")),
    )
}  # fmt: skip
"""Every ``[criteria]`` key (a new criterion is one entry)."""


def lowest_separation_m(metrics: Mapping[str, Any]) -> float:
    """The smallest UAV-UAV or UAV-obstacle distance of a run, m (inf: none)."""
    return _lowest_separation(metrics)


def largest_final_error_m(metrics: Mapping[str, Any]) -> float:
    """The largest final formation error norm over the followers, m (inf: one is missing)."""
    return max(_final_errors(metrics), default=0.0)


@dataclass(frozen=True)
class GridAxis:
    """One ``[[axis]]``: every value is flown."""

    key: str
    """A scenario path (``fault[0].stuck_deg``) or ``run.<name>``."""
    values: tuple[Value, ...]
    """The values, in file order."""


Distribution = Literal["uniform", "normal", "integers", "choice"]


@dataclass(frozen=True)
class RandomAxis:
    """One ``[[random]]``: a Monte-Carlo axis, one draw per sample."""

    key: str
    """A scenario path or ``run.<name>``."""
    distribution: Distribution
    """``uniform = [lo, hi]``, ``normal = [mean, std]``, ``integers = [lo, hi]`` (both
    included) or ``choice = [v, ...]``."""
    arguments: tuple[Value, ...]
    """The distribution's array."""


@dataclass(frozen=True)
class FigureSpec:
    """The ``[figures]`` table: which heat map to draw."""

    heatmap: tuple[str, str] | None = None
    """Two axis keys (None: the first two axes, if there are two)."""
    metric: str = "pass"
    """A runs.csv column: ``pass`` (the pass rate) or a metric such as ``min_separation_m``."""
    aggregate: Literal["mean", "median", "min", "max"] = "mean"
    """How the runs of one cell are combined (the pass rate is always their mean)."""


@dataclass(frozen=True)
class CampaignSpec:
    """A whole campaign file."""

    name: str
    """Campaign name (output directory, fleet names of its runs)."""
    scenario: str
    """The base scenario as given (a bundled name or a path)."""
    scenario_data: Mapping[str, Any]
    """The base scenario's parsed TOML, with ``[set]`` applied."""
    mode: Mode = "inprocess"
    """In-process or end to end."""
    seed: int = 0
    """Seed of the Monte-Carlo draws (numpy ``default_rng``)."""
    samples: int = 1
    """Monte-Carlo samples per grid point (1 without ``[[random]]``)."""
    timeout_s: float = 600.0
    """Wall time a run may take before it is a timeout row, s."""
    description: str = ""
    """Free text."""
    axes: tuple[GridAxis, ...] = ()
    """``[[axis]]`` in file order."""
    randoms: tuple[RandomAxis, ...] = ()
    """``[[random]]`` in file order."""
    settings: RunSettings = field(default_factory=RunSettings)
    """``[run]``: the options every run starts from."""
    criteria: tuple[tuple[str, Any], ...] = ()
    """``[criteria]`` (name, threshold) in :data:`CRITERIA` order."""
    figures: FigureSpec = field(default_factory=FigureSpec)
    """``[figures]``."""
    bus_connect: tuple[str, ...] = ()
    """End to end: zenoh endpoints (a ``mavform router``) every run publishes to."""

    @property
    def axis_keys(self) -> tuple[str, ...]:
        """Every axis key, grid axes first, in file order (the runs.csv columns)."""
        return tuple(a.key for a in self.axes) + tuple(r.key for r in self.randoms)

    @property
    def grid_points(self) -> int:
        """Number of grid combinations."""
        return math.prod(len(a.values) for a in self.axes)

    @property
    def run_count(self) -> int:
        """Number of runs: grid points x samples."""
        return self.grid_points * self.samples


@dataclass(frozen=True)
class RunSpec:
    """One run of a campaign, ready to fly."""

    index: int
    """Row of runs.csv (grid combination x samples + sample)."""
    values: tuple[tuple[str, Value], ...]
    """(axis key, value) in :attr:`CampaignSpec.axis_keys` order."""
    scenario_text: str
    """The run's whole scenario as TOML (accepted by the scenario loader)."""
    settings: RunSettings
    """Its ``mavform run`` options."""
    key: str
    """Hash of the scenario text, the options, the mode and the package version (resume)."""
