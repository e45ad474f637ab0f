"""Paths into a scenario's TOML tables (``fault[0].stuck_deg``), and TOML text back out.

A path is dot-separated names, each optionally indexed into an array of
tables: ``avoidance.enabled``, ``follower[1].slot.lateral_m``,
``obstacle[0].velocity.east_mps``. :func:`set_path` writes a value into a
copy of the parsed TOML: an array entry must exist in the base scenario (a
campaign varies what is there, it does not add vehicles), a missing plain
table is created (``avoidance`` in a file without ``[avoidance]``), and
whether the key itself is allowed is left to the scenario loader, which
refuses an unknown one with its own message. :func:`dump_toml` writes the
result as TOML text that :mod:`tomllib` reads back to the same data (floats
with ``repr``, so exactly).
"""

from __future__ import annotations

import copy
import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from mavlayer.errors import MavformError


class PathError(MavformError, ValueError):
    """A path that is malformed or does not lead into the scenario."""


_SEGMENT = re.compile(r"^([A-Za-z0-9_-]+)(?:\[(\d+)\])?$")


@dataclass(frozen=True)
class Segment:
    """One step of a path: a table name, and an index into an array of tables."""

    name: str
    index: int | None = None


def parse_path(path: str) -> tuple[Segment, ...]:
    """``"fault[0].stuck_deg"`` -> (Segment("fault", 0), Segment("stuck_deg"))."""
    if not isinstance(path, str) or not path:
        raise PathError(f"{path!r}: expected a path like fault[0].stuck_deg")
    out = []
    for part in path.split("."):
        m = _SEGMENT.match(part)
        if m is None:
            raise PathError(f"{path}: {part!r} is not a name or name[index]")
        out.append(Segment(m.group(1), None if m.group(2) is None else int(m.group(2))))
    if out[-1].index is not None:
        raise PathError(f"{path}: must end in a key, not an array entry")
    return tuple(out)


def _where(segments: tuple[Segment, ...], k: int) -> str:
    parts = [s.name if s.index is None else f"{s.name}[{s.index}]" for s in segments[: k + 1]]
    return ".".join(parts)


def set_path(data: Mapping[str, Any], path: str, value: Any) -> dict[str, Any]:
    """A deep copy of ``data`` with ``path`` set to ``value`` (module docstring)."""
    segments = parse_path(path)
    root: dict[str, Any] = copy.deepcopy(dict(data))
    table: dict[str, Any] = root
    for k, seg in enumerate(segments[:-1]):
        here = _where(segments, k)
        node = table.get(seg.name)
        if seg.index is not None:
            if not isinstance(node, list):
                raise PathError(f"{path}: the scenario has no [[{seg.name}]] entries")
            if seg.index >= len(node):
                raise PathError(
                    f"{path}: the scenario has no {here} (it has {len(node)} [[{seg.name}]])"
                )
            node = node[seg.index]
        elif node is None:
            node = table[seg.name] = {}
        elif isinstance(node, list):
            raise PathError(f"{path}: {here} is an array of tables: index it ({here}[0])")
        if not isinstance(node, dict):
            raise PathError(f"{path}: {here} is not a table")
        table = node
    leaf = segments[-1].name
    if isinstance(table.get(leaf), dict | list):
        raise PathError(f"{path}: is a table, not a value (name one of its keys)")
    table[leaf] = value
    return root


def _key(name: str) -> str:
    return name if re.match(r"^[A-Za-z0-9_-]+$", name) else json.dumps(name)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise PathError(f"cannot write {type(v).__name__} {v!r} as TOML")


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, Mapping) for x in v)


def _dump_table(table: Mapping[str, Any], prefix: str, lines: list[str]) -> None:
    scalars = [(k, v) for k, v in table.items() if not isinstance(v, Mapping)]
    scalars = [(k, v) for k, v in scalars if not _is_table_array(v)]
    for k, v in scalars:
        lines.append(f"{_key(k)} = {_value(v)}")
    for k, v in table.items():
        name = f"{prefix}{_key(k)}"
        if isinstance(v, Mapping):
            lines.append("")
            lines.append(f"[{name}]")
            _dump_table(v, f"{name}.", lines)
        elif _is_table_array(v):
            for item in v:
                lines.append("")
                lines.append(f"[[{name}]]")
                _dump_table(item, f"{name}.", lines)


def dump_toml(data: Mapping[str, Any]) -> str:
    """TOML text of parsed TOML ``data`` (tables, arrays of tables, scalars, arrays)."""
    lines: list[str] = []
    _dump_table(data, "", lines)
    return "\n".join(lines).lstrip("\n") + "\n"
