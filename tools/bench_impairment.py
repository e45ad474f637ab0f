"""Benchmark of the link impairment's cost per datagram: keyed draws against a git revision.

mavform.link.impairment draws a datagram's four uniforms from a keyed BLAKE2b
of its identity in simulation time (docs/reliability.md, "Reproducible
impaired runs"); before, from one sequential ``numpy.random.default_rng``
stream per link. This measures what that costs, per datagram, in two
workloads, for the module of this checkout and for the one of
``--baseline-ref`` (default ``main``; read with ``git show``):

- ``link``: ``LinkImpairment.submit`` + ``release`` of 4-byte datagrams every
  10 ms, all five impairments on (loss 0.2, delay 100 ms, jitter 20 ms,
  duplicate 0.02, reorder 0.05);
- ``filter``: ``ImpairmentFilter`` on real MAVLink 2 frames in a lockstep
  manager's pattern (a setpoint per 50 ms tick, a heartbeat a second, a
  command every 7th tick, a ``poll`` per tick), the same settings.

Each (revision, workload) is a whole child process, in interleaved rounds
(A B A B ...); a child's figure is process CPU time (``time.process_time``,
which another process's load does not add) over ``--datagrams`` datagrams.
The medians of the rounds, with min..max and the load before and after,
go to tools/results/bench_impairment.json and a table.

Usage: ``python tools/bench_impairment.py [--rounds 5] [--datagrams 100000]
[--baseline-ref main]``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "tools" / "results" / "bench_impairment.json"
WORKLOADS = ("link", "filter")
SETTINGS = {"loss": 0.2, "delay_ms": 100.0, "jitter_ms": 20.0, "duplicate": 0.02, "reorder": 0.05}


def _load(path: Path | None) -> ModuleType:
    """The impairment module of this checkout (None) or of a file written from a revision."""
    if path is None:
        import mavform.link.impairment as module

        return module
    spec = importlib.util.spec_from_file_location("baseline_impairment", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def _link_workload(imp: ModuleType, n: int) -> float:
    link = imp.LinkImpairment(imp.ImpairmentConfig(**SETTINGS), seed=0, stream_id=5)
    tags = [i.to_bytes(4, "big") for i in range(n)]
    start = time.process_time()
    for i, tag in enumerate(tags):
        t = i * 0.01
        link.submit(t, tag)
        link.release(t)
    link.release(n * 0.01 + 10.0)
    return time.process_time() - start


def _filter_workload(imp: ModuleType, n: int) -> float:
    from pymavlink.dialects.v20 import common as mavlink2

    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    frames: list[tuple[int, bytes]] = []
    k = 0
    while len(frames) < n:
        sp = mav.set_position_target_local_ned_encode(
            50 * k, 2, 1, 8, 1479, 0, 0, 0, 12.0, 0, 0, 0, 0, 0, 0, 0.01
        )
        frames.append((k, bytes(sp.pack(mav))))
        if k % 20 == 0:
            frames.append((k, bytes(mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav))))
        if k % 7 == 0:
            cmd = mav.command_long_encode(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            frames.append((k, bytes(cmd.pack(mav))))
        mav.seq = (mav.seq + 1) % 256
        k += 1
    frames = frames[:n]
    now = [0.0]
    filt = imp.ImpairmentFilter(
        imp.LinkImpairment(imp.ImpairmentConfig(**SETTINGS), seed=0, stream_id=5),
        lambda: now[0],
    )
    last_tick = -1
    start = time.process_time()
    for tick, frame in frames:
        if tick != last_tick:
            now[0] = tick * 0.05
            filt.poll()
            last_tick = tick
        filt(frame)
    return time.process_time() - start


def _child(args: argparse.Namespace) -> int:
    imp = _load(Path(args.module) if args.module else None)
    run = _link_workload if args.child == "link" else _filter_workload
    run(imp, min(args.datagrams, 2000))  # warm up
    cpu_s = run(imp, args.datagrams)
    print(json.dumps({"us_per_datagram": cpu_s / args.datagrams * 1e6}))
    return 0


def _run_child(workload: str, module: Path | None, datagrams: int) -> float:
    argv = [sys.executable, str(Path(__file__).resolve()), "--child", workload]
    argv += ["--datagrams", str(datagrams)]
    if module is not None:
        argv += ["--module", str(module)]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=600, check=True, cwd=ROOT)
    return float(json.loads(proc.stdout.strip().splitlines()[-1])["us_per_datagram"])


def _summary(values: list[float]) -> dict[str, Any]:
    return {
        "median": statistics.median(values),
        "min": min(values),
        "max": max(values),
        "rounds": values,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--datagrams", type=int, default=100_000)
    parser.add_argument("--baseline-ref", default="main")
    parser.add_argument("--child", choices=WORKLOADS, help=argparse.SUPPRESS)
    parser.add_argument("--module", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        return _child(args)
    if args.rounds < 1 or args.datagrams < 1:
        print("bench_impairment: --rounds and --datagrams must be >= 1", file=sys.stderr)
        return 2
    show = subprocess.run(
        ["git", "show", f"{args.baseline_ref}:mavform/link/impairment.py"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        check=False,
    )
    if show.returncode != 0:
        print(
            f"bench_impairment: cannot read {args.baseline_ref}: {show.stderr.strip()}",
            file=sys.stderr,
        )
        return 2
    head = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT
    ).stdout.strip()
    base = subprocess.run(
        ["git", "rev-parse", "--short", args.baseline_ref], capture_output=True, text=True, cwd=ROOT
    ).stdout.strip()
    load_before = os.getloadavg()[0]
    samples: dict[str, dict[str, list[float]]] = {
        w: {"baseline": [], "keyed": []} for w in WORKLOADS
    }
    with tempfile.TemporaryDirectory() as tmp:
        baseline = Path(tmp) / "baseline_impairment.py"
        baseline.write_text(show.stdout)
        for _ in range(args.rounds):
            for workload in WORKLOADS:
                # interleaved: baseline, keyed, baseline, keyed, ...
                samples[workload]["baseline"].append(_run_child(workload, baseline, args.datagrams))
                samples[workload]["keyed"].append(_run_child(workload, None, args.datagrams))
    result: dict[str, Any] = {
        "what": "impairment cost per datagram (submit + release), us of process CPU time",
        "settings": SETTINGS,
        "datagrams": args.datagrams,
        "rounds": args.rounds,
        "baseline": f"{args.baseline_ref} ({base}): one sequential numpy default_rng per link",
        "keyed": f"HEAD ({head}): keyed BLAKE2b draws",
        "load_1min_before_after": [load_before, os.getloadavg()[0]],
        "cpus": os.cpu_count(),
        "workloads": {
            w: {impl: _summary(v) for impl, v in by_impl.items()} for w, by_impl in samples.items()
        },
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2) + "\n")
    out = sys.stdout
    out.write(f"impairment cost per datagram, us CPU (median of {args.rounds} interleaved rounds, ")
    out.write(
        f"{args.datagrams} datagrams; load {load_before:.2f} -> {os.getloadavg()[0]:.2f})\n\n"
    )
    out.write("| workload | baseline (sequential) | keyed | added |\n| --- | --- | --- | --- |\n")
    for w in WORKLOADS:
        a, b = result["workloads"][w]["baseline"], result["workloads"][w]["keyed"]
        out.write(
            f"| {w} | {a['median']:.2f} ({a['min']:.2f}..{a['max']:.2f}) | "
            f"{b['median']:.2f} ({b['min']:.2f}..{b['max']:.2f}) | "
            f"{b['median'] - a['median']:+.2f} |\n"
        )
    out.write(f"\n{RESULTS.relative_to(ROOT)}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
