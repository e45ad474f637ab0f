"""One tick's records: avoidance transitions as events, then the timeseries rows.

The manager hands each tick's controller output and states to a
:class:`TickRecorder` after the tick; in lockstep this happens right after
the next SYSTEM_TIME went out, while the participants step, so the rows are
formatted in time the manager would otherwise spend waiting. Row columns are
:class:`mavform.outputs.files.TimeseriesRow`'s, in order.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from collections.abc import Set as AbstractSet

from mavform.laws.controller import ControllerOutput
from mavform.laws.signals import VehicleState
from mavform.link.session import VehicleSession
from mavform.outputs.files import TimeseriesWriter

EventSink = Callable[[dict[str, object]], None]
"""Logs one event (the manager's: stamped with the tick's time, published on the bus)."""


class TickRecorder:
    """Avoidance start/end events and one timeseries row per vehicle and tick."""

    def __init__(
        self,
        timeseries: TimeseriesWriter,
        sessions: Mapping[int, VehicleSession],
        active_faults: Mapping[int, AbstractSet[str]],
        emit: EventSink,
    ) -> None:
        self._timeseries = timeseries
        self._sessions = sessions
        self._active_faults = active_faults
        self._emit = emit
        self._avoiding: dict[int, bool] = {}
        self._pending_rows: list[list[object]] = []
        """This tick's rows, values only; formatted by :meth:`write_rows`."""

    def record(
        self, now_s: float, output: ControllerOutput, states: Mapping[int, VehicleState]
    ) -> None:
        """The tick's avoidance transitions (events) and its rows (held for :meth:`write_rows`)."""
        for sid, diag in output.diagnostics.items():
            was = self._avoiding.get(sid, False)
            if diag.avoidance_active != was:
                self._avoiding[sid] = diag.avoidance_active
                self._emit(
                    {
                        "event": "avoidance_start" if diag.avoidance_active else "avoidance_end",
                        "sysid": sid,
                        "against": diag.against,
                        "closest_m": round(diag.closest_m, 3)
                        if math.isfinite(diag.closest_m)
                        else None,
                    }
                )
        self._log_rows(now_s, output, states)

    def _log_rows(
        self, now_s: float, output: ControllerOutput, states: Mapping[int, VehicleState]
    ) -> None:
        rows = self._pending_rows
        diagnostics = output.diagnostics
        commands = output.commands
        nan = math.nan
        for sid, link in self._sessions.items():
            state = states.get(sid)
            if state is None:
                continue
            diag = diagnostics.get(sid)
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
                int(diag is not None and diag.avoidance_active),
                "+".join(sorted(faults)) if faults else "",
                link.mode.name if link.mode is not None else "",
                int(link.armed),
                int(link.link_ok),
            )
            rows.append(head)

    def write_rows(self) -> None:
        """Format and buffer the rows held since the last call."""
        write = self._timeseries.write_values
        for values in self._pending_rows:
            write(values)
        self._pending_rows.clear()
