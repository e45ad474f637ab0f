"""Golden lockstep outputs: the bytes every bundled scenario gives, and whether they still do.

A lockstep run is deterministic: the same scenario and seed give the same
``timeseries.csv``, tlogs and ``events.jsonl`` byte for byte. This tool runs
every bundled scenario end to end (real ``sim-vehicle`` and traffic-source
processes, MAVLink over loopback UDP, ``mavform run --lockstep --no-bus --no-plots``)
and hashes those files. ``tests/data/golden-lockstep.json`` holds the hashes
recorded before the restructuring of issue 8 and after every deliberate change
of behaviour since, with the platform they were recorded on:
``tests/integration/test_golden.py`` fails when a change alters them.

Floating-point results depend on the CPU's SIMD paths (numpy's ``tan`` on
AVX-512 differs from libm's in the last bit), so hashes are only comparable
on the platform that recorded them; on another the test checks that two runs
agree instead, and says so.

Entries named ``NAME@paper`` are scenario NAME flown with ``--avoidance-law
paper`` (the paper's eq 9-13 alone): they hold the bytes the scenarios gave
before the protected law became the default, so the paper's law is shown to
fly the old code path bit for bit. Compared without such an entry (before it
was first recorded), ``--avoidance-law paper`` is checked against NAME's.

Usage:
    python tools/golden.py            # run, compare with the recorded hashes, print a table
    python tools/golden.py --record   # run and record (a deliberate change: say why)
    python tools/golden.py --avoidance-law paper [--record]   # the NAME@paper entries
"""

from __future__ import annotations

import argparse
import hashlib
import json
import platform
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jsbsim
import numpy as np
import pymavlink
import scipy

from mavform.scenario.loader import list_bundled

ROOT = Path(__file__).resolve().parents[1]
GOLDEN_PATH = ROOT / "tests" / "data" / "golden-lockstep.json"
HASHED_GLOBS = ("timeseries.csv", "events.jsonl", "vehicle-*.tlog")


def fingerprint() -> dict[str, str]:
    """What the bytes of a run depend on besides the code: library versions and the CPU's SIMD."""
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as features
    except ImportError:  # pragma: no cover - numpy internals moved
        features = {}
    # The float64 kernels numpy dispatches to: AVX-512 (SKX) or AVX2 or baseline.
    simd = [name for name in ("AVX512_SKX", "AVX2") if features.get(name)]
    return {
        "machine": platform.machine(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "pymavlink": getattr(pymavlink, "__version__", "unknown"),
        "jsbsim": jsbsim.__version__,  # the JSBSim scenarios' bytes
        "simd": ",".join(simd) or "baseline",
    }


def hash_run(run_dir: Path) -> dict[str, str]:
    """SHA-256 of every hashed file of a run directory, by file name."""
    out: dict[str, str] = {}
    for pattern in HASHED_GLOBS:
        for path in sorted(run_dir.glob(pattern)):
            out[path.name] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def run_bundled(name: str, out_dir: Path, extra: Sequence[str] = ()) -> dict[str, str]:
    """Run bundled scenario ``name`` in lockstep end to end into ``out_dir``; its hashes."""
    # The figures are not hashed: not drawn (about 0.3 s of every run).
    argv = [sys.executable, "-m", "mavform.cli", "run", name, "--lockstep", "--no-bus"]
    argv += ["--no-plots", "--out", str(out_dir), *extra]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=300, check=False)
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:]
        raise RuntimeError(f"mavform run {name} exited {proc.returncode}: {' '.join(tail)}")
    return hash_run(out_dir)


def load_golden(path: Path = GOLDEN_PATH) -> dict[str, Any]:
    """The recorded ``{"fingerprint": ..., "scenarios": {name: {file: sha256}}}``."""
    data: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    return data


def main(argv: Sequence[str] | None = None) -> int:
    """Run every bundled scenario; compare with (or ``--record``) the golden hashes."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--record", action="store_true", help=f"write {GOLDEN_PATH.name}")
    parser.add_argument("--scenario", action="append", help="only these bundled scenarios")
    parser.add_argument(
        "--avoidance-law",
        choices=("paper", "protected"),
        default=None,
        help="fly this avoidance law (entries NAME@LAW; default: the scenario's)",
    )
    args = parser.parse_args(argv)
    golden = load_golden() if GOLDEN_PATH.exists() else {"scenarios": {}}
    law = args.avoidance_law
    if args.scenario:
        names = args.scenario
    elif law is None:
        names = list_bundled()
    else:  # the scenarios recorded before the law switch existed, or already NAME@LAW
        names = [n for n in list_bundled() if n in golden["scenarios"]]
    extra = () if law is None else ("--avoidance-law", law)
    got: dict[str, dict[str, str]] = {}
    differ = 0
    with tempfile.TemporaryDirectory(prefix="golden-") as tmp:
        for name in names:
            key = name if law is None else f"{name}@{law}"
            got[key] = run_bundled(name, Path(tmp) / key, extra)
            want = golden["scenarios"].get(key) or golden["scenarios"].get(name, {})
            for file, sha in got[key].items():
                same = want.get(file) == sha
                differ += not same
                print(f"{key:24s} {file:18s} {sha[:16]}  {'same' if same else 'DIFFERS'}")
    if args.record:
        recorded = {"fingerprint": fingerprint(), "scenarios": {**golden["scenarios"], **got}}
        GOLDEN_PATH.parent.mkdir(parents=True, exist_ok=True)
        text = json.dumps(recorded, indent=2, sort_keys=True) + "\n"
        GOLDEN_PATH.write_text(text, encoding="utf-8")
        print(f"recorded {GOLDEN_PATH.relative_to(ROOT)}")
        return 0
    same_platform = golden.get("fingerprint") == fingerprint()
    print(f"{differ} file(s) differ; recorded on this platform: {same_platform}")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
