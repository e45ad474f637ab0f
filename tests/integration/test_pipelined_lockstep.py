"""Pipelined lockstep (``mavform run --pipeline``): the law runs while the vehicles step.

- The setpoints computed from the state at ``t_j`` are flown from ``t_(j+1)``
  (one tick of uplink delay). Over host channels the next step request goes
  out before the last "done" (two in flight); over the vehicles' own sockets
  it goes out after it (one in flight). Both schedules carry the same
  requests with the same setpoints: the same timeseries.csv and events.jsonl
  byte for byte, and tlogs with the same radio records at the same times
  (only the order of a tick's sent and received records differs; over the
  channel without the lockstep pair), in time order.
- Reruns are byte-identical; a scheduled fault still takes effect, and is
  logged, at its time; the delay changes the flight, by little.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
from pathlib import Path

from mavform.running.options import RunOptions
from mavform.running.runner import run_scenario
from mavform.scenario.loader import Scenario, load_scenario
from mavform.testing.tlog import radio_records, tlog_records

DURATION_S = 70.0
"""paper-s2 to 10 s after its stuck aileron (t = 60 s)."""


def _scenario() -> Scenario:
    s = load_scenario("paper-s2")
    return dataclasses.replace(s, info=dataclasses.replace(s.info, duration_s=DURATION_S))


def _run(out: Path, **options: object) -> dict:
    opts = RunOptions(make_plots=False, vehicles_per_process=0, **options)  # type: ignore[arg-type]
    run_scenario(_scenario(), out, opts)
    metrics: dict = json.loads((out / "metrics.json").read_text())
    return metrics


def _events(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]


def test_pipelined_schedules_log_the_same_flight_and_reruns_are_identical(
    tmp_path: Path,
) -> None:
    two = _run(tmp_path / "two", pipeline=True)
    _run(tmp_path / "again", pipeline=True)
    one = _run(tmp_path / "one", pipeline=True, host_channel=False)
    plain = _run(tmp_path / "plain")
    assert (two["ticks"]["pipeline"], two["ticks"]["requests_in_flight"]) == (True, 2)
    assert (one["ticks"]["pipeline"], one["ticks"]["requests_in_flight"]) == (True, 1)
    assert (plain["ticks"]["pipeline"], plain["ticks"]["requests_in_flight"]) == (False, 1)
    for m in (two, one, plain):  # where each loop's ticks went: every part, nothing twice
        phases = m["ticks"]["phases_ms"]
        assert set(phases) == {"request", "records", "blocked", "reading", "tick"}
        assert all(v >= 0.0 for v in phases.values()) and phases["tick"] > 0.0
        assert abs(sum(phases.values()) - m["ticks"]["mean_ms"]) <= 0.005, m["ticks"]
    for name in ("timeseries.csv", "events.jsonl"):
        assert (tmp_path / "two" / name).read_bytes() == (tmp_path / "one" / name).read_bytes()
    for sysid in (1, 2, 3):
        name = f"vehicle-{sysid}.tlog"
        a, b = tlog_records(tmp_path / "two" / name), tlog_records(tmp_path / "one" / name)
        assert (tmp_path / "again" / name).read_bytes() == (tmp_path / "two" / name).read_bytes()
        # The same radio records (over the channel without the lockstep pair: docs/lockstep.md).
        radio = radio_records(tmp_path / "two" / name)
        assert len(radio) > 1000
        assert sorted(radio) == sorted(radio_records(tmp_path / "one" / name)), name
        assert all(x[0] <= y[0] for x, y in itertools.pairwise(a)), name
        assert all(x[0] <= y[0] for x, y in itertools.pairwise(b)), name
    # The stuck aileron takes effect, and is logged, at 60 s either way.
    faults = [
        [e["time_s"] for e in _events(tmp_path / d) if e["event"] == "fault_injected"]
        for d in ("two", "plain")
    ]
    assert faults == [[60.0], [60.0]], faults
    # One tick of delay changes the flight, by little (measured at 70 s: the same
    # closest pair, 141.4 m; follower 3's largest |e_l| 1.128 against 1.123 m, its final
    # e_l 1.079 against 1.096 m).
    ts_two = (tmp_path / "two" / "timeseries.csv").read_bytes()
    assert ts_two != (tmp_path / "plain" / "timeseries.csv").read_bytes()
    sep_two, sep_plain = two["min_separation_m"]["uav_uav"], plain["min_separation_m"]["uav_uav"]
    assert abs(sep_two - sep_plain) < 0.5, (sep_two, sep_plain)
    for sid, f in plain["followers"].items():
        g = two["followers"][sid]
        assert abs(g["max_abs_e_l_m"] - f["max_abs_e_l_m"]) < 0.05, (sid, g, f)
        assert abs(g["final_e_l_m"] - f["final_e_l_m"]) < 0.1, (sid, g, f)
        assert abs(g["final_e_f_m"] - f["final_e_f_m"]) < 0.1, (sid, g, f)
