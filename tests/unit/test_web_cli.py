"""``mavform web``'s bad input: one line on stderr and exit code 2, nothing opened.

Every case fails before a socket or a zenoh session is opened.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from mavform.cli import main as cli_main


def _key(tmp_path: Path, mode: int) -> Path:
    path = tmp_path / "cmd.key"
    path.write_text("ab" * 32 + "\n")
    os.chmod(path, mode)
    return path


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--listen", "0.0.0.0:8765"], "not a loopback address; add --allow-remote"),
        (["--listen", "192.168.1.5:80"], "not a loopback address"),
        (["--listen", "127.0.0.1"], "expected HOST:PORT"),
        (["--listen", "localhost:http"], "expected HOST:PORT"),
        (["--replay", "{tmp}/no-such-run"], "no such run directory"),
        (["--replay", "{tmp}"], "no timeseries.csv"),
        (["--scenario", "paper-s1"], "--scenario is for --replay"),
        (["--replay", "{tmp}", "--key-file", "{tmp}/cmd.key"], "no use with --replay"),
        (["--key-file", "{tmp}/cmd.key"], "owner only"),
        (["--key-file", "{tmp}/missing.key"], "cannot read key file"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    tmp_path: Path, argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    _key(tmp_path, 0o644)  # world-readable: refused
    args = [a.format(tmp=tmp_path) for a in argv]
    assert cli_main.main(["web", *args]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.count("\n") == 1 and err.startswith("mavform web: error: "), err
    assert message in err


def test_a_broken_timeseries_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "timeseries.csv").write_text("time_s,sysid\n0.05,1\n")
    assert cli_main.main(["web", "--replay", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unexpected header" in err
