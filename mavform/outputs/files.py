"""Run outputs on disk: timeseries.csv, vehicle-<sysid>.tlog, events.jsonl.

Written as the run goes and flushed at least once per second of simulated
time, so a crash (even ``kill -9``) loses at most the last second and what is
on disk stays readable. Floats are formatted with fixed decimals so that two
lockstep runs of the same scenario give byte-identical files.

The tlog is the standard MAVProxy/QGroundControl format: each record is an
8-byte big-endian microsecond Unix timestamp followed by one raw MAVLink
frame; pymavlink's ``mavlogdump.py`` reads it. In lockstep the timestamp is a
fixed epoch plus simulation time, so tlogs are deterministic too.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
import struct
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import IO, TYPE_CHECKING

from mavlayer.errors import MavformError

if TYPE_CHECKING:
    from mavform.outputs.rows_process import RowsProcess

LOCKSTEP_EPOCH_UNIX_S = 1_735_689_600.0
"""Fixed tlog epoch of lockstep runs: 2025-01-01 00:00:00 UTC."""
_TLOG_STAMP = struct.Struct(">Q")


class OutputError(MavformError):
    """An output could not be written or read back."""


@dataclass(frozen=True)
class TimeseriesRow:
    """One manager tick for one vehicle (docs/scenarios.md, "timeseries.csv").

    Formation quantities are None for the leader (it has no slot); they follow
    docs/equations.md: e_f, e_l (eq 2), v*, omega* (eq 8), v_v, omega_v (eq 13).
    """

    time_s: float
    sysid: int
    role: str
    """``leader`` or ``follower``."""
    north_m: float
    east_m: float
    down_m: float
    heading_rad: float
    speed_mps: float
    bank_rad: float
    turn_rate_rps: float
    e_f_m: float | None
    e_l_m: float | None
    v_star_mps: float | None
    omega_star_rps: float | None
    v_v_mps: float | None
    omega_v_rps: float | None
    v_cmd_mps: float
    omega_cmd_rps: float
    avoiding: int
    """1 while the avoidance correction acts on this vehicle."""
    fault: str
    """Stuck actuator names joined by ``+`` (``aileron``), empty when healthy."""
    mode: str
    armed: int
    link_ok: int
    cpa_m: float | None = None
    """Protected law: predicted closest approach within the horizon, m (empty: none near)."""
    t_cpa_s: float | None = None
    """Protected law: time to that closest approach, s."""
    filter_active: int | None = None
    """Protected law: 1 while the look-ahead filter changes the command."""
    against: str | None = None
    """Protected law: ident of the obstacle avoided (``uav-<sysid>``, ``traffic-<icao>``)."""


LOOKAHEAD_COLUMNS: tuple[str, ...] = ("cpa_m", "t_cpa_s", "filter_active", "against")
"""Columns the protected law appends: what its look-ahead decides."""

TIMESERIES_COLUMNS: tuple[str, ...] = tuple(
    f.name for f in fields(TimeseriesRow) if f.name not in LOOKAHEAD_COLUMNS
)
"""The header of timeseries.csv under the paper law, in order (the output contract)."""

PROTECTED_COLUMNS: tuple[str, ...] = TIMESERIES_COLUMNS + LOOKAHEAD_COLUMNS
"""The header under the protected law: the contract's columns, then the look-ahead's."""


def timeseries_columns(law: str) -> tuple[str, ...]:
    """The header timeseries.csv has under avoidance law ``law``."""
    return PROTECTED_COLUMNS if law == "protected" else TIMESERIES_COLUMNS


_DECIMALS = {
    "time_s": 3,
    "north_m": 3,
    "east_m": 3,
    "down_m": 3,
    "heading_rad": 6,
    "speed_mps": 4,
    "bank_rad": 6,
    "turn_rate_rps": 6,
    "e_f_m": 4,
    "e_l_m": 4,
    "v_star_mps": 4,
    "omega_star_rps": 6,
    "v_v_mps": 4,
    "omega_v_rps": 6,
    "v_cmd_mps": 4,
    "omega_cmd_rps": 6,
    "cpa_m": 3,
    "t_cpa_s": 3,
}


def format_value(name: str, value: object) -> str:
    """Deterministic text of one cell (fixed decimals, no ``-0``, empty for None/NaN)."""
    return _CELL_FORMATTERS.get(name, _format_float_6)(value)


_FORMAT_SPEC: dict[Callable[[object], str], str] = {}
"""Each float formatter's ``%`` spec (``%.3f``), for the line formats of :func:`format_row`."""


_NEEDS_QUOTES = re.compile(r'[,"\r\n]')


def csv_text(text: str) -> str:
    """A text cell as :mod:`csv` writes it: quoted, its quotes doubled, when it holds a
    comma, a quote or a line break (a law's obstacle name, a fault's text); else as is."""
    return '"' + text.replace('"', '""') + '"' if _NEEDS_QUOTES.search(text) else text


