"""The paper's stuck aileron in formation on both airframes, MRAC against the fixed-gain loop.

Flies ``paper-s2`` (the paper's linear airframe, 10 m/s) and ``jsbsim-s2``
(JSBSim small-uav, 25 m/s, the geometry x2.5) end to end, each with the MRAC
and with ``--no-ftc``: real ``sim-vehicle`` processes, MAVLink over loopback,
lockstep, as ``mavform run`` does. Writes ``tools/results/airframe_formation.json``
(each run's fault metrics, Follower-2's peak bank after the fault, the
formation errors at the end) and draws ``docs/img/airframe-formation-s2.png``:
Follower-2's formation error against time for the four runs, the linear
airframe's on the left, the nonlinear one's on the right.

Usage: ``python tools/airframe_formation.py [--avoidance-law paper|protected] [--no-figure]``.
Under the default (protected) law the files are the names above; under
``--avoidance-law paper`` they end in ``_paper`` / ``-paper``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import tempfile
from pathlib import Path
from typing import Any

from mavform.running.options import RunOptions
from mavform.running.runner import run_scenario
from mavform.scenario.loader import load_scenario

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "tools" / "results" / "airframe_formation.json"
FIGURE = ROOT / "docs" / "img" / "airframe-formation-s2.png"
FAULTY = 3
"""Follower-2's sysid in paper-s2 and jsbsim-s2."""


def _series(run_dir: Path) -> dict[str, list[float]]:
    t, err, bank = [], [], []
    with (run_dir / "timeseries.csv").open(newline="", encoding="utf-8") as fh:
        for row in csv.DictReader(fh):
            if int(row["sysid"]) != FAULTY or not row["e_f_m"]:
                continue
            t.append(float(row["time_s"]))
            err.append(math.hypot(float(row["e_f_m"]), float(row["e_l_m"])))
            bank.append(math.degrees(float(row["bank_rad"])))
    return {"t": t, "error_m": err, "bank_deg": bank}


def fly(
    root: Path, law: str | None = None
) -> tuple[dict[str, Any], dict[str, dict[str, list[float]]]]:
    """The four runs under ``law`` (None: the default): their summaries and Follower-2's series."""
    summary: dict[str, Any] = {}
    series: dict[str, dict[str, list[float]]] = {}
    for name in ("paper-s2", "jsbsim-s2"):
        scenario = load_scenario(name)
        for ftc in (True, False):
            key = f"{name} {'MRAC' if ftc else 'fixed gain'}"
            out = root / f"{name}-{'mrac' if ftc else 'fixed'}"
            options = RunOptions(ftc=ftc, make_plots=False, avoidance_law=law)  # type: ignore[arg-type]
            m = run_scenario(scenario, out, options)
            s = _series(out)
            at = scenario.faults[0].at_s
            after = [b for tt, b in zip(s["t"], s["bank_deg"], strict=True) if tt >= at]
            (fault,) = m["faults"]
            f2 = m["followers"][str(FAULTY)]
            summary[key] = {
                "airframe": scenario.airframes[0],
                "max_deviation_m": round(fault["max_deviation_m"], 1),
                "recovered_at_s": fault["recovered_at_s"],
                "peak_bank_after_fault_deg": round(max(abs(b) for b in after), 1),
                "final_error_m": round(math.hypot(f2["final_e_f_m"], f2["final_e_l_m"]), 2),
                "min_separation_uav_uav_m": round(m["min_separation_m"]["uav_uav"], 1),
                "wall_s": round(m["wall_s"], 1),
            }
            series[key] = s
            sys.stdout.write(f"{key:28s} {json.dumps(summary[key])}\n")
    return summary, series


def figure(series: dict[str, dict[str, list[float]]], path: Path, law: str) -> None:
    """Follower-2's formation error, linear (left) and JSBSim (right), MRAC and fixed gain."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, name, title in (
        (axes[0], "paper-s2", "paper-s2: the paper's linear airframe, 10 m/s"),
        (axes[1], "jsbsim-s2", "jsbsim-s2: JSBSim small-uav, 25 m/s, geometry x2.5"),
    ):
        for label, style, legend in (
            ("MRAC", "-", "MRAC"),
            ("fixed gain", ":", "fixed gain (--no-ftc)"),
        ):
            s = series[f"{name} {label}"]
            ax.plot(s["t"], s["error_m"], style, color="tab:red", label=legend)
        ax.axvline(60.0, color="0.5", lw=0.8)
        ax.axhline(2.0, color="0.5", lw=0.8, ls="--")
        ax.set_yscale("log")
        ax.set_ylim(0.01, 5000.0)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("time, s (aileron stuck at 20 deg from 60 s)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper left")
    axes[0].set_ylabel("Follower-2 formation error |(e_f, e_l)|, m")
    fig.suptitle(
        f"The paper's stuck aileron in formation: MRAC against the fixed-gain loop ({law} law)"
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--avoidance-law", choices=("paper", "protected"), default=None)
    parser.add_argument("--no-figure", action="store_true")
    args = parser.parse_args(argv)
    paper = args.avoidance_law == "paper"
    results = RESULTS.with_name(RESULTS.stem + "_paper.json") if paper else RESULTS
    fig_path = FIGURE.with_name(FIGURE.stem + "-paper.png") if paper else FIGURE
    with tempfile.TemporaryDirectory(prefix="airframe-formation-") as tmp:
        summary, series = fly(Path(tmp), args.avoidance_law)
    summary = {"avoidance_law": "paper" if paper else "protected", **summary}
    results.parent.mkdir(parents=True, exist_ok=True)
    results.write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
    if not args.no_figure:
        figure(series, fig_path, "paper's" if paper else "default (protected)")
    sys.stdout.write(f"wrote {results}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
