"""A campaign's runs: every grid combination x the Monte-Carlo samples, each checked.

Order: the grid axes vary like nested loops in file order (the first axis
slowest), the samples innermost, so ``index = grid_point * samples + sample``.
The samples are drawn once from ``numpy.random.default_rng(seed)``: for each
``[[random]]`` in file order, ``samples`` values at once (``uniform``:
``rng.uniform(lo, hi, n)``; ``normal``: ``rng.normal(mean, std, n)``;
``integers``: ``rng.integers(lo, hi, n, endpoint=True)``; ``choice``: indices
from ``rng.integers(0, len, n)``), so sample ``k`` is the same on every grid
point and a random axis added at the end leaves the earlier ones' draws as
they were. Each run's scenario is the base TOML with its values set
(:mod:`mavform.campaign.paths`), checked by the scenario loader and written
back as TOML text; its key hashes that text, the run options, the mode and
the package version (:func:`run_key`).
"""

from __future__ import annotations

import hashlib
import itertools
import json
from collections.abc import Sequence
from typing import Any

import numpy as np

from mavform import __version__
from mavform.campaign.loader import CampaignError
from mavform.campaign.paths import dump_toml, set_path
from mavform.campaign.spec import CampaignSpec, RandomAxis, RunSettings, RunSpec, Value
from mavform.laws.interface import LawError, load_law_class
from mavform.scenario.loader import PAPER_LAW, ScenarioError, scenario_from_dict


def _draw(axis: RandomAxis, rng: np.random.Generator, n: int) -> list[Value]:
    args = axis.arguments
    if axis.distribution == "uniform":
        return [float(x) for x in rng.uniform(float(args[0]), float(args[1]), n)]
    if axis.distribution == "normal":
        return [float(x) for x in rng.normal(float(args[0]), float(args[1]), n)]
    if axis.distribution == "integers":
        return [int(x) for x in rng.integers(int(args[0]), int(args[1]), n, endpoint=True)]
    return [args[int(i)] for i in rng.integers(0, len(args), n)]


def draw_samples(spec: CampaignSpec) -> list[tuple[Value, ...]]:
    """The Monte-Carlo samples: one tuple of random-axis values per sample."""
    if not spec.randoms:
        return [()]
    rng = np.random.default_rng(spec.seed)
    columns = [_draw(axis, rng, spec.samples) for axis in spec.randoms]
    return list(zip(*columns, strict=True))


def run_key(scenario_text: str, settings: RunSettings, mode: str) -> str:
    """SHA-256 of the run's scenario text, options, mode and the package version."""
    doc = {
        "scenario": scenario_text,
        "settings": settings.as_dict(),
        "mode": mode,
        "version": __version__,
    }
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode("utf-8")).hexdigest()


def _describe(values: Sequence[tuple[str, Value]]) -> str:
    return ", ".join(f"{k} = {v!r}" for k, v in values)


def expand(spec: CampaignSpec) -> list[RunSpec]:
    """Every run of ``spec``, in index order, each accepted by the scenario loader.

    Raises :class:`CampaignError` naming the run and its values when one is
    refused (a combination of values the loader does not accept together),
    or a user's law class that cannot be imported.
    """
    samples = draw_samples(spec)
    keys = spec.axis_keys
    runs: list[RunSpec] = []
    laws: dict[str, str] = {}
    grid = itertools.product(*(a.values for a in spec.axes))
    for combo in grid:
        for sample in samples:
            values = tuple(zip(keys, (*combo, *sample), strict=True))
            index = len(runs)
            data: dict[str, Any] = dict(spec.scenario_data)
            settings = spec.settings
            for key, value in values:
                if key.startswith("run."):
                    settings = settings.with_value(key[4:], value)
                else:
                    data = set_path(data, key, value)
            try:
                scenario = scenario_from_dict(data)
            except ScenarioError as exc:
                raise CampaignError(f"run {index} ({_describe(values)}): {exc}") from exc
            if scenario.law.class_path != PAPER_LAW:
                laws.setdefault(scenario.law.class_path, f"run {index} ({_describe(values)})")
            text = dump_toml(data)
            runs.append(RunSpec(index, values, text, settings, run_key(text, settings, spec.mode)))
    for class_path, where in laws.items():
        try:
            load_law_class(class_path)
        except LawError as exc:
            raise CampaignError(f"{where}: {exc}") from exc
    return runs
