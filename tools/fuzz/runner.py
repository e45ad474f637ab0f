"""Drive targets with generated inputs and count what went wrong.

After each input: no exception escapes (a *crash*), the target's invariants
hold (an *invariant failure*: the run of that target stops there, since its
state is broken from then on), and the input returns within the watchdog
(a *hang*). The watchdog (SIGALRM, main thread on POSIX) is a bounded
deadline for a real hang, far above what any input needs (the slowest of
100,000 inputs took 24 ms on a loaded 2-core machine); it is not a speed
claim. Whether one datagram can make a target do unbounded work is checked
by the targets themselves in simulation time (their clock may move at most
``LOCKSTEP_MAX_JUMP_MS`` per input), which no scheduling stall can fake.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
import traceback
from collections.abc import Iterator
from dataclasses import dataclass, field, replace

from mavlayer.clock import wall_s
from tools.fuzz.generator import Generator
from tools.fuzz.targets import TARGET_FACTORIES, TargetUnavailableError

WATCHDOG_S = 10.0
"""Per-input deadline: an input still running after this is a hang."""
MAX_HANGS = 5
"""A target that hangs this often is stopped (each hang costs the watchdog's time)."""
MAX_FAILURES_KEPT = 5
"""Failing inputs kept (hex) per target for the report."""
CLOCK_PROBE_TARGETS = ("vehicle", "traffic")
"""Lockstep participants: they also get the hostile-clock probe."""
CLOCK_PROBE_COUNT = 10
"""Inputs of the hostile-clock probe."""


class FuzzTimeoutError(Exception):
    """One input ran longer than the watchdog."""


@dataclass
class TargetReport:
    """What one target went through."""

    target: str
    """Target name (``<name>:clock`` for the hostile-clock probe)."""
    inputs: int = 0
    """Inputs fed."""
    accepted: int = 0
    """Inputs of which the target used at least one message."""
    rejected: int = 0
    """The target's own count of refused input."""
    crashes: int = 0
    """Inputs that raised."""
    hangs: int = 0
    """Inputs that ran past the watchdog."""
    invariant_failures: int = 0
    """Broken invariants (at most one: the target's run stops there)."""
    wall_s: float = 0.0
    """Wall time of the whole target run, s (reported, never asserted)."""
    inputs_per_s: float = 0.0
    """Throughput, inputs per wall second (reported, never asserted)."""
    slowest_input_ms: float = 0.0
    """Slowest single input, wall ms (reported, never asserted)."""
    stopped: str = ""
    """Why the run of this target stopped early, if it did."""
    categories: dict[str, int] = field(default_factory=dict)
    """Inputs by generator category."""
    failures: list[dict[str, str]] = field(default_factory=list)
    """The first failing inputs: index, category, input (hex), what went wrong."""

    @property
    def ok(self) -> bool:
        """Nothing crashed, hung or broke an invariant."""
        return self.crashes == 0 and self.hangs == 0 and self.invariant_failures == 0


def _on_alarm(_signum: int, _frame: object) -> None:
    raise FuzzTimeoutError


@contextlib.contextmanager
def _watchdog_installed() -> Iterator[bool]:
    """SIGALRM-based per-input watchdog (main thread on POSIX only)."""
    usable = hasattr(signal, "setitimer") and threading.current_thread() is threading.main_thread()
    if not usable:
        yield False
        return
    # Keep an outer timer (pytest-timeout uses SIGALRM too) and give it back after.
    outer_delay_s, _ = signal.getitimer(signal.ITIMER_REAL)
    started_s = wall_s()
    old = signal.signal(signal.SIGALRM, _on_alarm)
    try:
        yield True
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, old)
        if outer_delay_s > 0.0:
            left_s = max(outer_delay_s - (wall_s() - started_s), 1e-3)
            signal.setitimer(signal.ITIMER_REAL, left_s)


