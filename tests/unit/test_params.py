"""ParamTable: names, ranges, NaN handling, cross checks (pure)."""

from __future__ import annotations

import math

import pytest

from sim_vehicle.endpoint.params import DEFAULT_SPECS, ParamError, ParamTable, decode_param_id


def test_names_fit_mavlink_and_defaults_are_valid() -> None:
    table = ParamTable()
    assert len(table) == len(DEFAULT_SPECS) == len(set(table.names))
    assert all(len(n) <= 16 for n in table.names)
    assert [table.name_at(table.index(n)) for n in table.names] == table.names
    assert table.get("COM_OF_LOSS_T") == 1.0
    assert math.isnan(table.get("FTC_STUCK_DEG"))


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("FW_R_LIM", math.nan),
        ("FW_R_LIM", math.inf),
        ("FW_R_LIM", 1e9),
        ("COM_OF_LOSS_T", 0.0),
        ("FTC_MRAC_EN", 0.5),
        ("FW_AIRSPD_MIN", 15.0),  # above trim 10
        ("NO_SUCH_PARAM", 1.0),
    ],
)
def test_bad_sets_raise_and_leave_the_table_unchanged(name: str, value: float) -> None:
    table = ParamTable()
    before = table.as_dict()
    with pytest.raises(ParamError):
        table.set(name, value)
    after = table.as_dict()
    assert after.keys() == before.keys()
    for k, value in before.items():  # a NaN (FTC_STUCK_DEG's default) must stay NaN
        assert math.isnan(after[k]) if math.isnan(value) else after[k] == value, k


def test_good_sets_and_meaningful_nan() -> None:
    table = ParamTable()
    assert table.set("FW_R_LIM", 45.0) == 45.0
    assert table.set("FTC_STUCK_DEG", 20.0) == 20.0
    assert math.isnan(table.set("FTC_STUCK_DEG", math.nan))


def test_overrides_are_order_independent_and_checked() -> None:
    table = ParamTable(
        overrides={"FW_AIRSPD_TRIM": 30.0, "FW_AIRSPD_MAX": 60.0, "FW_AIRSPD_MIN": 15.0}
    )
    assert table.get("FW_AIRSPD_TRIM") == 30.0
    with pytest.raises(ParamError):
        ParamTable(overrides={"FW_AIRSPD_TRIM": 30.0})  # above the default max
    with pytest.raises(ParamError):
        ParamTable(overrides={"FW_R_LIM": True})  # type: ignore[dict-item]


def test_decode_param_id() -> None:
    assert decode_param_id(b"FW_R_LIM\x00\x00\x00") == "FW_R_LIM"
    assert decode_param_id("X" * 20) == "X" * 16
    assert decode_param_id(b"\xff\xfe") != ""
