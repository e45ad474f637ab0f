"""Spinning before blocking changes when a lockstep run's waits end, never what it logs.

paper-s1 (20 s, real processes: the manager and one host of 3 with the
obstacle) flown with ``--lockstep-spin on`` and ``off``: the same
timeseries.csv and events.jsonl byte for byte, the same tlog records, and
metrics.json says how the waits went. The hosts are told to spin on their
command line (``--spin-us``), the manager's barrier spins itself.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from mavform.running.options import RunOptions
from mavform.running.runner import run_scenario
from mavform.scenario.loader import load_scenario
from mavform.testing.tlog import tlog_records
from mavlayer.spin import SPIN_BUDGET_S


def test_spinning_or_blocking_logs_the_same_run(tmp_path: Path) -> None:
    s = load_scenario("paper-s1")
    s = dataclasses.replace(s, info=dataclasses.replace(s.info, duration_s=20.0))
    runs = {}
    for mode in ("on", "off"):
        # The real sim-vehicle, through a wrapper that notes the command line it was given.
        wrapper = tmp_path / f"sim_vehicle_{mode}.py"
        wrapper.write_text(
            "import pathlib, sys\n"
            f"pathlib.Path({str(tmp_path / f'argv_{mode}.txt')!r}).write_text(' '.join(sys.argv))\n"
            "from sim_vehicle.cli import main\n"
            "sys.exit(main(sys.argv[1:]))\n",
            encoding="utf-8",
        )
        options = RunOptions(
            make_plots=False,
            tlogs=frozenset({2}),
            lockstep_spin=mode,
            vehicle_command=(sys.executable, str(wrapper)),
        )
        runs[mode] = run_scenario(s, tmp_path / mode, options)
    for name in ("timeseries.csv", "events.jsonl"):
        on, off = ((tmp_path / d / name).read_bytes() for d in ("on", "off"))
        assert on == off, name
    assert tlog_records(tmp_path / "on" / "vehicle-2.tlog") == tlog_records(
        tmp_path / "off" / "vehicle-2.tlog"
    )
    ticks = runs["on"]["ticks"]["count"]
    spun = runs["on"]["ticks"]["spin"]
    assert spun["spin"] is True and spun["mode"] == "on", spun
    assert spun["budget_us"] == SPIN_BUDGET_S * 1e6
    # One wait a tick (one host, answered in one datagram); a spin only while a core was free.
    assert ticks <= spun["waits"] <= ticks + 2, (spun, ticks)
    assert 0 <= spun["caught"] <= spun["spun"] <= spun["waits"], spun
    assert spun["busy_looks"] <= spun["looks"] <= ticks // 16 + 1, spun
    blocked = runs["off"]["ticks"]["spin"]
    assert blocked == {
        "spin": False,
        "mode": "off",
        "processes": 2,
        "cores": blocked["cores"],
        "budget_us": 0.0,
    }, blocked
    # The host was told on its command line, and only in the run that spins.
    argv = {mode: (tmp_path / f"argv_{mode}.txt").read_text() for mode in ("on", "off")}
    assert "--spin-us=2000" in argv["on"] and "--spin-us" not in argv["off"], argv
