"""Subcommands of ``mavform`` for supervision over zenoh: watch, router, bridge, command.

:func:`add_subcommands` registers them on the main parser's subparsers and
sets ``func`` on each; :func:`dispatch` runs the chosen one. The zenoh
options (``--zenoh-listen``, ``--zenoh-connect``, ``--zenoh-config``) are
offered to other subcommands through :func:`add_zenoh_arguments` and
:func:`bus_config_from_args`. Runnable alone: ``python -m mavform.cli.supervision``.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import sys
import threading
from typing import TYPE_CHECKING, Any

from mavform.supervision.bus import (
    DEFAULT_ENDPOINT,
    BusConfig,
    BusError,
    config_file_exists,
    connecting,
    endpoints,
    open_session,
    send_command,
    wait_connected,
)
from mavform.supervision.commands import CommandError, make_command, read_key_file
from mavform.supervision.schema import BusSchemaError
from mavlayer.clock import SYSTEM_CLOCK, HostClock
from mavlayer.errors import MavformError
from mavlayer.profile import ACTUATOR_NAMES

if TYPE_CHECKING:
    from rich.console import Console

    from mavform.supervision.watch import WatchOptions

log = logging.getLogger(__name__)


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    """``--zenoh-listen/--zenoh-connect ENDPOINT`` (repeatable) and ``--zenoh-config FILE``."""
    parser.add_argument(
        "--zenoh-listen",
        action="append",
        metavar="ENDPOINT",
        help=f"zenoh endpoint to listen on (default {DEFAULT_ENDPOINT})",
    )
    parser.add_argument(
        "--zenoh-connect",
        action="append",
        metavar="ENDPOINT",
        help="zenoh endpoint to connect to, e.g. a router: tcp/10.0.0.5:7447",
    )
    parser.add_argument("--zenoh-config", metavar="FILE", help="zenoh JSON5 configuration file")


def bus_config_from_args(args: argparse.Namespace, **fields: Any) -> BusConfig:
    """The :class:`BusConfig` of the zenoh options; raises :class:`BusError` on bad ones."""
    return BusConfig(
        listen=endpoints(getattr(args, "zenoh_listen", None)),
        connect=endpoints(getattr(args, "zenoh_connect", None)) or (),
        config_file=config_file_exists(getattr(args, "zenoh_config", None)),
        **fields,
    )


def _connect_config(args: argparse.Namespace) -> BusConfig:
    eps = endpoints(args.connect) or (DEFAULT_ENDPOINT,)
    if args.zenoh_config:
        return BusConfig(
            mode="client", listen=(), connect=eps, config_file=config_file_exists(args.zenoh_config)
        )
    return connecting(eps)


def run_watch(
    config: BusConfig,
    options: WatchOptions,
    console: Console | None = None,
    clock: HostClock = SYSTEM_CLOCK,
) -> int:
    """Show the fleet until Ctrl-C (or ``duration_s``); returns the exit code 0.

    Raises :class:`~mavform.supervision.bus.BusError` when the session cannot be opened.
    """
    from rich.console import Console
    from rich.live import Live

    from mavform.supervision.watch import FleetView, render, subscribe

    if options.refresh_hz < 5.0:
        raise ValueError("refresh_hz must be at least 5")
    console = console or Console()
    view = FleetView(options.events_shown)
    session = open_session(config, clock=clock)
    subs = []
    try:
        subs = subscribe(session, options.fleet, view)
        start = clock.monotonic_s()
        if options.once:
            deadline = start + options.wait_s
            while not view.states and clock.monotonic_s() < deadline:
                clock.sleep_s(0.05)
            clock.sleep_s(0.3)  # let formation and events of the same tick arrive
            console.print(render(view, max_rows=options.max_rows, page=options.page))
            return 0
        period_s = 1.0 / options.refresh_hz

        def frame() -> Any:
            page = options.page
            if options.page_s > 0.0:
                page += int((clock.monotonic_s() - start) / options.page_s)
            return render(view, max_rows=options.max_rows, page=page)

        try:
            with Live(frame(), console=console, refresh_per_second=options.refresh_hz) as live:
                while (
                    options.duration_s is None or clock.monotonic_s() - start < options.duration_s
                ):
                    clock.sleep_s(period_s)
                    live.update(frame())
        except KeyboardInterrupt:
            pass
        return 0
    finally:
        for sub in subs:
            sub.undeclare()
        session.close()


def _refresh_hz(text: str) -> float:
    """``--refresh-hz``: a finite rate of at least 5 Hz (argparse turns the error into exit 2)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value >= 5.0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite rate of at least 5 Hz, got {text}")
    return value


