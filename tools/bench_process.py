"""Benchmark: ``mavform run`` as a whole process, this tree against a baseline tree, interleaved.

What a user waits for is the whole process: the interpreter and its imports,
starting the vehicles, the flight loop, stopping them, metrics.json and the
plots. ``tools/bench_e2e.py`` times ``run_scenario`` inside one interpreter,
so it cannot see the imports or how they overlap the children's start; this
runs ``mavform run SCENARIO --no-bus`` as a child process per run (``--bus``: without
``--no-bus``, publishing on the zenoh bus as a user's run does by default).

Configurations: ``this`` (the installed tree) and, with ``--baseline DIR``
(an exported tree, e.g. ``git archive main | tar -x -C DIR``), ``baseline``
(``PYTHONPATH=DIR``, which the vehicle processes inherit). Runs go A B A B
after one warm-up each; per run: wall time, CPU of the process tree
(``RUSAGE_CHILDREN``: every process it started and waited for), the peak
RSS of the largest single process, and the phases from metrics.json
(``timing_s``); ``outside_s`` is the wall time none of them covers (the
imports before the run starts and the interpreter's exit). Medians are
quoted, with the load before and after. ``--duration-s`` shortens the
scenario so start-up and outputs dominate.

``--config LABEL=COMMAND [-- FLAGS]`` (repeatable) replaces those two
configurations: ``COMMAND`` (split as a shell would) is the ``mavform``
program to run, ``FLAGS`` go after ``run SCENARIO`` for that configuration
alone, e.g. ``--config this=.venv/bin/mavform --config
nochannel='.venv/bin/mavform -- --no-host-channel' --config
main=/work/main/.venv/bin/mavform``; the ratios are the first configuration's
over the last's, pair by pair. ``--run-args`` adds flags to every
configuration (e.g. ``--no-plots --no-tlogs``). ``--busy N`` runs everything
beside N busy programs (a Python loop each, as another user's job would be):
how a configuration fares on a loaded machine (the spinning waits' guard,
docs/lockstep.md).

Bytecode: a process imports this tree's modules from their ``.pyc`` files
when they exist and are current, and compiles them from source (about 0.3 s
for the manager's imports here) when not. Python writes them on a first run,
unless ``PYTHONDONTWRITEBYTECODE`` is set, as it is on this sandbox: there no
run ever finds them, while a user's second run does. ``--compile LABEL``
(repeatable, or ``all``) byte-compiles the packages that configuration
imports (``python -m compileall``, as ``pip install`` of a wheel does) before
its warm-up; the JSON records, per configuration, whether it was compiled and
the variable's value. It uses the ``python`` beside the configuration's
program (a virtual environment's ``mavform``): a program without one, or a
``python`` that cannot import the packages, is one line on stderr and exit 1.

Writes tools/results/bench_process.json (``bench_process_<D>s.json`` with
``--duration-s D``; ``--out`` names another file) and prints a table.

Usage: python tools/bench_process.py [--scenario paper-s1] [--duration-s 10]
       [--pairs 8] [--baseline DIR] [--out FILE.json]
       [--config LABEL=COMMAND [-- FLAGS] ...] [--run-args "FLAGS"]
       [--compile LABEL|all ...] [--busy N]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import resource
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from importlib import resources
from pathlib import Path
from typing import Any

from mavlayer.clock import wall_s

RESULTS_DIR = Path(__file__).resolve().parent / "results"
PHASES = ("setup", "flight", "stop", "metrics", "plots")


def _scenario_file(name: str, duration_s: float | None, tmp: Path) -> Path:
    """The bundled scenario ``name`` (or a path), its duration replaced when asked."""
    path = Path(name)
    if path.suffix == ".toml":
        text = path.read_text(encoding="utf-8")
    else:
        bundled = resources.files("mavform.scenario") / "bundled" / f"{name}.toml"
        text = bundled.read_text(encoding="utf-8")
    if duration_s is not None:
        text, n = re.subn(r"(?m)^duration_s\s*=.*$", f"duration_s = {duration_s!r}", text, count=1)
        if n != 1:
            raise SystemExit(f"{name}: no duration_s line to replace")
    out = tmp / "scenario.toml"
    out.write_text(text, encoding="utf-8")
    return out


Config = tuple[Path | None, list[str], list[str]]
"""(baseline tree for PYTHONPATH, the mavform command, flags after ``run SCENARIO``)."""


def _parse_config(text: str) -> tuple[str, Config]:
    label, sep, command = text.partition("=")
    if not sep or not label or not command.strip():
        raise SystemExit(f"--config {text!r}: expected LABEL=COMMAND [-- FLAGS]")
    words = shlex.split(command)
    flags: list[str] = []
    if "--" in words:
        k = words.index("--")
        words, flags = words[:k], words[k + 1 :]
    if not words:
        raise SystemExit(f"--config {text!r}: expected LABEL=COMMAND [-- FLAGS]")
    # The runs start in a scratch directory: a relative path is taken from here, now.
    program = words[0]
    if "/" in program:
        program = str(Path(program).resolve())
    if shutil.which(program) is None:
        raise SystemExit(f"bench_process: --config {label}: no program {words[0]!r}")
    return label, (None, [program, *words[1:]], flags)


PACKAGES = ("mavform", "mavlayer", "sim_vehicle")
"""The packages a run imports from the tree under test."""


def _compile(config: Config) -> list[str]:
    """Byte-compile the packages ``config``'s interpreter imports; their directories."""
    baseline, command, _ = config
    env = dict(os.environ)
    if baseline is not None:
        env["PYTHONPATH"] = str(baseline)
    program = shutil.which(command[0]) or command[0]
    python = str(Path(program).with_name("python"))
    if not Path(python).is_file():
        raise SystemExit(
            f"bench_process: --compile: no python beside {program} (name a virtual "
            "environment's mavform, with --baseline DIR for another tree)"
        )
    probe = "import importlib, os; print('\\n'.join(os.path.dirname(importlib.import_module(p)"
    probe += f".__file__) for p in {PACKAGES!r}))"
    found = subprocess.run(
        [python, "-c", probe], env=env, capture_output=True, text=True, check=False, cwd="/"
    )
    if found.returncode != 0:
        raise SystemExit(
            f"bench_process: --compile: {python} cannot import {', '.join(PACKAGES)} "
            "(activate the virtual environment that has them, or name its mavform)"
        )
    dirs = found.stdout.split()
    subprocess.run([python, "-m", "compileall", "-q", *dirs], env=env, check=True, cwd="/")
    return dirs


