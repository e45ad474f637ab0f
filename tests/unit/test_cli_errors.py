"""Library errors become one line and exit code 2 at the command line (no sockets opened).

The bridge's library (:mod:`mavform.supervision.bridge`) raises; ``mavform
bridge`` prints ``mavform bridge: error: ...`` once and returns 2. The same
for ``mavform run`` with a bad flag value.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from mavform.cli import main as cli_main
from mavform.cli import supervision as supervision_cli
from mavform.supervision.bridge import BridgeError, open_bridge
from sim_vehicle import cli as vehicle_cli


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["bridge", "--fleet", "f"], "either --vehicle"),
        (["bridge", "--fleet", "f", "--vehicle", "x=1.2.3.4:5"], "bad sysid"),
        (
            ["bridge", "--fleet", "f", "--udp", "127.0.0.1:1", "--vehicle", "1=127.0.0.1:2"],
            "either",
        ),
    ],
)
def test_bridge_usage_errors_are_one_line_and_exit_2(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert supervision_cli.main(argv) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.count("\n") == 1 and err.startswith("mavform bridge: error: ")
    assert message in err


def test_bridge_missing_key_file_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["bridge", "--fleet", "f", "--udp", "127.0.0.1:0"]
    argv += ["--signing-key-file", str(tmp_path / "absent.key")]
    assert supervision_cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "absent.key" in err


def test_open_bridge_raises_instead_of_printing(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(BridgeError, match="either"):
        open_bridge(None, "f")  # type: ignore[arg-type]  # refused before the session is used
    assert capsys.readouterr() == ("", "")


def test_run_flag_errors_are_one_line_and_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main.main(["run", "paper-s1", "--duration-s", "-1", "--no-bus"]) == 2
    err = capsys.readouterr().err
    assert err == "mavform: error: --duration-s must be positive\n"
    assert cli_main.main(["run", "paper-s1", "--pipeline", "--realtime", "--no-bus"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mavform: error: --pipeline is for lockstep runs"), err
    assert err.count("\n") == 1, err


@pytest.mark.parametrize(
    ("tlogs", "message"),
    [
        ("2,9", "--tlogs: no vehicle [9] in paper-s1"),
        ("two", "--tlogs: not a sysid or a range of sysids: 'two'"),
        ("3-1", "--tlogs: sysids are 1-255, a range low to high: '3-1'"),
        ("0", "--tlogs: sysids are 1-255"),
        ("1,,2", "--tlogs: not a sysid or a range of sysids: ''"),
    ],
)
def test_run_refuses_tlogs_of_vehicles_it_does_not_have_in_one_line(
    tlogs: str, message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli_main.main(["run", "paper-s1", "--tlogs", tlogs, "--no-bus"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"mavform: error: {message}"), err
    assert err.count("\n") == 1, err


def test_tlogs_and_no_tlogs_are_one_choice(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        cli_main.main(["run", "paper-s1", "--tlogs", "2", "--no-tlogs", "--no-bus"])
    assert exc.value.code == 2
    assert "not allowed with argument" in capsys.readouterr().err


def test_run_refuses_a_user_law_that_cannot_be_imported_before_starting_anything(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from mavform.scenario.loader import read_scenario_text

    scenario = tmp_path / "mine.toml"
    law = '\n[law]\nclass = "no_such_module_here:Law"\n'
    scenario.write_text(read_scenario_text("paper-s1")[0] + law)
    out_dir = tmp_path / "out"
    assert cli_main.main(["run", str(scenario), "--no-bus", "--out", str(out_dir)]) == 2
    _out, err = capsys.readouterr()
    assert err == (
        "mavform: error: law.class: cannot import 'no_such_module_here': "
        "ModuleNotFoundError: No module named 'no_such_module_here'\n"
    )
    assert not out_dir.exists()


def test_campaign_flag_errors_are_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    camp = tmp_path / "c.toml"
    camp.write_text('[campaign]\nname = "x"\nscenario = "paper-s1"\nmode = "batch"\n')
    assert cli_main.main(["campaign", str(camp)]) == 2
    assert capsys.readouterr().err == (
        "mavform: error: campaign.mode: must be inprocess or e2e, got 'batch'\n"
    )
    argv = ["campaign", str(camp), "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"]
    assert cli_main.main(argv) == 2
    assert "--workers sizes the embedded cluster" in capsys.readouterr().err
    assert cli_main.main(["campaign", str(tmp_path / "missing.toml")]) == 2
    assert capsys.readouterr().err.startswith(
        f"mavform: error: {tmp_path / 'missing.toml'}: cannot read"
    )


@pytest.mark.parametrize("rate", ["1", "nan", "inf", "x"])
def test_watch_refresh_rate_is_checked_before_any_session(
    rate: str, capsys: pytest.CaptureFixture[str]
) -> None:
    # was a ValueError traceback from run_watch for --refresh-hz 1
    with pytest.raises(SystemExit) as exit_info:
        cli_main.main(["watch", "--refresh-hz", rate])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--refresh-hz" in err


def test_lockstep_spin_errors_are_one_line_and_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main.main(["run", "paper-s1", "--lockstep-spin", "on", "--realtime"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mavform: error: --lockstep-spin is for lockstep runs"), err
    assert err.count("\n") == 1, err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--lockstep", "--spin-us", "-1"], "--spin-us must be a number of microseconds >= 0"),
        (["--lockstep", "--spin-us", "nan"], "--spin-us must be a number of microseconds >= 0"),
        (["--spin-us", "100"], "--spin-us is for --lockstep"),
    ],
)
def test_sim_vehicle_spin_errors_are_one_line_and_exit_2(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert vehicle_cli.main(["--sysid", "1", *argv]) == 2
    err = capsys.readouterr().err
    assert err == f"sim-vehicle: error: {message}" + (
        " (real time waits on its own clock)\n" if "is for" in message else "\n"
    )
