"""Unit tests of mavform.outputs.files: deterministic CSV, readable tlog, strict read-back."""

from __future__ import annotations

import dataclasses
import math
import struct
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from mavform.outputs.files import (
    LOCKSTEP_EPOCH_UNIX_S,
    PROTECTED_COLUMNS,
    TIMESERIES_COLUMNS,
    OutputError,
    TimeseriesRow,
    TimeseriesWriter,
    TlogWriter,
    format_row,
    format_value,
    read_timeseries,
    timeseries_columns,
)


def _row(t: float, sysid: int = 2, e_f: float | None = 1.23456789) -> TimeseriesRow:
    return TimeseriesRow(
        time_s=t,
        sysid=sysid,
        role="follower",
        north_m=-0.0001,
        east_m=2.5,
        down_m=0.0,
        heading_rad=0.1,
        speed_mps=10.0,
        bank_rad=-1e-9,
        turn_rate_rps=0.0,
        e_f_m=e_f,
        e_l_m=math.nan,
        v_star_mps=10.0,
        omega_star_rps=0.0,
        v_v_mps=0.0,
        omega_v_rps=0.0,
        v_cmd_mps=10.0,
        omega_cmd_rps=0.0,
        avoiding=0,
        fault="aileron",
        mode="OFFBOARD",
        armed=1,
        link_ok=1,
    )


def test_format_is_fixed_and_never_negative_zero() -> None:
    assert format_value("north_m", -0.0001) == "0.000"
    assert format_value("bank_rad", -1e-9) == "0.000000"
    assert format_value("e_f_m", None) == ""
    assert format_value("e_f_m", math.inf) == ""
    assert format_value("north_m", -12.3456) == "-12.346"


def test_csv_round_trip_and_identical_bytes(tmp_path: Path) -> None:
    paths = []
    for k in range(2):
        path = tmp_path / f"ts{k}.csv"
        writer = TimeseriesWriter(path)
        for i in range(30):
            writer.write(_row(i * 0.05))
        writer.close()
        paths.append(path)
    assert paths[0].read_bytes() == paths[1].read_bytes()
    rows = read_timeseries(paths[0])
    assert len(rows) == 30
    assert tuple(rows[0]) == TIMESERIES_COLUMNS
    assert rows[3]["e_f_m"] == pytest.approx(1.2346)
    assert rows[3]["e_l_m"] is None
    assert rows[3]["sysid"] == 2 and rows[3]["fault"] == "aileron"


def test_protected_law_appends_the_look_ahead_columns(tmp_path: Path) -> None:
    assert timeseries_columns("paper") == TIMESERIES_COLUMNS  # the contract, unchanged
    assert timeseries_columns("protected") == PROTECTED_COLUMNS
    assert PROTECTED_COLUMNS[: len(TIMESERIES_COLUMNS)] == TIMESERIES_COLUMNS
    assert PROTECTED_COLUMNS[len(TIMESERIES_COLUMNS) :] == (
        "cpa_m",
        "t_cpa_s",
        "filter_active",
        "against",
    )
    path = tmp_path / "ts.csv"
    writer = TimeseriesWriter(path, columns=PROTECTED_COLUMNS)
    row = _row(0.0)
    writer.write(
        dataclasses.replace(row, cpa_m=57.123456, t_cpa_s=12.5, filter_active=1, against="uav-3")
    )
    writer.write(_row(0.05))  # none near: empty look-ahead cells
    writer.close()
    lines = path.read_text().splitlines()
    assert lines[0] == ",".join(PROTECTED_COLUMNS)
    assert lines[1].endswith(",57.123,12.500,1,uav-3") and lines[2].endswith(",,,,")
    back = read_timeseries(path)
    assert back[0]["cpa_m"] == pytest.approx(57.123) and back[0]["against"] == "uav-3"
    assert back[1]["filter_active"] is None and back[1]["against"] == ""
    with pytest.raises(OutputError):
        TimeseriesWriter(tmp_path / "x.csv", columns=("time_s", "sysid"))
    with pytest.raises(OutputError):
        format_row([getattr(row, c) for c in TIMESERIES_COLUMNS], PROTECTED_COLUMNS)