def _float_formatter(decimals: int) -> Callable[[object], str]:
    """A cell formatter: ``%.<decimals>f`` for floats (same digits as ``f"{x:.nf}"``)."""
    spec = f"%.{decimals}f"

    def cell(value: object) -> str:
        if value is None:
            return ""
        if isinstance(value, float):
            if not math.isfinite(value):
                return ""
            text = spec % value
            if text[0] == "-" and float(text) == 0.0:
                text = text[1:]
            return text
        return csv_text(str(value))

    _FORMAT_SPEC[cell] = spec
    return cell


_format_float_6 = _float_formatter(6)
_CELL_FORMATTERS: dict[str, Callable[[object], str]] = {
    name: _float_formatter(decimals) for name, decimals in _DECIMALS.items()
}


def _formatters(columns: Sequence[str]) -> tuple[Callable[[object], str], ...]:
    return tuple(_CELL_FORMATTERS.get(name, _format_float_6) for name in columns)


_COLUMN_FORMATTERS: tuple[Callable[[object], str], ...] = _formatters(TIMESERIES_COLUMNS)
"""One formatter per column, in TIMESERIES_COLUMNS order."""
_PROTECTED_FORMATTERS = _formatters(PROTECTED_COLUMNS)


def format_row(values: Sequence[object], columns: Sequence[str] = TIMESERIES_COLUMNS) -> str:
    """One CSV line (with newline) from the values in ``columns`` order.

    The common row is written by one ``%`` of a line format made once per row
    shape (the column set and each value's type): floats as ``%.<n>f``, other
    values as ``str``, None as an empty cell. A float cell that reads as minus
    zero loses its sign there (:func:`_unsigned_zeros`); a row whose text holds
    ``nan`` or ``inf``, or a text cell :func:`csv_text` must quote, is made again
    cell by cell (:func:`format_value`'s rules), so the bytes are the same either
    way (docs/scale-history.md).
    """
    formatters = (
        _PROTECTED_FORMATTERS if tuple(columns) == PROTECTED_COLUMNS else _COLUMN_FORMATTERS
    )
    if len(values) != len(formatters):
        raise OutputError(f"{len(values)} values for {len(formatters)} columns")
    shape = (formatters, tuple(map(type, values)))
    line_format = _LINE_FORMATS.get(shape)
    if line_format is None:
        line_format = _line_format(formatters, shape[1])
    fmt, has_none = line_format
    line = fmt % (tuple(v for v in values if v is not None) if has_none else tuple(values))
    if (
        line.count(",") != len(values) - 1
        or '"' in line
        or "\r" in line
        or line.index("\n") != len(line) - 1
    ):
        return _cell_by_cell(formatters, values)  # a text cell to quote (csv_text)
    if "nan" in line or "inf" in line:
        return _cell_by_cell(formatters, values)
    if "-0.0" in line and _NEGATIVE_ZERO.search(line):
        unsigned = _unsigned_zeros(line, shape[1])
        return _cell_by_cell(formatters, values) if unsigned is None else unsigned
    return line


def _cell_by_cell(formatters: Sequence[Callable[[object], str]], values: Sequence[object]) -> str:
    return ",".join([f(v) for f, v in zip(formatters, values, strict=True)]) + "\n"


def _unsigned_zeros(line: str, types: tuple[type, ...]) -> str | None:
    """``line`` with the sign taken off every float cell that reads as minus zero.

    A float's cell formatter writes ``-0.000`` as ``0.000``; a ``str`` cell keeps its
    text. None when a match is not a float cell (the row is then made cell by cell).
    ``line``'s commas are its cell boundaries: a row whose text needs quoting never
    comes here (:func:`format_row`).
    """
    out: list[str] = []
    last = 0
    for m in _NEGATIVE_ZERO.finditer(line):
        minus = m.start() + (1 if line[m.start()] == "," else 0)
        if not issubclass(types[line.count(",", 0, minus)], float):
            return None
        out.append(line[last:minus])
        last = minus + 1
    out.append(line[last:])
    return "".join(out)


_LINE_FORMATS: dict[tuple[object, tuple[type, ...]], tuple[str, bool]] = {}
"""Line formats by row shape (formatters, value types): at most a few per run."""
_LINE_FORMATS_MAX = 4096
_NEGATIVE_ZERO = re.compile(r"(?:^|,)-0(?:\.0*)?(?=,|\n)")
"""A cell that reads as minus zero (written without the sign cell by cell)."""


