"""The sysid lists of ``--tlogs`` and which vehicles get a tlog (:mod:`mavform.running.options`)."""

from __future__ import annotations

import pytest

from mavform.running.options import SysidListError, parse_sysids, wants_tlog


def test_sysids_and_ranges_name_every_vehicle_once() -> None:
    assert parse_sysids("1,3-5") == {1, 3, 4, 5}
    assert parse_sysids(" 7 , 2-2,1-3") == {1, 2, 3, 7}
    assert parse_sysids("1-255") == set(range(1, 256))


@pytest.mark.parametrize("text", ["", "a", "1-", "-3", "5-3", "0", "256", "1-256", "2.5"])
def test_a_list_that_is_not_sysids_is_refused_naming_the_item(text: str) -> None:
    with pytest.raises(SysidListError, match="sysid"):
        parse_sysids(text)


def test_a_tlog_for_every_vehicle_none_or_the_listed_ones() -> None:
    assert wants_tlog(True, 9) and not wants_tlog(False, 1)
    chosen = parse_sysids("2,4")
    assert [s for s in range(1, 6) if wants_tlog(chosen, s)] == [2, 4]
