"""timeseries.csv read back as columns: one array per column, for metrics and figures at scale.

:func:`mavform.outputs.files.read_timeseries` gives a dict per row, about
1.4 kB each: at 250 UAVs a 200 s real-time run's 708,000 rows took 1.7 GB
and 14 s to read back (docs/scale-history.md, "250 UAVs in real time on the slower
machine, and the outputs as columns"). :func:`read_timeseries_columns` reads the same file into
:class:`TimeseriesColumns`: the numeric columns as numpy arrays (8 bytes a
cell), the text columns as lists of shared strings, a chunk of lines at a
time. The values are the row reader's: the same cells, the same rule for a
last line cut by a crash, the same errors (one line, with the line number);
``rows()`` gives the dicts back, value for value (tests/unit/test_columns.py).
"""

from __future__ import annotations

import csv
import io
import itertools
import math
from collections.abc import Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mavform.outputs.files import (
    PROTECTED_COLUMNS,
    TIMESERIES_COLUMNS,
    OutputError,
    cell_parser,
    fit_cells,
    read_whole_lines,
)

CHUNK_LINES = 50_000
"""Lines parsed and converted at a time (bounds the memory of the text cells)."""

INT_COLUMNS = ("sysid", "avoiding", "armed", "link_ok")
"""Columns read as int64 (never empty)."""

NULLABLE_INT_COLUMNS = ("filter_active",)
"""Int columns that may be empty: float64 with NaN (and ``empty``), ints again in ``rows()``."""

TEXT_COLUMNS = ("role", "fault", "mode", "against")
"""Columns kept as text."""


@dataclass
class TimeseriesColumns:
    """The columns of one timeseries.csv, in file order.

    ``numeric[name]`` is a float64 (int64 for :data:`INT_COLUMNS`) array;
    ``text[name]`` a list of str; ``empty[name]`` the cells of a float column
    that were empty (None in a row; NaN in its array), for the columns that
    had any.
    """

    header: tuple[str, ...]
    """The columns read, in file order."""
    numeric: dict[str, np.ndarray] = field(default_factory=dict)
    text: dict[str, list[str]] = field(default_factory=dict)
    empty: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.numeric["time_s"]) if "time_s" in self.numeric else 0

    def has(self, name: str) -> bool:
        """Whether the file has column ``name``."""
        return name in self.numeric or name in self.text

    def floats(self, name: str) -> np.ndarray:
        """Column ``name`` as float64 (NaN for empty cells, all NaN if absent)."""
        values = self.numeric.get(name)
        if values is None:
            return np.full(len(self), math.nan)
        return values.astype(np.float64, copy=False)

    def by_vehicle(self) -> tuple[np.ndarray, list[tuple[int, int, int]]]:
        """The rows grouped by vehicle: ``order`` (row indices, each vehicle's in file
        order) and, per vehicle, ``(sysid, lo, hi)``: its rows are ``order[lo:hi]``. The
        vehicles come in the order of their first row in the file."""
        sysid = self.numeric["sysid"]
        order = np.argsort(sysid, kind="stable")
        ids, starts = np.unique(sysid[order], return_index=True)
        bounds = [*starts.tolist(), len(order)]
        first_seen = np.argsort(order[starts], kind="stable").tolist()
        return order, [(int(ids[k]), bounds[k], bounds[k + 1]) for k in first_seen]

    def select(self, keep: np.ndarray) -> TimeseriesColumns:
        """The rows where the boolean ``keep`` is true."""
        where = np.flatnonzero(keep).tolist()
        return TimeseriesColumns(
            self.header,
            {name: values[keep] for name, values in self.numeric.items()},
            {name: [values[i] for i in where] for name, values in self.text.items()},
            {name: holes[keep] for name, holes in self.empty.items()},
        )

    def rows(self) -> Iterator[dict[str, object]]:
        """The rows as :func:`mavform.outputs.files.read_timeseries` gives them."""
        columns: list[list[object]] = []
        for name in self.header:
            if name in self.text:
                columns.append(list(self.text[name]))
                continue
            array = self.numeric[name]
            if name in NULLABLE_INT_COLUMNS:
                array = np.where(np.isnan(array), 0, array).astype(np.int64)
            values: list[object] = array.tolist()
            holes = self.empty.get(name)
            if holes is not None:
                for i in np.flatnonzero(holes).tolist():
                    values[i] = None
            columns.append(values)
        header = self.header
        for cells in zip(*columns, strict=True):
            yield dict(zip(header, cells, strict=True))


