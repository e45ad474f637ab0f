"""One tick's records: avoidance transitions as events, then the timeseries rows.

The manager hands each tick's controller output and states to a
:class:`TickRecorder` after the tick; in lockstep this happens right after
the next SYSTEM_TIME went out, while the participants step, so the rows are
formatted in time the manager would otherwise spend waiting. Row columns are
:class:`mavform.outputs.files.TimeseriesRow`'s, in order: the contract's
columns, then, under the protected law, its look-ahead's (``cpa_m``,
``t_cpa_s``, ``filter_active``, ``against``). Under the protected law every
vehicle avoids, the leader included: its ``avoiding`` column and its
avoidance events come from the law's per-vehicle avoidance diagnostics.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from collections.abc import Set as AbstractSet

from mavform.laws.controller import ControllerOutput
from mavform.laws.signals import VehicleState
from mavform.link.session import VehicleSession
from mavform.outputs.files import PROTECTED_COLUMNS, TimeseriesWriter

EventSink = Callable[[dict[str, object]], None]
"""Logs one event (the manager's: stamped with the tick's time, published on the bus)."""


class TickRecorder:
    """Avoidance start/end events and one timeseries row per vehicle and tick.

    With ``every_ticks`` k > 1 rows are kept for ticks 0, k, 2k, ... only (a
    lower CSV rate for big fleets); avoidance events still come from every tick.
    """

    def __init__(
        self,
        timeseries: TimeseriesWriter,
        sessions: Mapping[int, VehicleSession],
        active_faults: Mapping[int, AbstractSet[str]],
        emit: EventSink,
        *,
        every_ticks: int = 1,
    ) -> None:
        self._timeseries = timeseries
        self._every_ticks = max(1, every_ticks)
        """Rows of one tick in this many (``--timeseries-rate-hz``); events every tick."""
        self._tick = 0
        self._sessions = sessions
        self._active_faults = active_faults
        self._emit = emit
        self._avoiding: dict[int, bool] = {}
        self._lookahead = timeseries.columns == PROTECTED_COLUMNS
        """Whether the rows carry the protected law's look-ahead columns."""
        self._pending_rows: list[list[object]] = []
        """This tick's rows, values only; formatted by :meth:`write_rows`."""

    def record(
        self, now_s: float, output: ControllerOutput, states: Mapping[int, VehicleState]
    ) -> None:
        """The tick's avoidance transitions (events) and its rows (held for :meth:`write_rows`)."""
        avoidance = output.avoidance
        for sid, diag in output.diagnostics.items():
            av = avoidance.get(sid)
            active = av.active if av is not None else diag.avoidance_active
            self._transition(sid, active, diag.against, diag.closest_m)
        for sid, av in avoidance.items():
            if sid not in output.diagnostics:  # the leader (protected law: it avoids too)
                self._transition(sid, av.active, av.against, av.closest_m)
        tick = self._tick
        self._tick = tick + 1
        if tick % self._every_ticks == 0:
            self._log_rows(now_s, output, states)

    def _transition(self, sid: int, active: bool, against: str | None, closest_m: float) -> None:
        was = self._avoiding.get(sid, False)
        if active != was:
            self._avoiding[sid] = active
            self._emit(
                {
                    "event": "avoidance_start" if active else "avoidance_end",
                    "sysid": sid,
                    "against": against,
                    "closest_m": round(closest_m, 3) if math.isfinite(closest_m) else None,
                }
            )

    def _log_rows(
        self, now_s: float, output: ControllerOutput, states: Mapping[int, VehicleState]
    ) -> None:
        rows = self._pending_rows
        diagnostics = output.diagnostics
        commands = output.commands
        avoidance = output.avoidance
        lookahead = self._lookahead
        nan = math.nan
        for sid, link in self._sessions.items():
            state = states.get(sid)
            if state is None:
                continue
            diag = diagnostics.get(sid)
            av = avoidance.get(sid)
            cmd = commands.get(sid)
            faults = self._active_faults.get(sid)
            head: list[object] = [
                now_s,
                sid,
                "leader" if diag is None else "follower",
                state.north_m,
                state.east_m,
                state.down_m,
                state.heading_rad,
                state.speed_mps,
                state.bank_rad,
                state.turn_rate_rps,
            ]
            if diag is None:
                head += (None, None, None, None, None, None)
            else:
                head += (
                    diag.e_f_m,
                    diag.e_l_m,
                    diag.v_star_mps,
                    diag.omega_star_rps,
                    diag.v_v_mps,
                    diag.omega_v_rps,
                )
            head += (
                cmd.speed_mps if cmd is not None else nan,
                cmd.turn_rate_rps if cmd is not None else nan,
                int(av.active if av is not None else diag is not None and diag.avoidance_active),
                "+".join(sorted(faults)) if faults else "",
                link.mode.name if link.mode is not None else "",
                int(link.armed),
                int(link.link_ok),
            )
            if lookahead:
                if av is None:
                    head += (None, None, None, "")
                else:
                    head += (
                        av.cpa_m if math.isfinite(av.cpa_m) else None,
                        av.t_cpa_s if math.isfinite(av.t_cpa_s) else None,
                        int(av.filter_active),
                        av.against or "",
                    )
            rows.append(head)

    def write_rows(self) -> None:
        """Hand the rows held since the last call to the writer (formatted, or sent)."""
        self._timeseries.write_rows(self._pending_rows)
        self._pending_rows.clear()
