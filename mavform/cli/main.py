"""Command line of the formation manager (``mavform``): run, demo, and supervision tools.

``mavform run SCENARIO`` flies one scenario end to end; ``mavform demo`` runs
the paper's two scenarios and compares our figures with the paper's.
``campaign`` (:mod:`mavform.cli.campaign`) runs a Monte-Carlo campaign on Dask;
``watch``, ``router``, ``bridge`` and ``command`` come from
:mod:`mavform.cli.supervision`. Bad input gives one line on stderr and exit code 2.

``run`` and ``demo`` publish on the zenoh bus by default (a peer listening
on ``tcp/127.0.0.1:7447``, loopback only). When that default port is taken
(another run), the run listens on a free loopback port instead and says
which on stderr (with the ``mavform watch`` line to see it); an explicit
``--zenoh-listen/--zenoh-connect/--zenoh-config`` that cannot be opened is
an error. ``--no-bus`` switches publishing off.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from pathlib import Path
from typing import Any

from mavform import __version__
from mavform.cli import campaign as campaign_cli
from mavform.cli import scenario as scenario_cli
from mavform.cli import supervision as supervision_cli
from mavform.cli import web as web_cli
from mavform.cli.terminate import interrupted, raise_on_sigterm
from mavform.laws.avoidance import AVOIDANCE_LAWS
from mavform.running.options import RunOptions, SysidListError, TlogChoice, parse_sysids
from mavlayer.errors import MavformError
from mavlayer.exiting import exit_now
from mavlayer.profile import AUTOPILOT_DIALECTS


class _Parser(argparse.ArgumentParser):
    """argparse with exit code 2 and one line for bad flags (no usage dump)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        sys.exit(2)


def _add_bus_arguments(p: argparse.ArgumentParser) -> None:
    """The zenoh publishing flags of ``run`` and ``demo``."""
    g = p.add_argument_group("zenoh bus")
    g.add_argument("--no-bus", action="store_true", help="do not publish on zenoh")
    g.add_argument(
        "--zenoh-listen",
        action="append",
        metavar="ENDPOINT",
        help="zenoh endpoint to listen on (default tcp/127.0.0.1:7447; repeatable)",
    )
    g.add_argument(
        "--zenoh-connect",
        action="append",
        metavar="ENDPOINT",
        help="zenoh endpoint to connect to, e.g. a router (repeatable)",
    )
    g.add_argument("--zenoh-config", metavar="FILE", help="zenoh JSON5 configuration file")
    g.add_argument("--bus-rate-hz", type=float, default=10.0, help="state/formation rate, Hz")
    g.add_argument(
        "--command-key-file",
        metavar="FILE",
        help="operator command key (64 hex characters, mode 600): commands need its HMAC",
    )
    g.add_argument(
        "--bus-wait-s",
        type=float,
        default=0.0,
        metavar="S",
        help="wait up to S seconds for a subscriber before starting",
    )


def _add_reliability_arguments(p: argparse.ArgumentParser) -> None:
    """Link impairment, outages, signing and crash-recovery flags of ``run``."""
    from mavform.link.impairment import add_impairment_arguments, add_outage_argument

    g = p.add_argument_group("links and crashes")
    add_impairment_arguments(g)  # type: ignore[arg-type]
    add_outage_argument(g)  # type: ignore[arg-type]
    g.add_argument(
        "--signing-key-file",
        type=Path,
        default=None,
        metavar="FILE",
        help="MAVLink 2 signing key (64 hex characters, mode 600) for vehicles and manager",
    )
    g.add_argument(
        "--respawn-lost",
        action="store_true",
        help="restart a vehicle whose process died, once lost, at its dead-reckoned state",
    )
    g.add_argument(
        "--attach",
        action="append",
        default=[],
        metavar="SYSID=HOST:PORT",
        help="fly vehicles that already run (a restarted manager; needs --realtime; repeatable)",
    )
    g.add_argument(
        "--orphan-timeout-s",
        type=float,
        default=30.0,
        metavar="S",
        help="vehicles exit after S s of wall time without this manager (0: never)",
    )


