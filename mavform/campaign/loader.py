"""Campaign files: strict TOML into a :class:`~mavform.campaign.spec.CampaignSpec`.

Tables (docs/campaigns.md): ``[campaign]`` (required: ``name``, ``scenario``),
``[set]`` (paths set on the base scenario for every run), ``[run]``
(``mavform run`` options of every run), ``[[axis]]`` (``key``, ``values``),
``[[random]]`` (``key``, one of ``uniform``/``normal``/``integers``/``choice``,
``samples``), ``[criteria]`` and ``[figures]``. Unknown keys, wrong types,
paths that lead nowhere in the base scenario and values the scenario loader
refuses raise :class:`CampaignError` whose message starts with the key, e.g.
``axis[0].values[2]: fault[0].stuck_deg: must be at most 45.0, got 50.0``.
Every run is expanded and checked by the scenario loader before any flies
(:func:`mavform.campaign.grid.expand`).
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from mavform.campaign.paths import PathError, parse_path, set_path
from mavform.campaign.spec import (
    CRITERIA,
    MODES,
    RUN_KEYS,
    CampaignSpec,
    FigureSpec,
    GridAxis,
    RandomAxis,
    RunSettings,
    Value,
)
from mavform.scenario.loader import (
    ScenarioError,
    TomlTable,
    read_scenario_text,
    scenario_from_dict,
)
from mavlayer.errors import MavformError


class CampaignError(MavformError, ValueError):
    """A campaign file that cannot be used, or a campaign that cannot run; names the key."""


def _type_name(value: object) -> str:
    names = {bool: "boolean", int: "integer", float: "number", str: "string"}
    return names.get(type(value), "table" if isinstance(value, dict) else type(value).__name__)


def _any(t: TomlTable, key: str, default: Any) -> Any:
    """A value of any type (the typed getters of TomlTable cover scalars and tables only)."""
    return t._raw(key, default)


def _scalar(value: object, where: str) -> Value:
    if isinstance(value, bool | int | float | str):
        return value
    raise CampaignError(f"{where}: expected a boolean, number or string, got {_type_name(value)}")


def check_run_value(name: str, value: object, mode: str, where: str) -> Value:
    """A ``run.<name>`` value, checked against :data:`RUN_KEYS` (type, range, mode)."""
    spec = RUN_KEYS.get(name)
    if spec is None:
        known = ", ".join(f"run.{k}" for k in RUN_KEYS)
        raise CampaignError(f"{where}: unknown option run.{name} (known: {known})")
    if mode not in spec.modes:
        raise CampaignError(
            f"{where}: run.{name} needs mode = {' or '.join(spec.modes)!r} "
            f"(an in-process run has no MAVLink links or processes)"
        )
    ok = (
        isinstance(value, bool)
        if spec.kind is bool
        else isinstance(value, str)
        if spec.kind is str
        else isinstance(value, int) and not isinstance(value, bool)
        if spec.kind is int
        else isinstance(value, int | float) and not isinstance(value, bool)
    )
    if not ok:
        expected = {bool: "true or false", str: "a string", int: "an integer"}.get(
            spec.kind, "a number"
        )
        raise CampaignError(f"{where}: run.{name}: expected {expected}, got {_type_name(value)}")
    if spec.check is not None:
        problem = spec.check(value)
        if problem:
            raise CampaignError(f"{where}: run.{name}: {problem}")
    return value  # type: ignore[return-value]


def _scenario_check(data: Mapping[str, Any], where: str) -> None:
    try:
        scenario_from_dict(data)
    except ScenarioError as exc:
        raise CampaignError(f"{where}: {exc}") from exc


def _apply(data: Mapping[str, Any], key: str, value: Any, where: str) -> dict[str, Any]:
    try:
        return set_path(data, key, value)
    except PathError as exc:
        raise CampaignError(f"{where}: {exc}") from exc


def _flatten(table: Mapping[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    """``[set]``'s nested tables back into paths (``scenario.duration_s = 20`` unquoted)."""
    out: list[tuple[str, Any]] = []
    for k, v in table.items():
        path = f"{prefix}{k}"
        if isinstance(v, dict):
            out += _flatten(v, f"{path}.")
        else:
            out.append((path, v))
    return out


def _resolve_scenario(ref: str, base_dir: Path) -> tuple[str, str]:
    """The base scenario's text: a path (relative to the campaign file) or a bundled name."""
    path = Path(ref)
    if path.suffix == ".toml" or "/" in ref or "\\" in ref:
        if not path.is_absolute():
            path = base_dir / path
        return read_scenario_text(path)
    return read_scenario_text(ref)


