"""``mavform campaign CAMPAIGN.toml``: a Monte-Carlo campaign on Dask (docs/campaigns.md).

Loads and expands the campaign (every run checked before any flies), opens
a Dask client (an embedded LocalCluster, or ``--scheduler tcp://HOST:PORT``),
runs it with a progress bar on stderr (runs done, failed, time left) and
prints one line at the end. Bad input (the campaign file, a flag, a
non-empty ``--out`` without ``--resume`` or ``--force``) gives one line on
stderr and exit code 2; Ctrl-C cancels the runs and exits 130.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any

from mavform.cli.terminate import interrupted
from mavlayer.clock import SYSTEM_CLOCK
from mavlayer.errors import MavformError


def add_subcommand(subparsers: Any) -> None:
    """Register ``campaign`` on the main parser's subparsers."""
    p = subparsers.add_parser("campaign", help="a Monte-Carlo campaign of runs on Dask")
    p.add_argument("campaign", type=Path, help="CAMPAIGN.toml")
    p.add_argument(
        "--out", type=Path, default=None, help="output directory (default campaigns/<name>)"
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="embedded cluster: N worker processes, one thread each (default: one per core)",
    )
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="run on an existing Dask cluster, e.g. tcp://10.0.0.5:8786",
    )
    p.add_argument("--resume", action="store_true", help="skip runs already done in --out")
    p.add_argument("--force", action="store_true", help="start a non-empty --out over")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _fail(message: str) -> int:
    sys.stderr.write(f"mavform: error: {message}\n")
    return 2


class _Bar:
    """The rich progress bar: runs done / total, failed, errors, time left."""

    def __init__(self, name: str, enabled: bool) -> None:
        self.name = name
        self.enabled = enabled
        self._progress: Any = None
        self._task: Any = None

    def __call__(self, p: Any) -> None:
        if not self.enabled:
            return
        if self._progress is None:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._progress = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[failed]} failed ({task.fields[errors]} errors)"),
                TimeElapsedColumn(),
                TextColumn("left"),
                TimeRemainingColumn(),
                console=Console(stderr=True),
            )
            self._progress.start()
            # The runs already done start the bar, so they do not count in its speed.
            self._task = self._progress.add_task(
                self.name, total=p.total, completed=p.done, failed=p.failed, errors=p.errors
            )
            return
        self._progress.update(self._task, completed=p.done, failed=p.failed, errors=p.errors)

    def stop(self) -> None:
        if self._progress is not None:
            self._progress.stop()


def run(args: argparse.Namespace) -> int:
    """``mavform campaign``: returns the exit code."""
    from mavform.campaign.engine import open_client, run_campaign
    from mavform.campaign.grid import expand
    from mavform.campaign.loader import load_campaign
    from mavform.supervision.schema import fleet_from_scenario_name

    if args.workers is not None and args.scheduler is not None:
        return _fail(
            "--workers sizes the embedded cluster; an existing one (--scheduler) has its own"
        )
    if args.workers is not None and args.workers < 1:
        return _fail("--workers must be at least 1")
    if args.resume and args.force:
        return _fail("--resume continues a campaign, --force starts it over: not both")
    try:
        spec = load_campaign(args.campaign)
        runs = expand(spec)
    except MavformError as exc:
        return _fail(str(exc))
    out = (
        args.out
        if args.out is not None
        else Path("campaigns") / fleet_from_scenario_name(spec.name)
    )
    import distributed  # noqa: F401  (configures its loggers on import; quieten them after)

    # The embedded scheduler runs in this process; its INFO lines would bury the bar.
    logging.getLogger("distributed").setLevel(logging.WARNING)
    bar = _Bar(spec.name, enabled=not args.no_progress)
    start = SYSTEM_CLOCK.monotonic_s()
    try:
        outcome = run_campaign(
            spec,
            runs,
            out,
            lambda: open_client(args.scheduler, args.workers),
            resume=args.resume,
            force=args.force,
            on_progress=bar,
        )
    except MavformError as exc:
        bar.stop()
        return _fail(str(exc))
    except KeyboardInterrupt as exc:
        bar.stop()
        what, code = interrupted(exc)
        sys.stderr.write(f"mavform: {what}; runs cancelled, results so far kept (--resume)\n")
        return code
    bar.stop()
    s = outcome.summary
    wall = SYSTEM_CLOCK.monotonic_s() - start
    print(
        f"{spec.name}: {s['runs']} runs, {s['passed']} passed, {s['failed']} failed "
        f"({s['errors']} errors), {outcome.skipped} already done; {wall:.1f} s -> {out}"
    )
    return 0
