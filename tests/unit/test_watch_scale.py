"""Unit tests of ``mavform watch`` at scale: groups summarised, worst vehicles first, pages."""

from __future__ import annotations

from rich.console import Console

from mavform.supervision.watch import FleetView, render


def _view(n_followers: int) -> FleetView:
    view = FleetView()
    followers = []
    for sysid in range(1, n_followers + 2):
        ok = sysid != 77  # one lost link
        view.states[("f", sysid)] = {"sysid": sysid, "role": "x", "link": {"ok": ok}, "t_s": 1.0}
        if sysid > 1:
            leader = 1 if sysid <= 11 else 2 + (sysid - 12) % 10
            e = 9.5 if sysid == 200 else 0.01 * sysid % 1.0
            followers.append({"sysid": sysid, "leader": leader, "e_f_m": e, "e_l_m": 0.0})
    view.formations["f"] = {"followers": followers}
    return view


def _text(view: FleetView, **kwargs: object) -> str:
    console = Console(record=True, width=220)
    console.print(render(view, **kwargs))  # type: ignore[arg-type]
    return console.export_text()


def test_a_big_fleet_is_summarised_by_group_with_the_worst_first() -> None:
    text = _text(_view(249), max_rows=20)
    assert "groups (followers of one leader)" in text
    assert "page 1 of 13" in text
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if "vehicles (worst first" in line)
    first_rows = "\n".join(lines[start : start + 8])
    assert " 77 " in first_rows  # the lost link heads the list, then the largest error
    assert " 200 " in first_rows
    assert text.count("LOST") == 1


def test_pages_wrap_and_a_small_fleet_is_shown_whole() -> None:
    assert "page 1 of 13" in _text(_view(249), max_rows=20, page=13)
    small = _text(_view(5), max_rows=20)
    assert "groups" not in small and "page" not in small
