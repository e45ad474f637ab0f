"""``mavform scenario new``: write a scenario file for a common formation shape.

``mavform scenario new vee --followers 100 --spacing-m 120 --turn-rate-dps 0.2
--out vee-100.toml`` writes a file the loader accepts (it is parsed before it
is written, so an infeasible slot in the leader's turn is refused here, with
the speed it would need) and prints one line about it. Shapes and trees:
:mod:`mavform.scenario.shapes`; docs/scale.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any


def add_subcommand(subparsers: Any) -> None:
    """Register ``scenario`` (with its ``new`` action) on the ``mavform`` parser."""
    p = subparsers.add_parser("scenario", help="write scenario files (big formations)")
    actions = p.add_subparsers(dest="scenario_action")
    new = actions.add_parser("new", help="a scenario file of a formation shape")
    new.add_argument(
        "shape", help="formation shape: vee, echelon, echelon-left, line, column, grid"
    )
    new.add_argument("--followers", "-n", type=int, required=True, help="followers (1..249)")
    new.add_argument("--spacing-m", type=float, default=120.0, help="spacing, m (default 120)")
    new.add_argument(
        "--tree",
        type=int,
        default=0,
        metavar="B",
        help="sub-leaders: each vehicle leads at most B others (default 0: all follow the leader)",
    )
    new.add_argument("--speed-mps", type=float, default=10.0, help="leader speed (default 10)")
    new.add_argument(
        "--turn-rate-dps",
        type=float,
        default=0.0,
        help="leader's steady turn, deg/s, positive right (default 0: straight)",
    )
    new.add_argument("--duration-s", type=float, default=60.0, help="flight time (default 60)")
    new.add_argument(
        "--speed-max-ratio",
        type=float,
        default=None,
        help="outer_loop.speed_max_ratio (default: the loader's, 2)",
    )
    new.add_argument(
        "--slot-check",
        choices=("refuse", "warn", "off"),
        default="refuse",
        help="slots the leader's turn makes infeasible: refuse (default), warn, off",
    )
    new.add_argument("--name", default="", help="scenario name (default: SHAPE-N)")
    new.add_argument("--out", type=Path, default=None, help="file to write (default: stdout)")
    new.add_argument("--force", action="store_true", help="overwrite --out")
    p.set_defaults(func=run)


def _fail(message: str) -> int:
    sys.stderr.write(f"mavform scenario: {message}\n")
    return 2


def run(args: argparse.Namespace) -> int:
    """Write the scenario; one line on stderr (warnings too); exit code 2 on bad input."""
    from mavform.scenario.loader import ScenarioError, parse_scenario
    from mavform.scenario.shapes import FormationSpec, scenario_toml

    if getattr(args, "scenario_action", None) != "new":
        return _fail("expected an action: new")
    spec = FormationSpec(
        shape=args.shape,
        followers=args.followers,
        spacing_m=args.spacing_m,
        name=args.name,
        duration_s=args.duration_s,
        speed_mps=args.speed_mps,
        turn_rate_dps=args.turn_rate_dps,
        fan_out=args.tree,
        speed_max_ratio=args.speed_max_ratio,
        slot_check=args.slot_check,
    )
    try:
        text = scenario_toml(spec)
        scenario = parse_scenario(text, f"<{spec.scenario_name}>")
    except ScenarioError as exc:
        return _fail(str(exc))
    for line in scenario.warnings:
        sys.stderr.write(f"mavform scenario: warning: {line}\n")
    if args.out is None:
        sys.stdout.write(text)
        return 0
    if args.out.exists() and not args.force:
        return _fail(f"{args.out}: exists (--force to overwrite)")
    try:
        args.out.write_text(text, encoding="utf-8")
    except OSError as exc:
        return _fail(f"{args.out}: cannot write: {exc.strerror or exc}")
    sys.stderr.write(
        f"mavform scenario: wrote {args.out}: {scenario.name}, {len(scenario.followers)} "
        f"followers\n"
    )
    return 0