def _line_format(
    formatters: tuple[Callable[[object], str], ...], types: tuple[type, ...]
) -> tuple[str, bool]:
    """The ``%`` format of one row shape, and whether it leaves None cells out."""
    cells = [
        "" if t is type(None) else _FORMAT_SPEC[f] if issubclass(t, float) else "%s"
        for f, t in zip(formatters, types, strict=True)
    ]
    line_format = (",".join(cells) + "\n", type(None) in types)
    if len(_LINE_FORMATS) < _LINE_FORMATS_MAX:
        _LINE_FORMATS[(formatters, types)] = line_format
    return line_format


def _parse_cell(name: str, text: str) -> object:
    return cell_parser(name)(text)


def _int_or_none(text: str) -> object:
    return int(text) if text else None


def _text(text: str) -> object:
    return text


def _float_or_none(text: str) -> object:
    return float(text) if text else None


def cell_parser(name: str) -> Callable[[str], object]:
    """How a column's text is read back (the inverse of its formatter)."""
    if name == "filter_active":
        return _int_or_none
    if name in ("sysid", "avoiding", "armed", "link_ok"):
        return int
    if name in ("role", "fault", "mode", "against"):
        return _text
    return _float_or_none


def _open_raw(path: Path) -> IO[bytes]:
    """An unbuffered binary file: every :func:`write_whole` goes straight to the OS."""
    try:
        return path.open("wb", buffering=0)
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {exc}") from exc


def write_whole(file: IO[bytes], data: bytes) -> None:
    """Write ``data`` with as few ``write`` calls as the OS allows (normally one).

    A chunk always ends on a record boundary (a whole CSV line, a whole tlog
    record), so a ``kill -9`` between chunks leaves only whole records on disk.
    """
    view = memoryview(data)
    for _ in range(1_000_000):
        if not view:
            return
        written = file.write(view)
        if written is None or written <= 0:
            raise OutputError(f"cannot write {getattr(file, 'name', 'output')}: short write")
        view = view[written:]
    raise OutputError("write did not complete")


class TimeseriesWriter:
    """Appends rows to timeseries.csv in memory, written once per sim second in whole lines.

    Each flush is one ``write`` to an unbuffered file of whole lines, so a
    ``kill -9`` loses at most the last second and never leaves half a line.
    With ``process`` the rows are formatted by a child instead
    (:class:`mavform.outputs.rows_process.RowsProcess`), the same bytes, one
    write per tick's rows: :meth:`write_rows` hands them over as values.
    """

    def __init__(
        self,
        path: Path,
        flush_period_s: float = 1.0,
        columns: Sequence[str] = TIMESERIES_COLUMNS,
        *,
        process: bool = False,
    ) -> None:
        if tuple(columns) not in (TIMESERIES_COLUMNS, PROTECTED_COLUMNS):
            raise OutputError("columns: must be TIMESERIES_COLUMNS or PROTECTED_COLUMNS")
        self.path = path
        self.columns = tuple(columns)
        """The header written (TIMESERIES_COLUMNS, or PROTECTED_COLUMNS under the protected law)."""
        self._file: IO[bytes] = _open_raw(path)
        write_whole(self._file, (",".join(self.columns) + "\n").encode("ascii"))
        self._flush_period_s = flush_period_s
        self._last_flush_s = -math.inf
        self._lines: list[str] = []
        self.rows = 0
        self._closed = False
        self.process: RowsProcess | None = None
        """The child that formats the rows (None: this process formats them)."""
        if process:
            from mavform.outputs.rows_process import RowsProcess  # it imports this module

            self._file.close()  # the child appends after the header
            self.process = RowsProcess(path, self.columns)

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._closed

    def write(self, row: TimeseriesRow) -> None:
        """Append one row."""
        self.write_values([getattr(row, name) for name in self.columns])

    def write_values(self, values: Sequence[object]) -> None:
        """Append one row given as values in ``columns`` order (``values[0]`` = time_s)."""
        if self.process is not None:
            self.write_rows([values])
            return
        self._lines.append(format_row(values, self.columns))
        self.rows += 1
        time_s = float(values[0])  # type: ignore[arg-type]
        if time_s - self._last_flush_s >= self._flush_period_s:
            self.flush()
            self._last_flush_s = time_s

    def write_rows(self, rows: Sequence[Sequence[object]]) -> None:
        """Append rows (each as :meth:`write_values` takes it), in order."""
        if self.process is None:
            for values in rows:
                self.write_values(values)
            return
        self.process.send(rows)
        self.rows += len(rows)

    def flush(self) -> None:
        """Write the buffered rows to the OS (one write of whole lines)."""
        if self._lines:
            write_whole(self._file, "".join(self._lines).encode("ascii"))
            self._lines.clear()

    def close(self) -> None:
        """Flush and close (with a child: wait until it has written every row)."""
        if self._closed:
            return
        self._closed = True
        if self.process is not None:
            self.process.close()
            return
        self.flush()
        self._file.close()