def _one_run(
    scenario: Path, out: Path, config: Config, cwd: Path, run_args: list[str], bus: bool = False
) -> dict[str, Any]:
    baseline, command, flags = config
    env = dict(os.environ)
    if baseline is not None:
        env["PYTHONPATH"] = str(baseline)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = wall_s()
    argv = [*command, "run", str(scenario), "--out", str(out), "--force"]
    if not bus:
        argv.append("--no-bus")
    subprocess.run(
        [*argv, *run_args, *flags],
        cwd=cwd,  # not the source tree: "" on sys.path would shadow PYTHONPATH
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        check=True,
        timeout=600,
    )
    wall = wall_s() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    metrics = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    timing = {k: float(metrics["timing_s"][k] or 0.0) for k in PHASES}
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        # ru_maxrss of children is the largest single process's peak so far (KiB).
        "peak_mib_so_far": after.ru_maxrss / 1024.0,
        "timing_s": timing,
        "outside_s": wall - sum(timing.values()),
        "flight_realtime_factor": metrics.get("flight_realtime_factor"),
        "tick_p50_ms": (metrics.get("ticks") or {}).get("p50_ms"),
        # real time (--run-args --realtime): lateness p99, ticks late, ticks skipped
        "tick_p99_ms": (metrics.get("ticks") or {}).get("p99_ms"),
        "late_ticks": (metrics.get("ticks") or {}).get("late_ticks"),
        "skipped_ticks": (metrics.get("ticks") or {}).get("skipped_ticks"),
        "host_channel": metrics.get("host_channel"),
    }


def _median(runs: list[dict[str, Any]], key: str) -> float:
    return statistics.median(float(r[key]) for r in runs)


def _summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    return {
        "runs": len(runs),
        "wall_s": _median(runs, "wall_s"),
        "wall_min_max_s": [min(r["wall_s"] for r in runs), max(r["wall_s"] for r in runs)],
        "cpu_s": _median(runs, "cpu_s"),
        "outside_s": _median(runs, "outside_s"),
        "timing_s": {k: statistics.median(r["timing_s"][k] for r in runs) for k in PHASES},
        "flight_realtime_factor": _median(runs, "flight_realtime_factor"),
        "skipped_ticks_per_run": [r.get("skipped_ticks") for r in runs],
        "late_ticks_per_run": [r.get("late_ticks") for r in runs],
    }


BUSY_MAX_S = 3600.0
"""A busy program ends by itself after this long, should its benchmark die first."""


