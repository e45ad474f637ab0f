"""tools/bench_process.py: a configuration it cannot byte-compile is one clear line."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _bench(cwd: Path, *args: str) -> subprocess.CompletedProcess[str]:
    """``bench_process.py ARGS`` run from ``cwd``."""
    return subprocess.run(
        [sys.executable, str(ROOT / "tools" / "bench_process.py"), *args],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=cwd,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )


def _compile_all(program: Path, cwd: Path) -> subprocess.CompletedProcess[str]:
    """``bench_process.py --compile all`` with one configuration, ``program``."""
    return _bench(cwd, "--pairs", "1", "--compile", "all", "--config", f"a={program}")


def _script(path: Path, body: str) -> Path:
    path.write_text(f"#!/bin/sh\n{body}\n")
    path.chmod(0o755)
    return path


def test_compile_of_a_wrapper_without_its_python_is_refused_in_one_line(tmp_path: Path) -> None:
    wrapper = _script(tmp_path / "mavform-wrapper", f'exec {sys.executable} -m mavform "$@"')
    proc = _compile_all(wrapper, tmp_path)
    assert proc.returncode != 0
    assert proc.stderr.strip().splitlines() == [
        f"bench_process: --compile: no python beside {wrapper} (name a virtual environment's "
        "mavform, with --baseline DIR for another tree)"
    ]


def test_compile_with_a_python_that_lacks_the_packages_is_refused_in_one_line(
    tmp_path: Path,
) -> None:
    env_bin = tmp_path / "bin"
    env_bin.mkdir()
    # Stands for an interpreter without mavform: its imports fail.
    python = _script(env_bin / "python", "echo 'ModuleNotFoundError: mavform' >&2\nexit 1")
    program = _script(env_bin / "mavform", "exit 2")
    proc = _compile_all(program, tmp_path)
    assert proc.returncode != 0
    assert proc.stderr.strip().splitlines() == [
        f"bench_process: --compile: {python} cannot import mavform, mavlayer, "
        "sim_vehicle (activate the virtual environment that has them, or name its mavform)"
    ]


def test_a_program_that_does_not_exist_is_refused_in_one_line(tmp_path: Path) -> None:
    # The runs start in a scratch directory; a relative path is resolved from the caller's.
    proc = _bench(tmp_path, "--config", "a=nope/mavform")
    assert proc.returncode != 0
    assert proc.stderr.strip().splitlines() == [
        "bench_process: --config a: no program 'nope/mavform'"
    ]


def test_busy_programs_run_beside_and_are_stopped_on_leaving() -> None:
    from tools.bench_process import _busy_programs

    with _busy_programs(2) as procs:
        assert len(procs) == 2
        assert all(p.poll() is None for p in procs)  # running while the block runs
    assert all(p.returncode is not None for p in procs)  # killed and waited for


def test_busy_takes_a_sane_count_in_one_line(tmp_path: Path) -> None:
    proc = _bench(tmp_path, "--busy", "99")
    assert proc.returncode != 0
    assert proc.stderr.strip().splitlines() == ["bench_process: --busy takes 0 to 16 programs"]
