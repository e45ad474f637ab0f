"""Benchmark: formations of 3 to 250 UAVs end to end, whole processes, lockstep and real time.

Three modes: ``lockstep`` (the default run), ``pipelined`` (lockstep with
``--pipeline``: the law runs while the vehicles step, the setpoints flown one
tick later) and ``realtime``.

Every case is one whole ``mavform run`` process (vehicle hosts, traffic
source, MAVLink over loopback UDP, outputs and plots) on a generated vee
(``mavform scenario new vee``: 120 m spacing, leader straight at 10 m/s)
with the default layout (chosen from the fleet size and the cores), and
``paper-s1`` end to end as the bundled scenario. Cases are interleaved (every
case once per round, ``--repeat`` rounds) and medians are reported. Figures
per case:

- ``wall_s``, ``cpu_s`` (user + system of the process and every process it
  started, from ``wait4``) and ``cpu_pct`` (of all cores), ``peak_rss_mib``
  (the largest single process);
- ``flight_rtf``: simulated time over the manager's flight loop
  (metrics.json ``flight_realtime_factor``), ``setup_s``, ``flight_s``,
  ``outputs_s`` (metrics and plots), the manager tick p50/p99 (lockstep: tick
  duration; real time: lateness) and ``late_ticks``;
- ``cpu_ms_per_vehicle_s``: CPU per vehicle and simulated second;
- output sizes (timeseries.csv, tlogs, figures) in MiB;
- ``inprocess_rtf``: the same scenario flown in-process with no MAVLink
  (mavform.running.inprocess, its flight loop), once per case;
- ``load``: the 1-minute load average before each run (median), as the
  machine is shared: figures are only comparable within one run of this tool.

Writes tools/results/bench_scale.json, prints a table and draws
docs/img/scale.png.

    python tools/bench_scale.py [--sizes 3,11,31,101,250] [--seconds 20]
        [--repeat 2] [--modes lockstep,pipelined,realtime] [--realtime-max 101] [--no-paper]
        [--law-class MODULE:CLASS] [--json bench_scale]

``--law-class`` flies every case with a user's law (a ``[law]`` table added to
each scenario file, paper-s1's too), e.g. ``PYTHONPATH=examples ... --law-class
proportional_law:ProportionalLaw``; the vehicle processes inherit the path.

The JSON is rewritten after every round (medians of the rounds so far), so a
long run that is stopped keeps what it measured.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from mavform.scenario.loader import load_scenario, parse_scenario, read_scenario_text
from mavform.scenario.shapes import FormationSpec, scenario_toml
from mavlayer.clock import wall_s

ROOT = Path(__file__).resolve().parent.parent
RESULTS_DIR = ROOT / "tools" / "results"
FIGURE = ROOT / "docs" / "img" / "scale.png"


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover
        return os.cpu_count() or 1


def _sizes_mib(run: Path) -> dict[str, float]:
    def total(pattern: str) -> float:
        return round(sum(p.stat().st_size for p in run.glob(pattern)) / 2**20, 3)

    return {"timeseries": total("timeseries.csv"), "tlogs": total("*.tlog"), "png": total("*.png")}


def run_case(argv: list[str], out: Path) -> dict[str, Any]:
    """One whole process: wall, CPU and peak RSS of it and its children, metrics.json."""
    load = os.getloadavg()[0]
    start = wall_s()
    proc = subprocess.Popen(
        argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=dict(os.environ)
    )
    assert proc.stderr is not None
    err = proc.stderr.read()
    _pid, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    wall = wall_s() - start
    if proc.returncode != 0:
        tail = err.decode(errors="replace").strip().splitlines()[-1:]
        raise RuntimeError(f"{' '.join(argv[:6])} exited {proc.returncode}: {tail}")
    metrics = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    timing = metrics.get("timing_s", {})
    ticks = metrics.get("ticks", {})
    cpu = usage.ru_utime + usage.ru_stime
    return {
        "load": load,
        "wall_s": wall,
        "cpu_s": cpu,
        "cpu_pct": 100.0 * cpu / wall / _cores(),
        "peak_rss_mib": usage.ru_maxrss / 1024.0,
        "flight_rtf": metrics.get("flight_realtime_factor"),
        "setup_s": timing.get("setup"),
        "flight_s": timing.get("flight"),
        "outputs_s": (timing.get("metrics") or 0.0) + (timing.get("plots") or 0.0),
        "tick_p50_ms": ticks.get("p50_ms"),
        "tick_p99_ms": ticks.get("p99_ms"),
        "late_ticks": ticks.get("late_ticks"),
        "worst_final_error_m": _worst_final(metrics),
        "vehicles_lost": len(metrics.get("vehicles_lost") or []),
        "layout": metrics.get("layout"),
        "sizes_mib": _sizes_mib(out),
    }


def _worst_final(metrics: dict[str, Any]) -> float | None:
    finals = [
        max(abs(f.get("final_e_f_m") or 0.0), abs(f.get("final_e_l_m") or 0.0))
        for f in (metrics.get("followers") or {}).values()
    ]
    return max(finals) if finals else None


def inprocess_rtf(scenario_ref: str, seconds: float | None) -> float:
    """The scenario in-process (no MAVLink), in a fresh process: simulated s per wall s."""
    code = (
        "import dataclasses, json, sys\n"
        "from mavform.running.inprocess import run_inprocess\n"
        "from mavform.scenario.loader import load_scenario\n"
        "s = load_scenario(sys.argv[1])\n"
        "if sys.argv[2] != 'none':\n"
        "    s = dataclasses.replace(s, info=dataclasses.replace(s.info, "
        "duration_s=float(sys.argv[2])))\n"
        "r = run_inprocess(s)\n"
        "print(json.dumps(s.info.duration_s / r.wall_s))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, scenario_ref, "none" if seconds is None else str(seconds)],
        capture_output=True,
        text=True,
        timeout=1800,
        check=True,
    )
    return float(json.loads(out.stdout.strip().splitlines()[-1]))


def _median(rows: list[dict[str, Any]], key: str) -> Any:
    values = [r[key] for r in rows if isinstance(r.get(key), int | float)]
    return statistics.median(values) if values else None


def summarise(rows: list[dict[str, Any]], n_vehicles: int, seconds: float) -> dict[str, Any]:
    """Medians of the repeats of one case."""
    keys = [k for k, v in rows[0].items() if isinstance(v, int | float) or v is None]
    out: dict[str, Any] = {k: _median(rows, k) for k in keys}
    out["runs"] = len(rows)
    out["load_range"] = [min(r["load"] for r in rows), max(r["load"] for r in rows)]
    out["layout"] = rows[0]["layout"]
    out["sizes_mib"] = rows[0]["sizes_mib"]
    if out.get("cpu_s") is not None:
        out["cpu_ms_per_vehicle_s"] = 1000.0 * out["cpu_s"] / n_vehicles / seconds
    return out


def draw(cases: list[dict[str, Any]], path: Path) -> None:
    """Flight-loop real-time factor and CPU share against the fleet size."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 6.5))
    FigureCanvasAgg(fig)
    ax_r, ax_c = fig.subplots(2, 1, sharex=True)
    for mode, style in (("lockstep", "o-"), ("pipelined", "^-"), ("realtime", "s-")):
        sel = [c for c in cases if c["mode"] == mode and c["name"].startswith("vee")]
        if not sel:
            continue
        n = [c["vehicles"] for c in sel]
        ax_r.plot(n, [c["flight_rtf"] for c in sel], style, label=f"{mode}: end to end")
        if mode == "lockstep":
            ax_r.plot(n, [c["inprocess_rtf"] for c in sel], "k:", label="in-process (no MAVLink)")
        ax_c.plot(n, [c["cpu_pct"] for c in sel], style, label=mode)
    ax_r.axhline(1.0, color="grey", linewidth=0.8)
    ax_r.set_xscale("log")
    ax_r.set_yscale("log")
    ax_r.set_ylabel("simulated s per wall s (flight loop)")
    ax_r.grid(True, which="both", alpha=0.3)
    ax_r.legend(fontsize="small")
    loads = [c["load"] for c in cases if c.get("load") is not None]
    load = f"load {min(loads):.1f}-{max(loads):.1f}" if loads else ""
    ax_r.set_title(f"vee formations, 120 m, 2 cores shared ({load}), medians")
    ax_c.axhline(
        70.0, color="tab:red", linestyle="--", linewidth=0.8, label="70 % goal (real time)"
    )
    ax_c.set_ylabel("CPU, % of all cores (whole run)")
    ax_c.set_xlabel("UAVs")
    ax_c.grid(True, which="both", alpha=0.3)
    ax_c.legend(fontsize="small")
    fig.subplots_adjust(left=0.11, right=0.97, bottom=0.09, top=0.94, hspace=0.1)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)