def read_whole_lines(path: Path) -> str:
    """timeseries.csv's text up to its last newline (a line cut by a crash is dropped)."""
    try:
        text = path.read_text(encoding="ascii")
    except (OSError, UnicodeDecodeError) as exc:
        raise OutputError(f"cannot read {path}: {exc}") from exc
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    return text


def fit_cells(path: Path, cells: list[str], width: int, line_no: int) -> list[str] | None:
    """A row's cells at the header's ``width``: None for a blank line (skipped, as
    csv.DictReader skips it), missing cells empty (as csv.DictReader), more refused."""
    if not cells:
        return None
    if len(cells) < width:
        return cells + [""] * (width - len(cells))
    if len(cells) > width:
        raise OutputError(f"{path}:{line_no}: bad row: {len(cells)} cells for {width}")
    return cells


def read_timeseries(path: Path) -> list[dict[str, object]]:
    """Read timeseries.csv back into dicts keyed by column (None for empty cells).

    A last line without its newline (a file cut by a crash mid-write) is
    dropped, not parsed.
    """
    reader = csv.reader(io.StringIO(read_whole_lines(path)))
    header = tuple(next(reader, ()))
    if header not in (TIMESERIES_COLUMNS, PROTECTED_COLUMNS):
        raise OutputError(f"{path}: unexpected header {list(header)}")
    parsers = [(name, cell_parser(name)) for name in header]
    width = len(header)
    rows: list[dict[str, object]] = []
    for line_no, read in enumerate(reader, start=2):
        cells = fit_cells(path, read, width, line_no)
        if cells is None:
            continue
        try:
            rows.append(
                {name: parse(cell) for (name, parse), cell in zip(parsers, cells, strict=True)}
            )
        except (ValueError, TypeError) as exc:
            raise OutputError(f"{path}:{line_no}: bad row: {exc}") from exc
    return rows


class TlogWriter:
    """Standard tlog: 8-byte big-endian microsecond timestamp + raw MAVLink frame.

    Records are gathered in memory and written once per ``flush_period_s`` of
    simulation time, in the order they were logged, as one ``write`` of whole
    records to an unbuffered file (a ``kill -9`` never leaves half a record).
    """

    def __init__(self, path: Path, epoch_unix_s: float, flush_period_s: float = 1.0) -> None:
        self.path = path
        self._file: IO[bytes] = _open_raw(path)
        self._epoch_us = round(epoch_unix_s * 1e6)
        self._flush_period_s = flush_period_s
        self._last_flush_s = -math.inf
        self._parts: list[bytes] = []
        self._stamp_time_s = math.nan
        self._stamp = b""
        self.records = 0

    def write(self, time_s: float, frame: bytes) -> None:
        """Log one frame at simulation time ``time_s``."""
        if time_s != self._stamp_time_s:  # frames of one tick share their stamp
            self._stamp_time_s = time_s
            self._stamp = _TLOG_STAMP.pack(self._epoch_us + round(time_s * 1e6))
        parts = self._parts
        parts.append(self._stamp)
        parts.append(frame)
        self.records += 1
        if time_s - self._last_flush_s >= self._flush_period_s:
            self.flush()
            self._last_flush_s = time_s

    def flush(self) -> None:
        """Write the buffered records to the OS (one write of whole records)."""
        if self._parts:
            write_whole(self._file, b"".join(self._parts))
            self._parts.clear()

    def close(self) -> None:
        """Flush and close."""
        if not self._file.closed:
            self.flush()
            self._file.close()


class EventLog:
    """events.jsonl: one JSON object per line, sorted keys, flushed per event."""

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            self._file: IO[str] = path.open("w", encoding="utf-8")
        except OSError as exc:
            raise OutputError(f"cannot write {path}: {exc}") from exc
        self.events: list[dict[str, object]] = []

    def write(self, event: Mapping[str, object]) -> None:
        """Append one event."""
        record = dict(event)
        self.events.append(record)
        self._file.write(json.dumps(record, sort_keys=True, default=str) + "\n")
        self._file.flush()

    def close(self) -> None:
        """Close the file."""
        if not self._file.closed:
            self._file.close()


def write_json(path: Path, data: Mapping[str, object]) -> None:
    """Write a JSON document atomically (temp file then rename)."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    try:
        tmp.write_text(json.dumps(data, indent=2, sort_keys=False) + "\n", encoding="utf-8")
        tmp.replace(path)
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {exc}") from exc


def close_all(outputs: Iterable[TimeseriesWriter | TlogWriter | EventLog]) -> None:
    """Close every output, even if one fails."""
    errors: list[str] = []
    for out in outputs:
        try:
            out.close()
        except OSError as exc:
            errors.append(str(exc))
    if errors:
        raise OutputError("; ".join(errors))
