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
