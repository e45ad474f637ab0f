"""timeseries.csv and tlogs as a crash leaves them: whole records on disk, a cut tail ignored."""

from __future__ import annotations

from pathlib import Path

import pytest

from mavform.outputs.files import (
    TIMESERIES_COLUMNS,
    OutputError,
    TimeseriesWriter,
    TlogWriter,
    read_timeseries,
)


def _values(t: float, sysid: int) -> list[object]:
    row: dict[str, object] = {name: 0.0 for name in TIMESERIES_COLUMNS}
    row.update(time_s=t, sysid=sysid, role="leader", fault="", mode="OFFBOARD")
    row.update(avoiding=0, armed=1, link_ok=1, e_f_m=None, e_l_m=None)
    return [row[name] for name in TIMESERIES_COLUMNS]


def test_unflushed_rows_are_at_most_one_second_and_disk_has_whole_lines(tmp_path: Path) -> None:
    path = tmp_path / "timeseries.csv"
    w = TimeseriesWriter(path)
    for k in range(101):  # 5 s at 20 Hz, never closed (as after kill -9)
        w.write_values(_values(k * 0.05, 1))
        text = path.read_text(encoding="ascii")
        assert text.endswith("\n")
        on_disk = text.splitlines()[1:]
        assert all(len(line.split(",")) == len(TIMESERIES_COLUMNS) for line in on_disk)
        last = float(on_disk[-1].split(",")[0]) if on_disk else 0.0
        assert k * 0.05 - last <= 1.0 + 1e-9


def test_reader_drops_a_cut_last_line(tmp_path: Path) -> None:
    path = tmp_path / "timeseries.csv"
    w = TimeseriesWriter(path)
    for k in range(3):
        w.write_values(_values(k * 1.0, 1))
    w.close()
    whole = path.read_bytes()
    path.write_bytes(whole + b"3.000,1,lea")
    rows = read_timeseries(path)
    assert [r["time_s"] for r in rows] == [0.0, 1.0, 2.0]


def test_tlog_is_written_in_whole_records(tmp_path: Path) -> None:
    path = tmp_path / "v.tlog"
    t = TlogWriter(path, 1_735_689_600.0)
    frame = bytes([0xFD, 9, 0, 0, 0, 1, 1, 0, 0, 0]) + bytes(9) + b"\x00\x00"
    for k in range(60):
        t.write(k * 0.05, frame)
        size = path.stat().st_size
        assert size % (8 + len(frame)) == 0
    assert path.stat().st_size >= (8 + len(frame)) * 40  # at most ~1 s behind


def test_reader_keeps_the_dict_readers_rules(tmp_path: Path) -> None:
    # What csv.DictReader did before the column parsers: blank lines skipped; a row with
    # more cells than columns, or without its last (integer) cells, refused with its line.
    path = tmp_path / "timeseries.csv"
    w = TimeseriesWriter(path)
    for k in range(2):
        w.write_values(_values(k * 1.0, 1))
    w.close()
    lines = path.read_text(encoding="ascii").splitlines()
    path.write_text("\n".join([lines[0], lines[1], "", lines[2]]) + "\n", encoding="ascii")
    rows = read_timeseries(path)
    assert [r["time_s"] for r in rows] == [0.0, 1.0]
    assert rows[0]["sysid"] == 1 and rows[0]["role"] == "leader" and rows[0]["e_f_m"] is None
    short = ",".join(lines[2].split(",")[:-2])
    for bad in (lines[1] + ",9", short):
        path.write_text("\n".join([lines[0], bad]) + "\n", encoding="ascii")
        with pytest.raises(OutputError, match=r"timeseries.csv:2: bad row"):
            read_timeseries(path)