def test_csv_flushes_every_simulated_second(tmp_path: Path) -> None:
    path = tmp_path / "ts.csv"
    writer = TimeseriesWriter(path)
    for i in range(41):  # 2 s at 20 Hz: flushed at t = 0, 1, 2
        writer.write(_row(i * 0.05))
    on_disk = path.read_text().splitlines()
    assert len(on_disk) >= 41  # header + rows up to t = 2.0, without close()
    writer.close()


def test_read_rejects_broken_files(tmp_path: Path) -> None:
    bad_header = tmp_path / "a.csv"
    bad_header.write_text("x,y\n1,2\n")
    with pytest.raises(OutputError, match="header"):
        read_timeseries(bad_header)
    bad_row = tmp_path / "b.csv"
    bad_row.write_text(",".join(TIMESERIES_COLUMNS) + "\n" + ",".join(["zz"] * 23) + "\n")
    with pytest.raises(OutputError, match=":2"):
        read_timeseries(bad_row)
    with pytest.raises(OutputError):
        read_timeseries(tmp_path / "missing.csv")


def test_tlog_is_readable_by_pymavlink(tmp_path: Path) -> None:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    path = tmp_path / "vehicle-1.tlog"
    tlog = TlogWriter(path, LOCKSTEP_EPOCH_UNIX_S)
    for i in range(5):
        frame = mav.attitude_encode(i * 50, 0.1 * i, 0.0, 0.0, 0.0, 0.0, 0.0).pack(mav)
        tlog.write(i * 0.05, bytes(frame))
    tlog.close()
    data = path.read_bytes()
    (stamp,) = struct.unpack(">Q", data[:8])
    assert stamp == round(LOCKSTEP_EPOCH_UNIX_S * 1e6)
    conn = mavutil.mavlink_connection(str(path))
    msgs = []
    for _ in range(10):
        m = conn.recv_match(type="ATTITUDE")
        if m is None:
            break
        msgs.append(m)
    assert [m.time_boot_ms for m in msgs] == [0, 50, 100, 150, 200]
    assert msgs[-1]._timestamp == pytest.approx(LOCKSTEP_EPOCH_UNIX_S + 0.2)


def test_a_row_is_the_text_of_its_cells_whatever_their_values() -> None:
    # format_row formats a whole row with one cached % format; it must give exactly the
    # cells of format_value: minus zero unsigned, NaN/inf/None empty, ints and strings as
    # str() (a string that reads as minus zero kept), numpy floats as floats, other types
    # (numpy ints) as str().
    rng = np.random.default_rng(11)
    specials: list[object] = [
        -0.0,
        0.0,
        -1e-9,
        -0.00049,
        -0.0005,
        0.0005,
        math.nan,
        math.inf,
        -math.inf,
        None,
        1e300,
        -1e300,
        5e-7,
        -5e-7,
        3,
        -2,
        True,
        False,
        "uav-3",
        "",
        "OFFBOARD",
        "-0.000",
        "-0",
        "a,b",
        np.float64(-0.0001),
        np.float64(2.5),
        np.int64(7),
    ]
    for columns in (TIMESERIES_COLUMNS, PROTECTED_COLUMNS):
        for _ in range(3000):
            row: list[object] = []
            for _c in columns:
                r = rng.random()
                if r < 0.3:
                    row.append(specials[int(rng.integers(len(specials)))])
                elif r < 0.6:
                    row.append(float(rng.normal() * 10.0 ** rng.integers(-8, 6)))
                else:
                    row.append(float(rng.uniform(-1.0, 1.0)))
            expected = ",".join(format_value(c, v) for c, v in zip(columns, row, strict=True))
            assert format_row(row, columns) == expected + "\n"