def main() -> int:
    """Run the cases interleaved, write the JSON, print the table, draw the figure."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="3,11,31,101,250", help="UAVs per formation")
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated s per vee run")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--modes", default="lockstep,pipelined,realtime")
    ap.add_argument(
        "--realtime-max", type=int, default=10**6, help="real-time cases only up to this many UAVs"
    )
    ap.add_argument("--json", default="bench_scale", help="tools/results/<name>.json")
    ap.add_argument("--no-paper", action="store_true", help="skip paper-s1 end to end")
    ap.add_argument("--no-figure", action="store_true")
    ap.add_argument("--law-class", metavar="MODULE:CLASS", help="fly a user's law (importable)")
    args = ap.parse_args()
    law_table = f'\n[law]\nclass = "{args.law_class}"\n' if args.law_class else ""
    sizes = [int(x) for x in args.sizes.split(",") if x]
    modes = [m for m in args.modes.split(",") if m]
    with tempfile.TemporaryDirectory(prefix="bench-scale-") as tmp_name:
        tmp = Path(tmp_name)
        cases: list[dict[str, Any]] = []
        for n in sizes:
            spec = FormationSpec("vee", n - 1, 120.0, duration_s=args.seconds)
            path = tmp / f"vee-{n}.toml"
            path.write_text(scenario_toml(spec) + law_table, encoding="utf-8")
            parse_scenario(path.read_text(encoding="utf-8"))
            for mode in modes:
                if mode == "realtime" and n > args.realtime_max:
                    continue
                cases.append({"name": f"vee-{n}", "mode": mode, "vehicles": n, "ref": str(path)})
        if not args.no_paper:
            paper = load_scenario("paper-s1")
            paper_ref = "paper-s1"
            if law_table:
                paper_path = tmp / "paper-s1.toml"
                paper_path.write_text(read_scenario_text("paper-s1")[0] + law_table, "utf-8")
                paper_ref = str(paper_path)
            for mode in [m for m in modes if m != "realtime"]:
                case = {"name": "paper-s1", "mode": mode, "ref": paper_ref}
                cases.append({**case, "vehicles": len(paper.sysids)})
        runs: dict[int, list[dict[str, Any]]] = {i: [] for i in range(len(cases))}
        results = RESULTS_DIR / f"{args.json}.json"
        inproc: dict[int, float] = {}
        for round_ in range(args.repeat):
            for i, case in enumerate(cases):
                out = tmp / f"run-{i}"
                argv = [sys.executable, "-m", "mavform.cli", "run", case["ref"], "--no-bus"]
                clock = ["--lockstep", "--pipeline"] if case["mode"] == "pipelined" else []
                argv += clock or [f"--{case['mode']}"]
                argv += ["--out", str(out), "--force"]
                if case["name"] != "paper-s1":
                    argv += ["--duration-s", str(args.seconds)]
                result = run_case(argv, out)
                runs[i].append(result)
                print(
                    f"round {round_ + 1} {case['name']:9s} {case['mode']:9s} "
                    f"wall {result['wall_s']:7.2f} s  flight x{result['flight_rtf'] or 0:7.2f}  "
                    f"cpu {result['cpu_pct']:5.1f} %  load {result['load']:.1f}",
                    flush=True,
                )
            if round_ == 0:
                by_ref: dict[str, float] = {}  # in-process: once per scenario (no link, no delay)
                for i, case in enumerate(cases):
                    if case["mode"] != "realtime":
                        if case["ref"] not in by_ref:
                            by_ref[case["ref"]] = inprocess_rtf(
                                case["ref"], None if case["name"] == "paper-s1" else args.seconds
                            )
                        inproc[i] = by_ref[case["ref"]]
            summary = []
            for i, case in enumerate(cases):
                seconds = 200.0 if case["name"] == "paper-s1" else args.seconds
                row = {k: v for k, v in case.items() if k != "ref"}
                row.update(summarise(runs[i], case["vehicles"], seconds))
                row["inprocess_rtf"] = inproc.get(i)
                summary.append(row)
            result_doc = {
                "tool": "tools/bench_scale.py",
                "python": platform.python_version(),
                "machine": platform.machine(),
                "cores": _cores(),
                "seconds": args.seconds,
                "law": args.law_class or "paper",
                "rounds_done": round_ + 1,
                "repeat": args.repeat,
                "cases": summary,
            }
            results.parent.mkdir(parents=True, exist_ok=True)
            results.write_text(json.dumps(result_doc, indent=2) + "\n", encoding="utf-8")
    cases = summary
    header = (
        f"{'case':9s} {'mode':9s} {'N':>4s} {'hosts':>5s} {'wall_s':>7s} {'flight_x':>8s} "
        f"{'inproc_x':>8s} {'cpu%':>5s} {'ms/veh/s':>8s} {'tick50':>7s} {'tick99':>7s} "
        f"{'late':>4s} {'setup':>6s} {'out_s':>6s} {'rss':>6s} {'csv':>6s} {'err_m':>6s} "
        f"{'load':>9s}"
    )
    print(header)
    for c in cases:
        hosts = (c.get("layout") or {}).get("hosts", "-")
        print(
            f"{c['name']:9s} {c['mode']:9s} {c['vehicles']:4d} {hosts!s:>5s} {c['wall_s']:7.2f} "
            f"{c['flight_rtf'] or 0:8.2f} {c.get('inprocess_rtf') or 0:8.1f} {c['cpu_pct']:5.1f} "
            f"{c['cpu_ms_per_vehicle_s']:8.2f} {c['tick_p50_ms'] or 0:7.2f} "
            f"{c['tick_p99_ms'] or 0:7.2f} {c.get('late_ticks') or 0!s:>4s} "
            f"{c['setup_s'] or 0:6.2f} {c['outputs_s'] or 0:6.2f} {c['peak_rss_mib']:6.0f} "
            f"{c['sizes_mib']['timeseries']:6.1f} {c['worst_final_error_m'] or 0:6.2f} "
            f"{c['load_range'][0]:4.1f}-{c['load_range'][1]:<4.1f}"
        )
    print(f"wrote {results.relative_to(ROOT)}")
    if not args.no_figure:
        draw(cases, FIGURE)
        print(f"drew {FIGURE.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