def _add_link_arguments(p: argparse.ArgumentParser) -> None:
    """Vehicles reached by connection strings, and the fleet's GCS port, of ``run``."""
    g = p.add_argument_group("vehicle links and GCS")
    g.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="SYSID=URL",
        help="reach a running vehicle at URL instead of starting it: udpout://H:P, udpin://H:P, "
        "tcpout://H:P (ArduPilot SITL), tcpin://H:P, serial:///dev/ttyX:BAUD (repeatable)",
    )
    g.add_argument(
        "--ardupilot-sitl",
        type=Path,
        default=None,
        metavar="PATH",
        help="fly every UAV as a real ArduPlane SITL instance of this binary (plane.parm "
        "beside it): take-off, GUIDED, then the formation on the vehicles' own clocks",
    )
    g.add_argument(
        "--speedup",
        type=float,
        default=1.0,
        help="ArduPlane SITL speedup while the formation flies (default 1)",
    )
    g.add_argument(
        "--preflight-speedup",
        type=float,
        default=10.0,
        help="ArduPlane SITL speedup during take-off and positioning (default 10)",
    )
    g.add_argument(
        "--gcs-out",
        action="append",
        default=[],
        metavar="HOST:PORT",
        help="one GCS port for the fleet: forward every vehicle there, route what the GCS "
        "sends to the vehicle it addresses (QGroundControl/MAVProxy on 14550; repeatable)",
    )
    g.add_argument(
        "--allow-remote",
        action="store_true",
        help="allow --connect/--gcs-out addresses other than loopback",
    )


def _filter_factory(args: argparse.Namespace, seed: int) -> Any | None:
    """The impairment filter factory of the ``--link-*`` flags (None: perfect links)."""
    from mavform.link.impairment import config_from_arguments, make_filter_factory

    config = config_from_arguments(args)
    outages = list(args.link_outage)
    if config.is_perfect and not outages:
        return None
    return make_filter_factory(config, seed=seed, outages=outages)


class _BusFlagError(MavformError):
    """The bus flags are bad (one line for the user)."""


