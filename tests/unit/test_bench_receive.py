"""tools/bench_receive.py: a tick's telemetry through the sessions gives every state."""

from __future__ import annotations

from tools.bench_receive import measure


def test_every_vehicle_has_a_state_after_a_tick_of_telemetry() -> None:
    result = measure(7, 2, 2)
    assert result["states"] == 7
    assert len(result["rounds_ms"]) == 2 and result["ms_per_tick"] > 0.0