def run_target(
    name: str,
    count: int,
    seed: int,
    *,
    check_every: int = 1,
    watchdog_s: float = WATCHDOG_S,
    max_hangs: int = MAX_HANGS,
    clock_probe: bool = False,
) -> TargetReport:
    """Feed ``count`` generated inputs to target ``name``.

    ``clock_probe``: only lockstep SYSTEM_TIME(0, T) with T far ahead, from
    any sender, signed or not (does one datagram freeze the target?).
    Raises :class:`TargetUnavailableError` when the target's code is missing.
    """
    target = TARGET_FACTORIES[name]()
    stream = sorted(TARGET_FACTORIES).index(name)
    report = TargetReport(target=name + (":clock" if clock_probe else ""))
    base_ts = int(getattr(target, "base_timestamp", 1))
    profile = target.profile
    if clock_probe:
        profile = replace(profile, templates=("system_time",), clock_jumps=True)
    gen = Generator(seed, stream, profile, base_ts)
    logging.disable(logging.CRITICAL)  # the targets log every rejection at debug/info
    start = wall_s()
    try:
        with _watchdog_installed() as watchdog:
            for index in range(count):
                category, data = gen.next()
                report.categories[category] = report.categories.get(category, 0) + 1
                t0 = wall_s()
                problem: str | None = None
                try:
                    if watchdog:
                        signal.setitimer(signal.ITIMER_REAL, watchdog_s)
                    accepted = target.feed(data)
                    if watchdog:
                        signal.setitimer(signal.ITIMER_REAL, 0.0)
                    report.accepted += int(bool(accepted))
                    problem = target.check() if index % check_every == 0 else None
                except FuzzTimeoutError:
                    report.hangs += 1
                    _keep(report, index, category, data, f"hang > {watchdog_s} s")
                    if report.hangs >= max_hangs:
                        report.stopped = f"stopped after {max_hangs} hangs"
                        break
                    continue
                except Exception as exc:
                    if watchdog:
                        signal.setitimer(signal.ITIMER_REAL, 0.0)
                    report.crashes += 1
                    tb = traceback.format_exception_only(type(exc), exc)[-1].strip()
                    _keep(report, index, category, data, tb)
                    continue
                finally:
                    report.inputs += 1
                    report.slowest_input_ms = max(report.slowest_input_ms, (wall_s() - t0) * 1e3)
                if problem:
                    report.invariant_failures += 1
                    _keep(report, index, category, data, problem)
                    report.stopped = "stopped at the first invariant failure"
                    break  # state is broken from here on; later inputs prove nothing
            final = target.check()
            if final and report.invariant_failures == 0:
                report.invariant_failures += 1
                _keep(report, count, "final", b"", final)
    finally:
        report.rejected = target.rejected()
        target.close()
        logging.disable(logging.NOTSET)
    report.wall_s = wall_s() - start
    report.inputs_per_s = report.inputs / report.wall_s if report.wall_s > 0 else 0.0
    return report


def _keep(report: TargetReport, index: int, category: str, data: bytes, what: str) -> None:
    if len(report.failures) < MAX_FAILURES_KEPT:
        report.failures.append(
            {"index": str(index), "category": category, "input_hex": data[:512].hex(), "what": what}
        )


def run_all(names: list[str], count: int, seed: int) -> tuple[list[TargetReport], dict[str, str]]:
    """Run several targets; returns the reports and the missing targets with the reason.

    Lockstep participants also get a short hostile-clock probe (``<name>:clock``).
    A missing target is a failed run (the command line exits 1), never a skip.
    """
    reports: list[TargetReport] = []
    missing: dict[str, str] = {}
    for name in names:
        try:
            reports.append(run_target(name, count, seed))
            if name in CLOCK_PROBE_TARGETS:
                reports.append(run_target(name, CLOCK_PROBE_COUNT, seed, clock_probe=True))
        except TargetUnavailableError as exc:
            missing[name] = str(exc)
    return reports, missing