def _open_bus(args: argparse.Namespace, fleet: str) -> Any | None:
    """The run's :class:`~mavform.supervision.bus.FleetBus`; None: ``--no-bus`` or port taken."""
    if args.no_bus:
        return None
    from mavform.supervision.bus import (
        DEFAULT_ENDPOINT,
        BusConfig,
        BusError,
        config_file_exists,
        endpoints,
        open_fleet_bus,
    )
    from mavform.supervision.commands import CommandError, read_key_file
    from mavform.supervision.schema import BusSchemaError, check_fleet_name

    if not args.bus_rate_hz > 0.0:
        raise _BusFlagError("--bus-rate-hz must be positive")
    explicit = bool(args.zenoh_listen or args.zenoh_connect or args.zenoh_config)
    try:
        check_fleet_name(fleet)
        key = read_key_file(args.command_key_file) if args.command_key_file else None
        cfg = BusConfig(
            listen=endpoints(args.zenoh_listen),
            connect=endpoints(args.zenoh_connect) or (),
            config_file=config_file_exists(args.zenoh_config),
            publish_rate_hz=args.bus_rate_hz,
            command_key=key,
            lossless=bool(getattr(args, "lockstep", True)),
        )
    except (BusError, BusSchemaError, CommandError, ValueError) as exc:
        raise _BusFlagError(str(exc)) from exc
    try:
        # The default port taken (another run): a free loopback port instead, said below.
        bus = open_fleet_bus(fleet, cfg, fallback=not explicit)
    except BusError as exc:
        raise _BusFlagError(str(exc)) from exc
    if bus.config.admin_space:
        where = ", ".join(bus.endpoints)
        sys.stderr.write(
            f"mavform: {DEFAULT_ENDPOINT} is taken (another run?); fleet {fleet} listens on "
            f"zenoh {where} instead: mavform watch --fleet {fleet} --connect {where}\n"
        )
    elif cfg.listen is None:
        where = DEFAULT_ENDPOINT if cfg.config_file is None else cfg.config_file
    else:
        where = ", ".join(cfg.listen + cfg.connect)
    auth = "HMAC-authenticated commands" if key is not None else "unauthenticated commands"
    sys.stderr.write(f"mavform: fleet {fleet} on zenoh {where} ({auth})\n")
    return bus


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``mavform`` and its subcommands."""
    parser = _Parser(prog="mavform", description=__doc__.split("\n")[0])
    parser.add_argument("--version", action="version", version=f"mavform {__version__}")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser)

    run = sub.add_parser("run", help="fly one scenario end to end")
    run.add_argument("scenario", help="SCENARIO.toml or a bundled name (paper-s1, ...)")
    run.add_argument("--out", type=Path, default=None, help="output directory")
    clock = run.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", dest="lockstep", action="store_true", default=True)
    clock.add_argument("--realtime", dest="lockstep", action="store_false")
    run.add_argument("--no-avoidance", action="store_true", help="outer loop without eq 9-13")
    run.add_argument(
        "--avoidance-law",
        choices=AVOIDANCE_LAWS,
        default=None,
        help="protected (every UAV, look-ahead; the default) or paper (eq 9-13 alone, "
        "followers only); default: the scenario's [avoidance] law",
    )
    run.add_argument("--no-ftc", action="store_true", help="fixed-gain inner loop (no MRAC)")
    run.add_argument("--profile", choices=("velocity", "attitude"), default="velocity")
    run.add_argument(
        "--airframe",
        default=None,
        metavar="NAME",
        help="fly every vehicle on this airframe: linear (the paper's) or jsbsim:MODEL",
    )
    run.add_argument(
        "--autopilot",
        choices=AUTOPILOT_DIALECTS,
        default=None,
        help="dialect of every vehicle: px4 (OFFBOARD; the default) or ardupilot (ArduPlane "
        "GUIDED); default: each vehicle's autopilot in the scenario",
    )
    run.add_argument("--force", action="store_true", help="overwrite a non-empty --out")
    run.add_argument("--duration-s", type=float, default=None, help=argparse.SUPPRESS)
    run.add_argument("--no-plots", action="store_true", help=argparse.SUPPRESS)
    run.add_argument("--fleet", default=None, help="zenoh fleet name (default: scenario name)")
    run.add_argument(
        "--vehicles-per-process",
        type=int,
        default=None,
        metavar="K",
        help="UAVs hosted per sim-vehicle process (1: one process each; 0: all in one; "
        "default: chosen from the fleet size and the cores, and stated)",
    )
    tlogs = run.add_mutually_exclusive_group()
    tlogs.add_argument(
        "--no-tlogs", action="store_true", help="write no vehicle-<sysid>.tlog files"
    )
    tlogs.add_argument(
        "--tlogs",
        metavar="SYSIDS",
        default=None,
        help="write vehicle-<sysid>.tlog for these vehicles only: sysids and ranges, e.g. "
        "1,2,10-20 (default: every vehicle)",
    )
    run.add_argument(
        "--pipeline",
        action="store_true",
        help="lockstep: run the law while the vehicles step; the setpoints are flown one "
        "tick later (one tick of uplink delay; docs/lockstep.md)",
    )
    run.add_argument(
        "--lockstep-spin",
        choices=("auto", "on", "off"),
        default="auto",
        help="lockstep: the manager and the hosts spin before blocking while they wait for "
        "each other, while the machine has a core free: auto (default) when the run's "
        "processes fit the cores, on, or off (docs/lockstep.md)",
    )
    run.add_argument(
        "--no-host-channel",
        action="store_true",
        help="lockstep: step each hosted UAV over its own socket, not one datagram a tick per "
        "host (the same bytes; for comparison)",
    )
    run.add_argument(
        "--timeseries-rate-hz",
        type=float,
        default=None,
        metavar="HZ",
        help="rows per second in timeseries.csv (default: every tick); metrics.json and "
        "the plots are computed from these rows",
    )
    run.add_argument(
        "--rows-process",
        choices=("auto", "yes", "no"),
        default="auto",
        help="format timeseries.csv's rows in a child process (auto: from 100 UAVs; the same "
        "bytes; docs/scale.md)",
    )
    _add_bus_arguments(run)
    _add_reliability_arguments(run)
    _add_link_arguments(run)

    demo = sub.add_parser("demo", help="the paper's two scenarios, compared with the paper")
    demo.add_argument("--runs", type=Path, default=Path("runs"), help="parent of the run dirs")
    _add_bus_arguments(demo)

    campaign_cli.add_subcommand(sub)
    scenario_cli.add_subcommand(sub)
    supervision_cli.add_subcommands(sub)
    web_cli.add_subcommand(sub)
    return parser


def _fail(message: str) -> int:
    sys.stderr.write(f"mavform: error: {message}\n")
    return 2


def tlog_choice(args: argparse.Namespace) -> TlogChoice:
    """``--no-tlogs`` / ``--tlogs SYSIDS`` as :data:`~mavform.running.options.TlogChoice`;
    :class:`SysidListError` for a ``--tlogs`` that is not sysids (:func:`_run` says it)."""
    if args.no_tlogs:
        return False
    if args.tlogs is None:
        return True
    return parse_sysids(args.tlogs)


def run_options(
    args: argparse.Namespace,
    attach: tuple[tuple[int, tuple[str, int]], ...] | None = None,
    connect: tuple[tuple[int, str], ...] = (),
    gcs_out: tuple[tuple[str, int], ...] = (),
) -> RunOptions:
    """The :class:`~mavform.running.options.RunOptions` of ``mavform run``'s flags."""
    orphan = args.orphan_timeout_s
    return RunOptions(
        lockstep=args.lockstep,
        avoidance=not args.no_avoidance,
        avoidance_law=args.avoidance_law,
        ftc=not args.no_ftc,
        profile=args.profile,
        force=args.force,
        duration_s=args.duration_s,
        make_plots=not args.no_plots,
        publish_hz=args.bus_rate_hz,
        bus_wait_s=args.bus_wait_s,
        signing_key_file=args.signing_key_file,
        orphan_timeout_s=orphan if orphan > 0.0 else None,
        respawn_lost=args.respawn_lost,
        attach=attach,
        vehicles_per_process=args.vehicles_per_process,
        host_channel=not args.no_host_channel,
        pipeline=args.pipeline,
        lockstep_spin=args.lockstep_spin,
        tlogs=tlog_choice(args),
        timeseries_rate_hz=args.timeseries_rate_hz,
        rows_process={"auto": None, "yes": True, "no": False}[args.rows_process],
        airframe=args.airframe,
        autopilot=args.autopilot,
        connect=connect,
        gcs_out=gcs_out,
        allow_remote=args.allow_remote,
        ardupilot_sitl=args.ardupilot_sitl,
        sitl_speedup=args.speedup,
        sitl_preflight_speedup=args.preflight_speedup,
    )