def _cmd_watch(args: argparse.Namespace) -> int:
    # rich and the watch view are imported by `mavform watch` only, not by every command.
    from mavform.supervision.watch import WatchOptions

    options = WatchOptions(
        fleet=args.fleet,
        refresh_hz=args.refresh_hz,
        duration_s=args.duration,
        once=args.once,
        max_rows=args.rows,
        page=max(0, args.page - 1),
        page_s=args.page_s,
    )
    if args.rows < 1 or args.page < 1 or not args.page_s >= 0.0:
        return _fail_watch("--rows and --page must be >= 1, --page-s >= 0")
    return run_watch(_connect_config(args), options)


def _fail_watch(message: str) -> int:
    sys.stderr.write(f"mavform watch: {message}\n")
    return 2


def _cmd_router(args: argparse.Namespace, clock: HostClock = SYSTEM_CLOCK) -> int:
    listen = endpoints(args.listen) or (DEFAULT_ENDPOINT,)
    cfg = BusConfig(
        mode="router",
        listen=listen,
        connect=endpoints(args.connect) or (),
        config_file=config_file_exists(args.zenoh_config),
    )
    session = open_session(cfg, clock=clock)
    print(f"mavform router listening on {', '.join(listen)}", flush=True)
    stop = threading.Event()
    try:
        start = clock.monotonic_s()
        while not stop.is_set() and (
            args.duration is None or clock.monotonic_s() - start < args.duration
        ):
            clock.sleep_s(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        session.close()
    return 0


def _cmd_bridge(args: argparse.Namespace, clock: HostClock = SYSTEM_CLOCK) -> int:
    """``mavform bridge``: runs until Ctrl-C or ``--duration``; a usage error is exit 2."""
    from mavform.supervision.bridge import (
        BridgeError,
        StatsReporter,
        VehicleSideBridge,
        open_bridge,
        parse_vehicle,
        run_bridge,
    )
    from mavlayer.keyfile import KeyFileError, load_key_file

    try:
        vehicles = [parse_vehicle(v) for v in args.vehicle]
        if bool(vehicles) == bool(args.udp):
            raise BridgeError("give either --vehicle SYSID=HOST:PORT ... or --udp HOST:PORT")
        key = load_key_file(args.signing_key_file) if args.signing_key_file else None
        reporter_interval_s = args.stats_interval_s
        connect = endpoints(args.connect) or (DEFAULT_ENDPOINT,)
        listen = endpoints(args.listen) or ()
        # A client reaches the other bridge through a router (see bus.connecting);
        # with --listen it is a peer that others can reach directly.
        mode = "peer" if listen else "client"
        cfg = BusConfig(mode=mode, listen=listen, connect=connect, config_file=args.zenoh_config)
        session = open_session(cfg, clock=clock)
        try:
            bridge = open_bridge(
                session,
                args.fleet,
                vehicles=vehicles,
                udp=args.udp,
                udp_out=args.udp_out,
                signing_key=key,
                signing_link_id=args.signing_link_id,
                clock=clock,
            )
            try:
                reporter = StatsReporter(bridge.stats, reporter_interval_s, clock=clock)
            except BridgeError:
                bridge.close()
                raise
            if isinstance(bridge, VehicleSideBridge):
                print(f"mavform bridge {args.fleet}: vehicles {bridge.ports}", flush=True)
            else:
                host, port = bridge.address
                print(f"mavform bridge {args.fleet}: udp on {host}:{port}", flush=True)
            if key is not None:
                side = "verifying tx" if vehicles else "signing client frames"
                log.info("signing on (%s), key %s", side, key.fingerprint)
            with contextlib.suppress(KeyboardInterrupt):
                run_bridge(bridge, reporter, args.duration, clock=clock)
        finally:
            session.close()
    except (BridgeError, KeyFileError) as exc:  # a usage error: one line, exit 2
        print(f"mavform bridge: error: {exc}", file=sys.stderr)
        return 2
    return 0


def _cmd_command(args: argparse.Namespace, clock: HostClock = SYSTEM_CLOCK) -> int:
    key = read_key_file(args.key_file) if args.key_file else None
    fields: dict[str, Any] = {"operator": args.operator}
    kind = args.action.replace("-", "_")
    if kind == "set_slot":
        fields.update(sysid=args.sysid, forward_m=args.forward_m, lateral_m=args.lateral_m)
    elif kind in ("inject_fault", "clear_fault"):
        fields.update(sysid=args.sysid, actuator=args.actuator)
        if kind == "inject_fault" and args.stuck_deg is not None:
            fields["stuck_deg"] = args.stuck_deg
    command = make_command(kind, args.fleet, clock.unix_s(), **fields)
    session = open_session(_connect_config(args), clock=clock)
    try:
        if not wait_connected(session, args.timeout, clock=clock):
            print(f"mavform command: no zenoh peer reachable at {args.connect}", file=sys.stderr)
            return 1
        result = send_command(session, command, key, args.timeout)
    finally:
        session.close()
    print(f"{result.status}: {result.detail}")
    return 0 if result.ok else 1


def _add_connect(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"zenoh endpoint of the manager or a router (default {DEFAULT_ENDPOINT})",
    )
    p.add_argument("--zenoh-config", metavar="FILE", help="zenoh JSON5 configuration file")


def add_subcommands(subparsers: Any) -> None:
    """Register ``watch``, ``router``, ``bridge`` and ``command`` on ``subparsers``."""
    w = subparsers.add_parser("watch", help="live terminal view of a fleet on the zenoh bus")
    w.add_argument("--fleet", default="*", help="fleet name (default: every fleet)")
    _add_connect(w)
    w.add_argument(
        "--refresh-hz", type=_refresh_hz, default=10.0, help="screen refresh rate (>= 5)"
    )
    w.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S s")
    w.add_argument("--once", action="store_true", help="print one frame when data arrives")
    w.add_argument(
        "--rows",
        type=int,
        default=24,
        help="vehicles per page; a bigger fleet shows a line per group, worst first (24)",
    )
    w.add_argument("--page", type=int, default=1, help="page shown first (1)")
    w.add_argument(
        "--page-s", type=float, default=5.0, help="turn the page every S s (0: never; 5)"
    )
    w.set_defaults(func=_cmd_watch)

    r = subparsers.add_parser("router", help="a zenoh session in router mode (multi-machine)")
    r.add_argument(
        "--listen", action="append", metavar="ENDPOINT", help=f"default {DEFAULT_ENDPOINT}"
    )
    r.add_argument("--connect", action="append", metavar="ENDPOINT", help="other routers")
    r.add_argument("--zenoh-config", metavar="FILE", help="zenoh JSON5 configuration file")
    r.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S s")
    r.set_defaults(func=_cmd_router)

    b = subparsers.add_parser("bridge", help="MAVLink over zenoh (vehicle side or far side)")
    b.add_argument("--fleet", required=True, help="fleet name")
    b.add_argument(
        "--vehicle",
        action="append",
        default=[],
        metavar="SYSID=HOST:PORT",
        help="vehicle side: a vehicle's MAVLink UDP endpoint (repeatable)",
    )
    b.add_argument(
        "--udp", metavar="HOST:PORT", help="far side: local UDP port offering all vehicles"
    )
    b.add_argument(
        "--udp-out",
        action="append",
        default=[],
        metavar="HOST:PORT",
        help="far side: also push frames to this UDP address (a GCS listening on 14550)",
    )
    _add_connect(b)
    b.add_argument("--listen", action="append", metavar="ENDPOINT", help="zenoh listen endpoint")
    b.add_argument(
        "--signing-key-file",
        metavar="FILE",
        help="MAVLink 2 signing key (64 hex, mode 600): the vehicle side drops unsigned, "
        "wrongly signed and replayed tx frames; the far side signs unsigned client frames",
    )
    b.add_argument(
        "--signing-link-id",
        type=int,
        default=0,
        metavar="N",
        help="far side: signing link id 0..255 (give each far-side bridge its own)",
    )
    b.add_argument(
        "--stats-interval-s",
        type=float,
        default=10.0,
        metavar="S",
        help="log the frame counters every S s (a WARNING when frames were refused)",
    )
    b.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S s")
    b.set_defaults(func=_cmd_bridge)

    c = subparsers.add_parser("command", help="send an operator command to a running manager")
    c.add_argument("--fleet", required=True, help="fleet name")
    _add_connect(c)
    c.add_argument("--key-file", help="the manager's command key (64 hex characters)")
    c.add_argument("--operator", default="", help="your name, for the log")
    c.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the answer")
    actions = c.add_subparsers(dest="action", required=True)
    s = actions.add_parser("set-slot", help="move a follower to a new slot")
    s.add_argument("sysid", type=int)
    s.add_argument("forward_m", type=float, help="d_f, metres (negative = behind)")
    s.add_argument("lateral_m", type=float, help="d_l, metres")
    for name in ("inject-fault", "clear-fault"):
        f = actions.add_parser(name, help=f"{name.replace('-', ' ')} on a vehicle")
        f.add_argument("sysid", type=int)
        f.add_argument("actuator", choices=ACTUATOR_NAMES)
        if name == "inject-fault":
            f.add_argument("stuck_deg", type=float, nargs="?", default=None)
    actions.add_parser("hold", help="every vehicle loiters")
    actions.add_parser("resume", help="back to formation flight")
    c.set_defaults(func=_cmd_command)


def dispatch(args: argparse.Namespace) -> int:
    """Run the subcommand chosen in ``args``; errors become one line and exit code 1."""
    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        return 0
    except (MavformError, BusError, BusSchemaError, CommandError, ValueError, OSError) as exc:
        print(f"mavform {getattr(args, 'command', '')}: error: {exc}", file=sys.stderr)
        return 1


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry point (``python -m mavform.cli.supervision``)."""
    parser = argparse.ArgumentParser(prog="mavform", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    add_subcommands(sub)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    return dispatch(args)


if __name__ == "__main__":
    sys.exit(main())
