"""``mavform web``: the live map of the fleets on the zenoh bus, or a replay of a run, in a browser.

Live: a zenoh client of ``--connect`` (default the run's ``tcp/127.0.0.1:7447``)
subscribes to the fleet(s) and serves the page on ``--listen`` (default
``127.0.0.1:8765``; port 0 lets the system choose). ``--replay RUN_DIR``
serves a finished run with a time slider instead. The URL is printed once
the port is bound (``mavform web: http://127.0.0.1:PORT/``). With
``--key-file`` the page can send operator commands, signed as ``mavform
command`` signs them, and the URL carries the token that commands need.

Bad input (a non-loopback ``--listen`` without ``--allow-remote``, a missing
or broken run directory, an unreadable key) gives one line on stderr and exit
code 2; a bus that cannot be opened, exit 1. docs/supervision.md.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from mavform.supervision.bus import DEFAULT_ENDPOINT
from mavlayer.errors import MavformError

DEFAULT_LISTEN = "127.0.0.1:8765"
"""Where the page is served by default."""


def add_subcommand(subparsers: Any) -> None:
    """Register ``web`` on the main parser's subparsers."""
    p = subparsers.add_parser("web", help="live map of a fleet in the browser, or a run's replay")
    p.add_argument(
        "--listen",
        default=DEFAULT_LISTEN,
        metavar="HOST:PORT",
        help=f"where to serve the page (default {DEFAULT_LISTEN}; port 0: any free port)",
    )
    p.add_argument(
        "--allow-remote",
        action="store_true",
        help="allow a --listen address other machines can reach",
    )
    p.add_argument("--fleet", default="*", help="fleet to show (default: every fleet)")
    p.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"zenoh endpoint of the manager or a router (default {DEFAULT_ENDPOINT})",
    )
    p.add_argument("--zenoh-config", metavar="FILE", help="zenoh JSON5 configuration file")
    p.add_argument(
        "--key-file",
        metavar="FILE",
        help="the manager's command key (64 hex, mode 600): the page may send commands",
    )
    p.add_argument(
        "--replay", metavar="RUN_DIR", help="replay a finished run from its output directory"
    )
    p.add_argument(
        "--scenario",
        metavar="SCENARIO",
        help="with --replay: the scenario the run flew (default: the one metrics.json names)",
    )
    p.add_argument(
        "--push-hz", type=float, default=20.0, help="most frames per second (default 20)"
    )
    p.set_defaults(func=run)


def _fail(message: str) -> int:
    sys.stderr.write(f"mavform web: error: {message}\n")
    return 2


def run(args: argparse.Namespace) -> int:
    """``mavform web``: serve until Ctrl-C; bad input is one line and exit 2."""
    from mavform.supervision.bus import BusConfig, BusError, config_file_exists, endpoints
    from mavform.supervision.commands import read_key_file
    from mavform.web.replay import load_run
    from mavform.web.server import (
        LiveFeed,
        WebOptions,
        bind,
        build_app,
        new_token,
        parse_listen,
        serve,
        url_of,
    )

    try:
        address = parse_listen(args.listen, args.allow_remote)
        if args.replay is not None and args.key_file is not None:
            raise MavformError("--key-file has no use with --replay (a replay takes no commands)")
        if args.scenario is not None and args.replay is None:
            raise MavformError("--scenario is for --replay")
        key = read_key_file(args.key_file) if args.key_file else None
        options = WebOptions(
            push_hz=args.push_hz,
            key=key,
            token=new_token() if key is not None else "",
            check_host=address.loopback,
        )
        replay = load_run(args.replay, args.scenario) if args.replay is not None else None
        bus_cfg = None
        if replay is None:
            eps = endpoints(args.connect) or (DEFAULT_ENDPOINT,)
            bus_cfg = BusConfig(
                mode="client",
                listen=(),
                connect=eps,
                config_file=config_file_exists(args.zenoh_config),
            )
    except (MavformError, ValueError) as exc:
        return _fail(str(exc))

    session = None
    try:
        if bus_cfg is not None:
            from mavform.supervision.bus import open_session

            try:
                session = open_session(bus_cfg)
            except BusError as exc:
                sys.stderr.write(f"mavform web: error: {exc}\n")
                return 1
            app = build_app(options=options, live=LiveFeed(session, args.fleet))
        else:
            app = build_app(options=options, replay=replay)
        try:
            sock = bind(address)
        except MavformError as exc:
            return _fail(str(exc))
        what = f"replay of {args.replay}" if replay is not None else f"fleet {args.fleet}"
        print(f"mavform web: {url_of(sock, options.token or None)} ({what})", flush=True)
        if not address.loopback:
            print("mavform web: warning: served beyond loopback", file=sys.stderr, flush=True)
        serve(app, sock)
    except KeyboardInterrupt:
        pass
    finally:
        if session is not None:
            session.close()
    return 0