def _run(args: argparse.Namespace) -> int:
    from mavform.laws.interface import LawError, load_law_class
    from mavform.outputs.files import OutputError
    from mavform.running.runner import RunError, default_out_dir, run_scenario
    from mavform.scenario.loader import ScenarioError, load_scenario

    try:
        scenario = load_scenario(args.scenario)
        if not scenario.law.is_paper:
            load_law_class(scenario.law.class_path)  # a user's law: refused before any process
    except (ScenarioError, LawError) as exc:
        return _fail(str(exc))
    if args.duration_s is not None and args.duration_s <= 0.0:
        return _fail("--duration-s must be positive")
    if args.airframe is not None:
        try:
            scenario.with_airframe(args.airframe)
        except ScenarioError as exc:
            return _fail(f"--airframe: {exc}")
    from mavform.link.impairment import ImpairmentError
    from mavform.running.runner import parse_attach, parse_connect, parse_gcs_out

    try:
        filter_factory = _filter_factory(args, scenario.info.seed)
        attach = tuple(parse_attach(a) for a in args.attach) if args.attach else None
        connect = tuple(parse_connect(c) for c in args.connect)
        gcs_out = tuple(parse_gcs_out(g) for g in args.gcs_out)
    except (ImpairmentError, RunError) as exc:
        return _fail(str(exc))
    unknown = sorted({o.sysid for o in args.link_outage} - set(scenario.sysids))
    if unknown:
        return _fail(f"--link-outage: no vehicle {unknown} in {scenario.name}")
    if not args.orphan_timeout_s >= 0.0:
        return _fail("--orphan-timeout-s must be >= 0")
    per_process = args.vehicles_per_process
    if per_process is not None and per_process < 0:
        return _fail("--vehicles-per-process must be >= 0 (0: all in one process)")
    if (
        args.respawn_lost
        and per_process is not None
        and per_process != 1
        and len(scenario.sysids) > 1
    ):
        return _fail("--respawn-lost needs --vehicles-per-process 1 (one process per vehicle)")
    if args.pipeline and not args.lockstep:
        return _fail("--pipeline is for lockstep runs (the wall clock has its own link delay)")
    if args.lockstep_spin == "on" and not args.lockstep:
        return _fail("--lockstep-spin is for lockstep runs (real time waits on the wall clock)")
    try:
        tlogs = tlog_choice(args)
    except SysidListError as exc:
        return _fail(f"--tlogs: {exc}")
    missing = sorted(tlogs - set(scenario.sysids)) if isinstance(tlogs, frozenset) else []
    if missing:
        return _fail(f"--tlogs: no vehicle {missing} in {scenario.name}")
    rate = args.timeseries_rate_hz
    if rate is not None and not (rate > 0.0 and math.isfinite(rate)):
        return _fail("--timeseries-rate-hz must be a positive number")
    out_dir = args.out if args.out is not None else default_out_dir(scenario.name)
    from mavform.supervision.schema import fleet_from_scenario_name

    try:
        bus = _open_bus(args, args.fleet or fleet_from_scenario_name(scenario.name))
    except _BusFlagError as exc:
        return _fail(str(exc))
    options = run_options(args, attach, connect, gcs_out)
    try:
        metrics = run_scenario(
            scenario,
            out_dir,
            options,
            announce=_say,
            bus=bus,
            filter_factory=filter_factory,
        )
    except (RunError, LawError, OutputError) as exc:
        return _fail(str(exc))
    except KeyboardInterrupt as exc:
        what, code = interrupted(exc)
        sys.stderr.write(f"mavform: {what}; every process stopped\n")
        return code
    finally:
        if bus is not None:
            bus.close()
    _say_if_behind(metrics.get("ticks", {}))
    sep = metrics["min_separation_m"]
    flight = metrics.get("timing_s", {}).get("flight")
    loop = f", flight loop {flight:.2f} s" if flight else ""
    print(
        f"{scenario.name}: {metrics['duration_s']:.1f} s simulated in {metrics['wall_s']:.2f} s "
        f"({metrics['realtime_factor']:.0f}x{loop}), min separation uav-uav "
        f"{sep['uav_uav']:.1f} m -> {out_dir}"
    )
    return 0