@contextlib.contextmanager
def _busy_programs(n: int) -> Iterator[list[subprocess.Popen[bytes]]]:
    """``n`` busy loops beside the runs (the load of another program), stopped on leaving."""
    code = (
        f"import time\nend = time.monotonic() + {BUSY_MAX_S}\nwhile time.monotonic() < end: pass\n"
    )
    procs = [subprocess.Popen([sys.executable, "-c", code]) for _ in range(n)]
    try:
        yield procs
    finally:
        for proc in procs:
            proc.kill()
        for proc in procs:
            proc.wait(timeout=10)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", default="paper-s1")
    parser.add_argument("--duration-s", type=float, default=None)
    parser.add_argument("--pairs", type=int, default=8)
    parser.add_argument("--baseline", type=Path, default=None)
    parser.add_argument("--out", type=Path, default=None, help="the JSON file (default above)")
    parser.add_argument("--config", action="append", default=[], metavar="LABEL=COMMAND")
    parser.add_argument("--run-args", default="", help="flags for every mavform run")
    parser.add_argument(
        "--bus", action="store_true", help="publish on the zenoh bus, as by default (not --no-bus)"
    )
    parser.add_argument(
        "--compile",
        action="append",
        default=[],
        metavar="LABEL",
        help="byte-compile this configuration's packages first (repeatable; 'all')",
    )
    parser.add_argument(
        "--busy",
        type=int,
        default=0,
        metavar="N",
        help="run beside N busy programs (a Python loop each, started before the warm-ups, "
        f"stopped after the last run, and never alive longer than {BUSY_MAX_S:.0f} s)",
    )
    args = parser.parse_args()
    if not 0 <= args.busy <= 16:
        raise SystemExit("bench_process: --busy takes 0 to 16 programs")
    configs: list[tuple[str, Config]] = [("this", (None, ["mavform"], []))]
    if args.baseline is not None:
        configs.append(("baseline", (args.baseline.resolve(), ["mavform"], [])))
    if args.config:
        configs = [_parse_config(text) for text in args.config]
    run_args = shlex.split(args.run_args)
    labels = {label for label, _ in configs}
    unknown = set(args.compile) - labels - {"all"}
    if unknown:
        raise SystemExit(f"--compile {sorted(unknown)}: no such configuration ({sorted(labels)})")
    compiled = {
        label: _compile(config)
        for label, config in configs
        if label in args.compile or "all" in args.compile
    }
    load_before = os.getloadavg()
    runs: dict[str, list[dict[str, Any]]] = {label: [] for label, _ in configs}
    ratios: dict[str, list[float]] = {"wall": [], "cpu": []}
    with tempfile.TemporaryDirectory() as tmp_name, _busy_programs(args.busy):
        tmp = Path(tmp_name)
        scenario = _scenario_file(args.scenario, args.duration_s, tmp)
        for label, config in configs:  # one warm-up each
            _one_run(scenario, tmp / f"warm-{label}", config, tmp, run_args, args.bus)
        first, last = configs[0][0], configs[-1][0]
        for k in range(max(1, args.pairs)):
            pair = {
                label: _one_run(scenario, tmp / f"{label}-{k}", config, tmp, run_args, args.bus)
                for label, config in configs
            }
            for label in pair:
                runs[label].append(pair[label])
            if first != last:  # the first configuration over the last, pair by pair
                ratios["wall"].append(pair[first]["wall_s"] / pair[last]["wall_s"])
                ratios["cpu"].append(pair[first]["cpu_s"] / pair[last]["cpu_s"])
                ratios.setdefault("flight", []).append(
                    pair[first]["timing_s"]["flight"] / pair[last]["timing_s"]["flight"]
                )
    result: dict[str, Any] = {
        "scenario": args.scenario,
        "configs": {
            label: {"command": c[1], "flags": c[2], "compiled": compiled.get(label)}
            for label, c in configs
        },
        "PYTHONDONTWRITEBYTECODE": os.environ.get("PYTHONDONTWRITEBYTECODE"),
        "run_args": run_args,
        "bus": args.bus,
        "busy_programs": args.busy,
        "duration_s": args.duration_s,
        "pairs": args.pairs,
        "cpus": os.cpu_count(),
        "load_avg_1min_before_after": [load_before[0], os.getloadavg()[0]],
        "configurations": {label: _summary(r) for label, r in runs.items()},
        "per_run": runs,
    }
    if ratios["wall"]:
        result["this_over_baseline_median"] = {k: statistics.median(v) for k, v in ratios.items()}
        result["ratio_of"] = [first, last]
    suffix = "" if args.duration_s is None else f"_{args.duration_s:g}s"
    results = args.out if args.out is not None else RESULTS_DIR / f"bench_process{suffix}.json"
    results.parent.mkdir(parents=True, exist_ok=True)
    results.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    print(
        f"{args.scenario} (duration {args.duration_s or 'as bundled'} s), {args.pairs} pairs, "
        f"load {load_before[0]:.1f} -> {os.getloadavg()[0]:.1f}"
        + (f", beside {args.busy} busy program(s)" if args.busy else "")
    )
    print(
        f"{'':10} {'wall s':>8} {'cpu s':>8} {'outside':>8} " + " ".join(f"{p:>8}" for p in PHASES)
    )
    for label, s in result["configurations"].items():
        print(
            f"{label:10} {s['wall_s']:8.3f} {s['cpu_s']:8.3f} {s['outside_s']:8.3f} "
            + " ".join(f"{s['timing_s'][p]:8.3f}" for p in PHASES)
        )
    for label, s in result["configurations"].items():
        if any(n is not None for n in s["skipped_ticks_per_run"]):  # real time
            print(
                f"{label:10} ticks skipped per run {s['skipped_ticks_per_run']}, "
                f"late {s['late_ticks_per_run']}"
            )
    if ratios["wall"]:
        r = result["this_over_baseline_median"]
        print(
            f"{first} / {last}, median of the pairs: wall {r['wall']:.3f}, cpu {r['cpu']:.3f}, "
            f"flight {r['flight']:.3f}"
        )
    print(f"-> {results}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
