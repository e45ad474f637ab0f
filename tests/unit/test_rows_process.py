"""timeseries.csv's rows formatted by a child process (mavform.outputs.rows_process).

The child must write the very bytes the manager would have written itself,
whatever the values (numpy scalars, which go by pickle, included); each tick's
rows must reach the file when they are sent, not at the end (a manager killed
with ``kill -9`` loses only what it had not sent); a child that fails must say
so in one line, through the writer, with the rows before it on disk.
"""

from __future__ import annotations

import io
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mavform.outputs.files import (
    PROTECTED_COLUMNS,
    TIMESERIES_COLUMNS,
    OutputError,
    TimeseriesWriter,
    format_row,
)
from mavform.outputs.rows_process import RowsProcess, encode_rows, serve

SPECIALS: list[object] = [
    -0.0,
    0.0,
    -0.0005,
    math.nan,
    math.inf,
    None,
    1e300,
    -5e-7,
    3,
    True,
    "uav-3",
    "",
    "-0.000",
    "a,b",
    np.float64(-0.0001),
    np.float64(2.5),
    np.int64(7),
]


def _ticks(columns: tuple[str, ...], n_ticks: int, per_tick: int, seed: int) -> list[list[list]]:
    """Random ticks of rows: time first, then specials or floats of every magnitude."""
    rng = np.random.default_rng(seed)
    ticks = []
    for k in range(n_ticks):
        rows = []
        for _ in range(per_tick):
            row: list[object] = [k * 0.05]
            for _c in columns[1:]:
                r = rng.random()
                if r < 0.3:
                    row.append(SPECIALS[int(rng.integers(len(SPECIALS)))])
                else:
                    row.append(float(rng.normal() * 10.0 ** rng.integers(-8, 6)))
            rows.append(row)
        ticks.append(rows)
    return ticks


@pytest.mark.parametrize("columns", [TIMESERIES_COLUMNS, PROTECTED_COLUMNS])
def test_the_child_writes_the_bytes_the_manager_would(tmp_path: Path, columns: tuple) -> None:
    ticks = _ticks(columns, n_ticks=60, per_tick=25, seed=3)
    here = TimeseriesWriter(tmp_path / "here.csv", columns=columns)
    child = TimeseriesWriter(tmp_path / "child.csv", columns=columns, process=True)
    assert here.process is None and child.process is not None
    for rows in ticks:
        here.write_rows(rows)
        child.write_rows(rows)
    child.write_values(ticks[0][0])  # one row alone goes the same way
    here.write_values(ticks[0][0])
    here.close()
    child.close()
    child.close()  # idempotent
    assert child.closed and child.rows == here.rows == 60 * 25 + 1
    data = (tmp_path / "child.csv").read_bytes()
    assert data == (tmp_path / "here.csv").read_bytes()
    assert data.count(b"\n") == 60 * 25 + 2


def test_numpy_values_go_by_pickle_and_keep_their_text() -> None:
    rows = [[0.05, np.float64(-0.0001), np.int64(7), "a,b"]]
    assert encode_rows(rows)[:1] == b"P"
    assert encode_rows([[0.05, 1.5, None, "x"]])[:1] == b"M"


def test_a_tick_reaches_the_file_when_it_is_sent(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    writer = TimeseriesWriter(path, columns=TIMESERIES_COLUMNS, process=True)
    rows = _ticks(TIMESERIES_COLUMNS, n_ticks=1, per_tick=5, seed=4)[0]
    writer.write_rows(rows)
    expected = (",".join(TIMESERIES_COLUMNS) + "\n").encode() + "".join(
        format_row(r, TIMESERIES_COLUMNS) for r in rows
    ).encode()
    seen = b""
    deadline = time.monotonic() + 30.0
    for _ in range(3000):  # bounded: the child writes while the writer is still open
        seen = path.read_bytes()
        if seen == expected or time.monotonic() > deadline:
            break
        time.sleep(0.01)
    assert seen == expected
    writer.close()
    assert path.read_bytes() == expected


def test_a_failing_child_says_so_with_the_rows_before_it_on_disk(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    path.write_text(",".join(TIMESERIES_COLUMNS) + "\n")
    child = RowsProcess(path, TIMESERIES_COLUMNS)
    good = _ticks(TIMESERIES_COLUMNS, n_ticks=1, per_tick=3, seed=5)[0]
    child.send(good)
    child._stdin.write(b"X\x03\x00\x00\x00abc")  # a frame of an unknown kind
    with pytest.raises(OutputError, match=r"rows process of .* exited 2: .*unknown frame kind"):
        child.close()
    assert path.read_text().count("\n") == 1 + 3


def test_serve_refuses_a_cut_frame() -> None:
    frame = encode_rows([[0.0, 1, "leader"]])
    out = io.BytesIO()
    with pytest.raises(ValueError, match="bytes into a frame"):
        serve(io.BytesIO(frame[:-2]), out, TIMESERIES_COLUMNS)
    assert serve(io.BytesIO(b""), out, TIMESERIES_COLUMNS) == 0


def test_the_module_refuses_bad_arguments() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "mavform.outputs.rows_process", "only-a-path"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == ["usage: rows_process PATH contract|protected"]