def _say(line: str) -> None:
    sys.stderr.write(f"mavform: {line}\n")


LATE_SHARE_SAID = 0.05
"""A real-time run with more of its ticks late than this (or any skipped) says so."""


def _say_if_behind(ticks: dict[str, Any]) -> None:
    """One line when a real-time run could not keep up (metrics.json ``ticks``)."""
    skipped = int(ticks.get("skipped_ticks") or 0)
    late = int(ticks.get("late_ticks") or 0)
    flown = int(ticks.get("count") or 0)
    if ticks.get("what") != "tick lateness" or (
        skipped == 0 and late <= LATE_SHARE_SAID * max(1, flown)
    ):
        return
    _say(
        f"fell behind real time: {skipped} of {skipped + flown} ticks skipped, {late} of "
        f"the {flown} flown more than 50 ms late (lateness p50 {ticks.get('p50_ms')} ms); "
        "this machine did not carry this fleet in real time (docs/scale.md)"
    )


def _demo(args: argparse.Namespace) -> int:
    from mavform.running.demo import format_law_table, format_table, run_demo
    from mavform.running.runner import RunError, run_scenario
    from mavform.scenario.loader import Scenario

    def fly(scenario: Scenario, out: Path) -> dict[str, Any]:
        bus = _open_bus(args, scenario.name)
        options = RunOptions(publish_hz=args.bus_rate_hz, bus_wait_s=args.bus_wait_s)
        try:
            return run_scenario(scenario, out, options, bus=bus)
        finally:
            if bus is not None:
                bus.close()

    try:
        result = run_demo(args.runs, run=fly)
    except (_BusFlagError, RunError) as exc:
        return _fail(str(exc))
    except KeyboardInterrupt as exc:
        what, code = interrupted(exc)
        sys.stderr.write(f"mavform: {what}; every process stopped\n")
        return code
    print(format_table(result.rows))
    print("\nThe paper's law alone beside the default (in-process):")
    print(format_law_table(result.laws))
    print("runs: " + " ".join(str(p) for p in result.run_dirs.values()))
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the process exit code."""
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["traffic"]:
        # The traffic source the runner starts (python -m sim_vehicle.traffic); not
        # listed in the help, its own parser reads its arguments.
        from sim_vehicle import traffic

        return traffic.main(argv[1:])
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    # SIGTERM stops every command as Ctrl-C does: run and demo stop every process they started
    # and campaign cancels its runs, what is logged kept (exit 143); web, watch, router, bridge
    # and command close their bus session and end as on Ctrl-C (exit 0, as uvicorn does).
    raise_on_sigterm()
    if args.command in ("run", "demo"):
        try:
            return _run(args) if args.command == "run" else _demo(args)
        except KeyboardInterrupt as exc:  # before anything was started
            what, code = interrupted(exc)
            sys.stderr.write(f"mavform: {what}\n")
            return code
    if getattr(args, "func", None) is not None:
        # watch, router, bridge, command, campaign: their errors are one line and exit 1
        return supervision_cli.dispatch(args)
    return _fail(f"unknown command {args.command}")


FAST_EXIT_COMMANDS = ("run", "demo", "traffic")
"""Commands whose program ends with :func:`mavlayer.exiting.exit_now`: everything they
open they close themselves (outputs, bus, vehicle processes). The others (campaign, web,
watch, ...) hold libraries' worker processes and threads, and exit normally."""


def console() -> None:
    """The ``mavform`` program: :func:`main`, then the exit (:data:`FAST_EXIT_COMMANDS`)."""
    code = main()
    if sys.argv[1:2] and sys.argv[1] in FAST_EXIT_COMMANDS:
        exit_now(code)
    sys.exit(code)


if __name__ == "__main__":
    console()
