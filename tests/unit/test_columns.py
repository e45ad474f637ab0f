"""timeseries.csv read back as columns (mavform.outputs.columns).

The columns must hold the row reader's values exactly (type and bits, None
for an empty cell, NaN for "nan"), on both of its paths (``str.split`` when
the file has no quote, :mod:`csv` when the writer quoted a text cell holding a
comma, a quote or a line break) and across
chunk boundaries; errors must be the row reader's, at the same line; and the
metrics and the figures' series computed from columns must be the ones
computed from rows.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import orjson
import pytest

from mavform.outputs import metrics, plots
from mavform.outputs.columns import INT_COLUMNS, TEXT_COLUMNS, read_timeseries_columns
from mavform.outputs.files import (
    PROTECTED_COLUMNS,
    TIMESERIES_COLUMNS,
    OutputError,
    TimeseriesWriter,
    read_timeseries,
)
from mavform.scenario.loader import load_scenario

FLOAT_SPECIALS: list[object] = [None, math.nan, math.inf, -math.inf, -0.0, 0.0, 1e300, -5e-7]


def _rows(columns: tuple[str, ...], n: int, seed: int, comma: bool = False) -> list[list[object]]:
    """Random rows of every column type; with ``comma``, text cells that must be quoted."""
    rng = np.random.default_rng(seed)
    texts = ["leader", "follower", "", "uav-3", "OFFBOARD"]
    if comma:
        texts += ["a,b", 'stuck "20 deg"', "two\nlines"]
    out = []
    for k in range(n):
        row: list[object] = []
        for name in columns:
            r = rng.random()
            if name == "time_s":
                row.append(k // 3 * 0.05)
            elif name == "sysid":
                row.append(1 + k % 3)
            elif name in INT_COLUMNS:
                row.append(int(rng.integers(0, 2)))
            elif name == "filter_active":
                row.append(None if r < 0.3 else int(rng.integers(0, 2)))
            elif name in TEXT_COLUMNS:
                row.append(texts[int(rng.integers(len(texts)))])
            elif r < 0.25:
                row.append(FLOAT_SPECIALS[int(rng.integers(len(FLOAT_SPECIALS)))])
            else:
                row.append(float(rng.normal() * 10.0 ** rng.integers(-6, 5)))
        out.append(row)
    return out


def _key(value: object) -> tuple[str, object]:
    if isinstance(value, float):
        return ("float", struct.pack("<d", value))
    return (type(value).__name__, value)


def _write(path: Path, columns: tuple[str, ...], rows: list[list[object]]) -> None:
    writer = TimeseriesWriter(path, columns=columns)
    writer.write_rows(rows)
    writer.close()


@pytest.mark.parametrize("columns", [TIMESERIES_COLUMNS, PROTECTED_COLUMNS])
@pytest.mark.parametrize("comma", [False, True])
def test_the_columns_hold_the_row_readers_values(
    tmp_path: Path, columns: tuple[str, ...], comma: bool
) -> None:
    path = tmp_path / "timeseries.csv"
    written = _rows(columns, 500, seed=7, comma=comma)
    _write(path, columns, written)
    assert ('"' in path.read_text()) == comma  # both reading paths are taken
    expected = read_timeseries(path)
    text_at = [i for i, name in enumerate(columns) if name in TEXT_COLUMNS]
    assert [[r[i] for i in text_at] for r in written] == [
        [list(r.values())[i] for i in text_at] for r in expected
    ], "the text cells come back as written"
    for chunk_lines in (7, 500, 50_000):
        got = list(read_timeseries_columns(path, chunk_lines=chunk_lines).rows())
        assert len(got) == len(expected) == 500
        for a, b in zip(expected, got, strict=True):
            assert list(a) == list(b)
            assert [_key(v) for v in a.values()] == [_key(v) for v in b.values()]


def test_a_cut_last_line_and_blank_lines_are_read_as_the_row_reader_reads_them(
    tmp_path: Path,
) -> None:
    path = tmp_path / "timeseries.csv"
    _write(path, TIMESERIES_COLUMNS, _rows(TIMESERIES_COLUMNS, 20, seed=1))
    text = path.read_text()
    lines = text.splitlines(keepends=True)
    path.write_text("".join(lines[:5]) + "\n" + "".join(lines[5:]) + lines[6][:17])
    expected = read_timeseries(path)
    got = list(read_timeseries_columns(path, chunk_lines=4).rows())
    assert len(got) == len(expected) == 20
    assert [[_key(v) for v in r.values()] for r in got] == [
        [_key(v) for v in r.values()] for r in expected
    ]


@pytest.mark.parametrize(
    ("line", "what"),
    [("1.0,x", "bad row"), ("", "bad row")],
)
def test_a_bad_cell_gives_the_row_readers_error_at_its_line(
    tmp_path: Path, line: str, what: str
) -> None:
    path = tmp_path / "timeseries.csv"
    _write(path, TIMESERIES_COLUMNS, _rows(TIMESERIES_COLUMNS, 12, seed=2))
    lines = path.read_text().splitlines(keepends=True)
    cells = lines[9].rstrip("\n").split(",")
    cells[1] = line  # the sysid of line 10: not an int
    lines[9] = ",".join(cells) + "\n"
    path.write_text("".join(lines))
    with pytest.raises(OutputError) as row_error:
        read_timeseries(path)
    with pytest.raises(OutputError) as column_error:
        read_timeseries_columns(path, chunk_lines=4)
    assert what in str(column_error.value)
    assert str(column_error.value) == str(row_error.value)
    assert ":10:" in str(column_error.value)


def test_a_broken_header_or_row_width_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "timeseries.csv"
    path.write_text("a,b\n1,2\n")
    with pytest.raises(OutputError, match="unexpected header"):
        read_timeseries_columns(path)
    _write(path, TIMESERIES_COLUMNS, _rows(TIMESERIES_COLUMNS, 3, seed=3))
    path.write_text(path.read_text() + "1" + ",0" * len(TIMESERIES_COLUMNS) + "\n")
    with pytest.raises(OutputError, match=r":5: bad row: \d+ cells"):
        read_timeseries_columns(path)


def test_metrics_and_figure_series_from_columns_are_those_from_rows(tmp_path: Path) -> None:
    """A formation's flight as the time series holds it: the same metrics.json, the same
    series for the figures, reading only the columns each declares."""
    scenario = load_scenario("paper-s1")
    rng = np.random.default_rng(11)
    rows: list[list[object]] = []
    for k in range(2000):
        t = k * 0.1
        for sysid in (1, 2, 3):
            row = dict.fromkeys(PROTECTED_COLUMNS, 0.0)
            row.update(
                time_s=t,
                sysid=sysid,
                role="leader" if sysid == 1 else "follower",
                north_m=12.0 * t - 10.0 * (sysid - 1) + rng.normal(),
                east_m=30.0 * (sysid - 2) + rng.normal(),
                e_f_m=None if sysid == 1 else rng.normal() * 3.0,
                e_l_m=None if sysid == 1 else rng.normal() * 3.0,
                avoiding=int(400 < k < 520 and sysid == 2),
                fault="",
                mode="OFFBOARD",
                armed=1,
                link_ok=1,
                filter_active=None if sysid == 1 else 0,
                against="uav-3" if 400 < k < 520 and sysid == 2 else "",
            )
            rows.append(list(row.values()))
    path = tmp_path / "timeseries.csv"
    _write(path, PROTECTED_COLUMNS, rows)
    as_rows = read_timeseries(path)
    as_columns = read_timeseries_columns(path, metrics.COLUMNS_READ + plots.COLUMNS_READ)
    a = metrics.compute_metrics(as_rows, scenario, wall_s=1.0)
    b = metrics.compute_metrics(as_columns, scenario, wall_s=1.0)
    assert a["avoidance"], "the episode is there to compare"
    assert orjson.dumps(a, option=orjson.OPT_SORT_KEYS) == orjson.dumps(
        b, option=orjson.OPT_SORT_KEYS
    )
    series_rows, series_columns = plots._series(as_rows), plots._series(as_columns)
    assert list(series_rows) == list(series_columns) == [1, 2, 3]
    for sysid, s in series_rows.items():
        assert orjson.dumps(s) == orjson.dumps(series_columns[sysid])
