"""Command line of the formation manager (``mavform``)."""

from __future__ import annotations

import argparse
import sys

from mavform import __version__


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``mavform`` and its subcommands."""
    parser = argparse.ArgumentParser(prog="mavform", description=__doc__)
    parser.add_argument("--version", action="version", version=f"mavform {__version__}")
    parser.add_subparsers(dest="command")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
