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
on the platform that recorded them. The file holds one set of hashes per
platform (its fingerprint: library versions and SIMD); on a platform it holds
none for, the test checks that two runs agree instead, and says so.

Entries named ``NAME@paper`` are scenario NAME flown with ``--avoidance-law
paper`` (the paper's eq 9-13 alone): they hold the bytes the scenarios gave
before the protected law became the default, so the paper's law is shown to
fly the old code path bit for bit. Compared without such an entry (before it
was first recorded), ``--avoidance-law paper`` is checked against NAME's.

Usage:
    python tools/golden.py            # run, compare with the recorded hashes, print a table
    python tools/golden.py --record   # run and record (a deliberate change: say why); the
                                      # other platforms' hashes of those entries are dropped
    python tools/golden.py --record-platform   # the same code on another platform: add its
                                      # hashes, keep the others'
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


Hashes = dict[str, dict[str, str]]
"""Entry name (``NAME`` or ``NAME@LAW``) -> file name -> SHA-256."""


def load_golden(path: Path = GOLDEN_PATH) -> list[dict[str, Any]]:
    """The recorded platforms: ``[{"fingerprint": {...}, "scenarios": Hashes}, ...]``."""
    data: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    platforms: list[dict[str, Any]] = data["platforms"]
    return platforms


def hashes_for(platforms: Sequence[dict[str, Any]], fp: dict[str, str]) -> Hashes:
    """The hashes recorded on the platform ``fp`` (empty when none were)."""
    for entry in platforms:
        if entry["fingerprint"] == fp:
            hashes: Hashes = entry["scenarios"]
            return hashes
    return {}


def recorded(
    platforms: Sequence[dict[str, Any]], fp: dict[str, str], got: Hashes, *, same_code: bool
) -> list[dict[str, Any]]:
    """``platforms`` with ``got`` recorded for ``fp``.

    A deliberate change of behaviour (``same_code`` False) makes the other
    platforms' hashes of those entries unknown: they are dropped, and their
    platforms check rerun identity for them until someone records there.
    """
    out: list[dict[str, Any]] = []
    for entry in platforms:
        if entry["fingerprint"] == fp:
            continue
        scenarios = dict(entry["scenarios"])
        if not same_code:
            scenarios = {k: v for k, v in scenarios.items() if k not in got}
        out.append({"fingerprint": entry["fingerprint"], "scenarios": scenarios})
    mine = {**hashes_for(platforms, fp), **got}
    out.append({"fingerprint": fp, "scenarios": mine})
    return sorted(out, key=lambda e: json.dumps(e["fingerprint"], sort_keys=True))


def main(argv: Sequence[str] | None = None) -> int:
    """Run every bundled scenario; compare with (or ``--record``) the golden hashes."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--record", action="store_true", help=f"write {GOLDEN_PATH.name}")
    parser.add_argument(
        "--record-platform",
        action="store_true",
        help="record this platform's hashes of unchanged code (keep the other platforms')",
    )
    parser.add_argument("--scenario", action="append", help="only these bundled scenarios")
    parser.add_argument(
        "--avoidance-law",
        choices=("paper", "protected"),
        default=None,
        help="fly this avoidance law (entries NAME@LAW; default: the scenario's)",
    )
    args = parser.parse_args(argv)
    platforms = load_golden() if GOLDEN_PATH.exists() else []
    fp = fingerprint()
    mine = hashes_for(platforms, fp)
    known = {k for entry in platforms for k in entry["scenarios"]}
    law = args.avoidance_law
    if args.scenario:
        names = args.scenario
    elif law is None:
        names = list_bundled()
    else:  # the scenarios recorded before the law switch existed, or already NAME@LAW
        names = [n for n in list_bundled() if n in known]
    extra = () if law is None else ("--avoidance-law", law)
    got: Hashes = {}
    differ = 0
    with tempfile.TemporaryDirectory(prefix="golden-") as tmp:
        for name in names:
            key = name if law is None else f"{name}@{law}"
            got[key] = run_bundled(name, Path(tmp) / key, extra)
            want = mine.get(key) or mine.get(name, {})
            for file, sha in got[key].items():
                same = want.get(file) == sha
                differ += not same
                print(f"{key:24s} {file:18s} {sha[:16]}  {'same' if same else 'DIFFERS'}")
    if args.record or args.record_platform:
        entries = recorded(platforms, fp, got, same_code=args.record_platform)
        GOLDEN_PATH.parent.mkdir(parents=True, exist_ok=True)
        text = json.dumps({"platforms": entries}, indent=2, sort_keys=True) + "\n"
        GOLDEN_PATH.write_text(text, encoding="utf-8")
        print(f"recorded {GOLDEN_PATH.relative_to(ROOT)} for {fp}")
        return 0
    print(f"{differ} file(s) differ; hashes recorded on this platform: {bool(mine)}")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