def _grid_axis(t: TomlTable, mode: str, base: Mapping[str, Any]) -> GridAxis:
    key = t.string("key")
    raw = _any(t, "values", [])
    t.finish()
    where = t.key("values")
    if not isinstance(raw, list) or not raw:
        raise CampaignError(f"{where}: expected a non-empty array of values")
    values = tuple(_scalar(v, f"{where}[{i}]") for i, v in enumerate(raw))
    _check_key(t, key, mode)
    seen: set[tuple[str, Value]] = set()
    for i, v in enumerate(values):
        marker = (type(v).__name__, v)  # True and 1 are different values here
        if marker in seen:
            raise CampaignError(f"{where}[{i}]: {v!r} is listed twice")
        seen.add(marker)
        _check_value(key, v, mode, base, f"{where}[{i}]")
    return GridAxis(key, values)


def _check_key(t: TomlTable, key: str, mode: str) -> None:
    where = t.key("key")
    if key == "run" or key.startswith("run."):
        name = key[4:]
        if name not in RUN_KEYS:
            known = ", ".join(f"run.{k}" for k in RUN_KEYS)
            raise CampaignError(f"{where}: unknown option {key} (known: {known})")
        return
    try:
        parse_path(key)
    except PathError as exc:
        raise CampaignError(f"{where}: {exc}") from exc


def _check_value(key: str, value: object, mode: str, base: Mapping[str, Any], where: str) -> None:
    if key.startswith("run."):
        check_run_value(key[4:], value, mode, where)
        return
    _scenario_check(_apply(base, key, value, where), where)


_DISTRIBUTIONS = ("uniform", "normal", "integers", "choice")


def _random_axis(t: TomlTable, mode: str, base: Mapping[str, Any]) -> tuple[RandomAxis, int | None]:
    key = t.string("key")
    samples = t.integer("samples", None, minimum=1, maximum=1_000_000)
    given = [d for d in _DISTRIBUTIONS if d in t.data]
    for d in _DISTRIBUTIONS:
        _any(t, d, None)
    t.finish()
    _check_key(t, key, mode)
    if len(given) != 1:
        raise CampaignError(
            f"{t.key('key')}: give exactly one of {', '.join(_DISTRIBUTIONS)} "
            f"(got {given or 'none'})"
        )
    dist = given[0]
    where = t.key(dist)
    raw = t.data[dist]
    if not isinstance(raw, list) or not raw:
        raise CampaignError(f"{where}: expected an array")
    args = tuple(_scalar(v, f"{where}[{i}]") for i, v in enumerate(raw))
    if dist in ("uniform", "normal", "integers"):
        if len(args) != 2:
            raise CampaignError(f"{where}: expected two numbers, got {len(args)}")
        for i, a in enumerate(args):
            if isinstance(a, bool | str) or (dist == "integers" and not isinstance(a, int)):
                kind = "an integer" if dist == "integers" else "a number"
                raise CampaignError(f"{where}[{i}]: expected {kind}, got {_type_name(a)}")
        lo, hi = float(args[0]), float(args[1])
        if dist in ("uniform", "integers") and not lo < hi:
            raise CampaignError(
                f"{where}: the low end must be below the high end, got {list(args)}"
            )
        if dist == "normal" and not hi > 0.0:
            raise CampaignError(f"{where}: the standard deviation must be positive, got {hi}")
        # Check both ends (a normal's mean and 3 sigma) through the scenario loader.
        probes: tuple[Value, ...] = args if dist != "normal" else (lo,)
    else:
        probes = args
    if (
        key.startswith("run.")
        and dist in ("uniform", "normal")
        and RUN_KEYS[key[4:]].kind is not float
    ):
        raise CampaignError(f"{where}: {key} takes {RUN_KEYS[key[4:]].kind.__name__} values")
    for i, v in enumerate(probes):
        _check_value(key, v, mode, base, f"{where}[{i}]")
    return RandomAxis(key, dist, args), None if samples is None else int(samples)  # type: ignore[arg-type]


def _criteria(t: TomlTable | None) -> tuple[tuple[str, Any], ...]:
    if t is None:
        return ()
    out: list[tuple[str, Any]] = []
    for name, c in CRITERIA.items():
        if c.kind is bool:
            value = t.boolean(name, None)
            if value:
                out.append((name, True))
        else:
            value = t.number(name, None, minimum=0.0)
            if value is not None:
                out.append((name, float(value)))
    t.finish()
    return tuple(out)


def _figures(
    t: TomlTable | None, axis_keys: tuple[str, ...], columns: tuple[str, ...]
) -> FigureSpec:
    if t is None:
        return FigureSpec()
    raw = _any(t, "heatmap", None)
    metric = t.string("metric", "pass")
    aggregate = t.string("aggregate", "mean")
    t.finish()
    heatmap: tuple[str, str] | None = None
    if raw is not None:
        if not (isinstance(raw, list) and len(raw) == 2 and all(isinstance(k, str) for k in raw)):
            raise CampaignError(f"{t.key('heatmap')}: expected two axis keys")
        for k in raw:
            if k not in axis_keys:
                raise CampaignError(
                    f"{t.key('heatmap')}: {k!r} is not an axis (axes: {', '.join(axis_keys)})"
                )
        if raw[0] == raw[1]:
            raise CampaignError(f"{t.key('heatmap')}: two different axes are needed")
        heatmap = (raw[0], raw[1])
    if metric != "pass" and metric not in columns:
        raise CampaignError(
            f"{t.key('metric')}: {metric!r} is not a runs.csv metric column "
            f"(pass, {', '.join(columns)})"
        )
    if aggregate not in ("mean", "median", "min", "max"):
        raise CampaignError(f"{t.key('aggregate')}: must be mean, median, min or max")
    return FigureSpec(heatmap, metric, aggregate)


