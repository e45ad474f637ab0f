"""The protected law wired through the ground side: command line, records, bus payload.

No sockets: ``mavform run --avoidance-law`` into RunOptions, the TickRecorder's
look-ahead columns and the leader's avoidance events, the formation payload's
``lookahead`` entries (absent under the paper's law).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from mavform.cli.main import build_parser, main, run_options
from mavform.laws.controller import ControllerOutput, FollowerDiagnostics
from mavform.laws.protected import AvoidanceDiagnostics
from mavform.laws.signals import VehicleState, VelocityCommand
from mavform.outputs.files import (
    PROTECTED_COLUMNS,
    TIMESERIES_COLUMNS,
    TimeseriesWriter,
    read_timeseries,
)
from mavform.running.recording import TickRecorder
from mavform.supervision.schema import (
    SCHEMA_FORMATION,
    FollowerFormation,
    FormationMsg,
    VehicleLookahead,
    decode_payload,
    encode_payload,
)


@pytest.mark.parametrize("law", ["paper", "protected"])
def test_run_takes_the_avoidance_law(law: str) -> None:
    args = build_parser().parse_args(["run", "paper-s1", "--avoidance-law", law])
    assert run_options(args).avoidance_law == law
    args = build_parser().parse_args(["run", "paper-s1"])
    assert run_options(args).avoidance_law is None  # the scenario's (protected by default)


def test_an_unknown_law_is_one_line_and_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["run", "paper-s1", "--avoidance-law", "fast"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--avoidance-law" in err and "Traceback" not in err


@dataclass
class _Mode:
    name: str


@dataclass
class _Session:
    mode: _Mode | None = None
    armed: bool = True
    link_ok: bool = True


def _state(sysid: int, north_m: float) -> VehicleState:
    return VehicleState(sysid, 1.0, north_m, 0.0, 0.0, 0.0, 10.0, 0.1, 0.02)


def _avoid(sysid: int, active: bool, cpa_m: float, against: str | None) -> AvoidanceDiagnostics:
    t_cpa = 12.5 if math.isfinite(cpa_m) else math.nan
    return AvoidanceDiagnostics(sysid, active, against, 140.0, cpa_m, t_cpa, active, True, 0.0, 0.0)


def _output(t_s: float, leader_active: bool) -> ControllerOutput:
    commands = {s: VelocityCommand(s, 10.0, 0.0) for s in (1, 2)}
    diag = FollowerDiagnostics(
        2, 1, "ok", 0.5, -0.25, 10.0, 0.0, 0.0, 0.0, False, None, 141.0, False
    )
    avoidance = {
        1: _avoid(
            1,
            leader_active,
            55.0 if leader_active else math.inf,
            "traffic-a00001" if leader_active else None,
        ),
        2: _avoid(2, False, math.inf, None),
    }
    return ControllerOutput(t_s, commands, {2: diag}, avoidance)


def test_the_recorder_writes_the_look_ahead_and_the_leaders_events(tmp_path: Path) -> None:
    events: list[dict[str, Any]] = []
    writer = TimeseriesWriter(tmp_path / "ts.csv", columns=PROTECTED_COLUMNS)
    sessions: Any = {1: _Session(_Mode("OFFBOARD")), 2: _Session(_Mode("OFFBOARD"))}
    recorder = TickRecorder(writer, sessions, {}, events.append)
    states = {1: _state(1, 0.0), 2: _state(2, -100.0)}
    for k, active in enumerate([False, True, True, False]):
        recorder.record(0.05 * k, _output(0.05 * k, active), states)
        recorder.write_rows()
    writer.close()
    # The leader avoids under the protected law: its transitions are events too.
    assert [(e["event"], e["sysid"]) for e in events] == [
        ("avoidance_start", 1),
        ("avoidance_end", 1),
    ]
    assert events[0]["against"] == "traffic-a00001"
    rows = read_timeseries(tmp_path / "ts.csv")
    lead = [r for r in rows if r["sysid"] == 1]
    assert [r["avoiding"] for r in lead] == [0, 1, 1, 0]
    assert lead[1]["cpa_m"] == pytest.approx(55.0) and lead[1]["t_cpa_s"] == pytest.approx(12.5)
    assert lead[1]["filter_active"] == 1 and lead[1]["against"] == "traffic-a00001"
    assert lead[0]["cpa_m"] is None and lead[0]["against"] == ""


def test_the_paper_laws_records_keep_the_contract_columns(tmp_path: Path) -> None:
    writer = TimeseriesWriter(tmp_path / "ts.csv")
    sessions: Any = {1: _Session(), 2: _Session()}
    recorder = TickRecorder(writer, sessions, {}, lambda e: None)
    out = _output(0.0, False)
    paper = ControllerOutput(out.time_s, out.commands, out.diagnostics)  # no avoidance
    recorder.record(0.0, paper, {1: _state(1, 0.0), 2: _state(2, -100.0)})
    recorder.write_rows()
    writer.close()
    header = (tmp_path / "ts.csv").read_text().splitlines()[0]
    assert header == ",".join(TIMESERIES_COLUMNS)


def test_the_formation_payload_carries_the_look_ahead_only_under_the_protected_law() -> None:
    f = FollowerFormation(2, 1, -100.0, -100.0, 0.5, -0.2, 10.0, 0.0, 0.0, 0.0)
    paper = FormationMsg(3.0, 1, (f,)).to_dict()
    assert "lookahead" not in paper  # the paper law's payload, unchanged
    look = (
        VehicleLookahead(1, True, "traffic-a00001", 58.5, 21.0, True),
        VehicleLookahead(2, False, None, None, None, False),
    )
    obj = decode_payload(encode_payload(FormationMsg(3.0, 1, (f,), False, look).to_dict()))
    assert obj["schema"] == SCHEMA_FORMATION
    assert obj["lookahead"][0] == {
        "sysid": 1,
        "avoiding": True,
        "against": "traffic-a00001",
        "cpa_m": 58.5,
        "t_cpa_s": 21.0,
        "filter_active": True,
    }
    assert obj["lookahead"][1]["cpa_m"] is None