def read_timeseries_columns(
    path: Path, names: Collection[str] | None = None, chunk_lines: int = CHUNK_LINES
) -> TimeseriesColumns:
    """Read timeseries.csv into :class:`TimeseriesColumns` (module docstring).

    ``names``: only these columns are converted (and kept), in file order; the
    rest are still checked for their count. None: every column.
    """
    text = read_whole_lines(path)
    chunks = _chunks(text, chunk_lines)
    first = next(chunks, [])
    header = tuple(first[0]) if first else ()
    if header not in (TIMESERIES_COLUMNS, PROTECTED_COLUMNS):
        raise OutputError(f"{path}: unexpected header {list(header)}")
    del text
    width = len(header)
    wanted = set(header if names is None else names)
    kept = tuple(n for n in header if n in wanted)
    parts: dict[str, list[np.ndarray]] = {n: [] for n in kept if n not in TEXT_COLUMNS}
    holes: dict[str, list[np.ndarray | None]] = {n: [] for n in parts}
    texts: dict[str, list[str]] = {n: [] for n in kept if n in TEXT_COLUMNS}
    shared: dict[str, str] = {}
    line_no = 1
    for chunk in itertools.chain([first[1:]], chunks):
        rows, lines = _whole_rows(path, chunk, width, line_no + 1)
        line_no += len(chunk)
        if not rows:
            continue
        for name, column in zip(header, zip(*rows, strict=True), strict=True):
            if name not in wanted:
                continue
            if name in texts:
                texts[name].extend(shared.setdefault(c, c) for c in column)
                continue
            values, empty = _convert(path, name, column, lines)
            parts[name].append(values)
            holes[name].append(empty)
    out = TimeseriesColumns(kept)
    for name in kept:
        if name in texts:
            out.text[name] = texts[name]
            continue
        dtype = np.int64 if name in INT_COLUMNS else np.float64
        pieces = parts[name]
        out.numeric[name] = np.concatenate(pieces) if pieces else np.zeros(0, dtype)
        if any(h is not None for h in holes[name]):
            out.empty[name] = np.concatenate(
                [
                    h if h is not None else np.zeros(len(v), bool)
                    for v, h in zip(pieces, holes[name], strict=True)
                ]
            )
    return out


def _chunks(text: str, chunk_lines: int) -> Iterator[list[list[str]]]:
    """The file's lines split into cells, ``chunk_lines`` lines at a time.

    Without a quote or a carriage return in the file (what mavform writes: no
    text cell holds a comma) a line's cells are ``line.split(",")``, which is
    what :mod:`csv` gives it, about five times faster; otherwise :mod:`csv`
    reads the whole file.
    """
    if '"' in text or "\r" in text:
        reader = csv.reader(io.StringIO(text))
        for _ in range(len(text) + 1):
            chunk = list(itertools.islice(reader, chunk_lines))
            if not chunk:
                return
            yield chunk
        return
    start = 0
    for _ in range(len(text) + 1):
        if start >= len(text):
            return
        end = start
        for _ in range(chunk_lines):
            end = text.find("\n", end) + 1
            if end == 0:
                end = len(text)
                break
        yield [line.split(",") if line else [] for line in text[start:end].splitlines()]
        start = end


def _whole_rows(
    path: Path, chunk: list[list[str]], width: int, first: int
) -> tuple[list[list[str]], list[int]]:
    """The chunk's rows at the header's width (blank lines dropped, short rows padded), and
    the line number of each."""
    rows: list[list[str]] = []
    lines: list[int] = []
    for k, read in enumerate(chunk):
        cells = fit_cells(path, read, width, first + k)
        if cells is not None:
            rows.append(cells)
            lines.append(first + k)
    return rows, lines


def _convert(
    path: Path, name: str, column: tuple[str, ...], lines: list[int]
) -> tuple[np.ndarray, np.ndarray | None]:
    """One chunk of a numeric column: (values, which cells were empty or None if none)."""
    is_int = name in INT_COLUMNS
    try:
        if "" not in column:
            return np.array(column, dtype=np.int64 if is_int else np.float64), None
        if not is_int:
            empty = np.array([not c for c in column], dtype=bool)
            return np.array([c or "nan" for c in column], dtype=np.float64), empty
    except (ValueError, TypeError, OverflowError):
        pass
    # A cell numpy refused (or an empty int): the row reader's error, at its line.
    parse = cell_parser(name)
    for cell, line in zip(column, lines, strict=True):
        try:
            parse(cell)
        except (ValueError, TypeError) as exc:
            raise OutputError(f"{path}:{line}: bad row: {exc}") from exc
    raise OutputError(f"{path}:{lines[0]}: bad row: a {name} cell is not a number")