def campaign_from_dict(data: object, base_dir: Path = Path(".")) -> CampaignSpec:
    """Build a :class:`CampaignSpec` from parsed TOML (paths relative to ``base_dir``)."""
    try:
        return _campaign_from_dict(data, base_dir)
    except ScenarioError as exc:  # a TomlTable getter: the message starts with the key
        raise CampaignError(str(exc)) from exc


def _campaign_from_dict(data: object, base_dir: Path) -> CampaignSpec:
    from mavform.campaign.table import metric_columns

    root = TomlTable(data, "")
    c = root.table("campaign", required=True)
    assert c is not None
    name = c.string("name")
    scenario_ref = c.string("scenario")
    mode = c.string("mode", "inprocess")
    seed = int(c.integer("seed", 0, minimum=0))
    timeout_s = float(c.number("timeout_s", 600.0, exclusive_minimum=0.0))
    description = c.string("description", "")
    bus_raw = _any(c, "bus_connect", [])
    c.finish()
    if not name.strip():
        raise CampaignError("campaign.name: must not be empty")
    if mode not in MODES:
        raise CampaignError(f"campaign.mode: must be inprocess or e2e, got {mode!r}")
    if not isinstance(bus_raw, list) or not all(isinstance(e, str) and "/" in e for e in bus_raw):
        raise CampaignError(
            "campaign.bus_connect: expected an array of endpoints like tcp/HOST:PORT"
        )
    if bus_raw and mode != "e2e":
        raise CampaignError(
            'campaign.bus_connect: needs mode = "e2e" (in-process runs have no bus)'
        )
    try:
        text, source = _resolve_scenario(scenario_ref, base_dir)
        base: dict[str, Any] = tomllib.loads(text)
    except ScenarioError as exc:
        raise CampaignError(f"campaign.scenario: {exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise CampaignError(f"campaign.scenario: {source}: not valid TOML: {exc}") from exc
    _scenario_check(base, f"campaign.scenario ({source})")

    set_t = root.table("set")
    if set_t is not None:
        for path, value in _flatten(set_t.data):
            where = f"set.{path}"
            if path.startswith("run."):
                raise CampaignError(f"{where}: run options go in [run], not [set]")
            base = _apply(base, path, value, where)
        set_t.used.update(set_t.data)
        set_t.finish()
        _scenario_check(base, "set")

    settings = RunSettings()
    run_t = root.table("run")
    if run_t is not None:
        for key, value in run_t.data.items():
            v = check_run_value(key, value, mode, f"run.{key}")
            settings = settings.with_value(key, v)
        run_t.used.update(run_t.data)
        run_t.finish()

    axes = tuple(_grid_axis(t, mode, base) for t in root.tables("axis"))
    randoms: list[RandomAxis] = []
    samples: int | None = None
    for t in root.tables("random"):
        axis, n = _random_axis(t, mode, base)
        if n is not None:
            if samples is not None and n != samples:
                raise CampaignError(
                    f"{t.key('samples')}: must equal the first [[random]]'s samples ({samples}): "
                    "the Monte-Carlo samples are drawn jointly"
                )
            samples = n
        randoms.append(axis)
    if randoms and samples is None:
        raise CampaignError("random[0].samples: missing (required with [[random]])")
    keys = [a.key for a in axes] + [r.key for r in randoms]
    for i, k in enumerate(keys):
        if keys.index(k) != i:
            raise CampaignError(f"{k}: is an axis twice")
    criteria = _criteria(root.table("criteria"))
    columns = metric_columns(scenario_from_dict(base))
    figures = _figures(root.table("figures"), tuple(keys), columns)
    root.finish()
    return CampaignSpec(
        name=name,
        scenario=scenario_ref,
        scenario_data=base,
        mode=mode,
        seed=seed,
        samples=samples or 1,
        timeout_s=timeout_s,
        description=description,
        axes=axes,
        randoms=tuple(randoms),
        settings=settings,
        criteria=criteria,
        figures=figures,
        bus_connect=tuple(bus_raw),
    )


def parse_campaign(text: str, source: str = "<string>", base_dir: Path = Path(".")) -> CampaignSpec:
    """Parse campaign TOML text; ``source`` names it in errors of TOML syntax."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CampaignError(f"{source}: not valid TOML: {exc}") from exc
    return campaign_from_dict(data, base_dir)


def load_campaign(path: Path) -> CampaignSpec:
    """Load a campaign file (its scenario path is relative to the file's folder)."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise CampaignError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise CampaignError(f"{path}: not UTF-8 text") from exc
    return parse_campaign(text, str(path), path.parent)
