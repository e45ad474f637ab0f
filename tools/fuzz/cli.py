"""``python -m tools.fuzz``: fuzz every network-facing parser, write JSON, print a table.

    python -m tools.fuzz --target all --count 100000 --seed 0

writes tools/results/fuzz.json and prints a table. Exit code 1 if anything
crashed, hung or broke an invariant, or if a target's code is missing.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict
from pathlib import Path

from tools.fuzz.runner import TargetReport, run_all
from tools.fuzz.targets import TARGET_FACTORIES

RESULTS_PATH = Path(__file__).resolve().parents[1] / "results" / "fuzz.json"
"""Where the results go by default (tools/results/fuzz.json)."""


def format_table(reports: list[TargetReport], missing: dict[str, str]) -> str:
    """One line per target, then early stops, missing targets and the failing inputs."""
    head = f"{'target':<14} {'inputs':>8} {'accepted':>9} {'rejected':>9} {'crashes':>8} "
    head += f"{'hangs':>6} {'invariant':>9} {'inputs/s':>9} {'slowest ms':>10}"
    lines = [head, "-" * len(head)]
    for r in reports:
        lines.append(
            f"{r.target:<14} {r.inputs:>8} {r.accepted:>9} {r.rejected:>9} {r.crashes:>8} "
            f"{r.hangs:>6} {r.invariant_failures:>9} {r.inputs_per_s:>9.0f} "
            f"{r.slowest_input_ms:>10.1f}"
        )
    for r in reports:
        if r.stopped:
            lines.append(f"{r.target:<14} {r.stopped}")
    for name, why in missing.items():
        lines.append(f"{name:<14} MISSING (a failure): {why}")
    for r in reports:
        for f in r.failures:
            lines.append(f"  {r.target} #{f['index']} [{f['category']}]: {f['what']}")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    """The tool's command line."""
    parser = argparse.ArgumentParser(
        prog="python -m tools.fuzz", description="Fuzz every parser that faces the network."
    )
    parser.add_argument("--target", default="all", choices=[*TARGET_FACTORIES, "all"])
    parser.add_argument("--count", type=int, default=100_000, help="inputs per target")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=RESULTS_PATH)
    return parser


def main(argv: list[str] | None = None) -> int:
    """CLI entry point: 0 if every target ran clean, 1 otherwise."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.count <= 0:
        parser.error("--count must be positive")
    names = list(TARGET_FACTORIES) if args.target == "all" else [args.target]
    reports, missing = run_all(names, args.count, args.seed)
    result = {
        "seed": args.seed,
        "count_per_target": args.count,
        "targets": {r.target: asdict(r) for r in reports},
        "missing": missing,
        "crashes": sum(r.crashes for r in reports),
        "hangs": sum(r.hangs for r in reports),
        "invariant_failures": sum(r.invariant_failures for r in reports),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(format_table(reports, missing))
    print(f"wrote {args.out}")
    return 0 if all(r.ok for r in reports) and not missing else 1
