"""Fuzz target: the vehicle's ``VehicleHost.handle_datagram`` (sim_vehicle/endpoint/host.py).

As ``run_lockstep`` does, a datagram that holds a lockstep step request is
followed by ``finish_lockstep``. Two hosts take the inputs alternately: one
verifies signatures (FUZZ_KEY, unsigned HEARTBEAT allowed, as the vehicle's
signing does) and one does not. Each input also moves time one inner step,
so the vehicles keep flying. Besides finite and bounded state, one input
may move a host's clock by at most ``LOCKSTEP_MAX_JUMP_MS`` plus that step:
a forged step request hours ahead would otherwise compute hours of physics
(a hang, counted in simulation time rather than guessed from the wall clock).
"""

from __future__ import annotations

import math

import numpy as np

from mavlayer.clock import LOCKSTEP_MAX_JUMP_MS
from mavlayer.codec import MavlinkCodec
from sim_vehicle.dynamics.fleet import Fleet, InitialState, VehicleConfig
from sim_vehicle.endpoint.host import VehicleHost, VehicleIdentity
from sim_vehicle.endpoint.params import ParamTable
from tools.fuzz.frames import FUZZ_KEY, GCS_COMPID, GCS_SYSID, VEHICLE_SYSID
from tools.fuzz.templates import VEHICLE_TEMPLATES, Profile

MAX_AIRSPEED_MPS = 100.0
"""An airspeed at or above this (ten times trim) means the state ran away."""


class VehicleTarget:
    """Two ``VehicleHost``s (signing on and off), each stepped one inner step per input."""

    base_timestamp = 1

    def __init__(self) -> None:
        names = tuple(ParamTable().names)
        self.profile = Profile(VEHICLE_SYSID, GCS_SYSID, GCS_COMPID, VEHICLE_TEMPLATES, names)
        self.hosts: list[VehicleHost] = []
        for signed in (True, False):
            fleet = Fleet(VehicleConfig(), [InitialState()])
            codec = MavlinkCodec(VEHICLE_SYSID, 1, timestamp_fn=lambda: 0)
            if signed:
                codec.setup_signing(FUZZ_KEY, allow_unsigned_callback=lambda msgid: msgid == 0)
            ident = VehicleIdentity(VEHICLE_SYSID, 47.397742, 8.545594, 488.0)
            cfg = fleet.config
            self.hosts.append(
                VehicleHost(
                    fleet,
                    [ident],
                    codecs=[codec],
                    # the bounds sim-vehicle's CLI passes
                    speed_bounds_mps=(
                        cfg.min_speed_factor * cfg.trim_speed_mps,
                        cfg.max_speed_factor * cfg.trim_speed_mps,
                    ),
                    max_bank_rad=cfg.max_bank_rad,
                )
            )
        self._n = 0
        self._addr = ("127.0.0.1", 14550)
        self._bad = ""

    def feed(self, data: bytes) -> bool:
        """Handle one datagram on one host, answer its step request, step once more."""
        self._n += 1
        host = self.hosts[self._n % 2]
        link = host.endpoints[0]
        before_msgs = link.codec.stats.messages
        before_ms = host.time_ms
        host.handle_datagram(data, self._addr)
        if host.pending_lockstep_ms() is not None:
            host.finish_lockstep()
        t0 = host.time_ms
        host.step_to_ms(t0 + host.dt_ms)
        if host.time_ms <= t0:
            self._bad = f"time did not advance past {t0} ms"
        if host.time_ms - before_ms > LOCKSTEP_MAX_JUMP_MS + host.dt_ms:
            self._bad = f"one datagram moved the clock {before_ms} -> {host.time_ms} ms"
        link.take_outbox()
        return bool(link.codec.stats.messages > before_msgs)

    def check(self) -> str | None:
        """Time advanced within budget; every state is finite; airspeed and bank bounded."""
        if self._bad:
            return self._bad
        for host in self.hosts:
            f = host.fleet
            arrays = (
                f.north_m,
                f.east_m,
                f.down_m,
                f.heading_rad,
                f.airspeed_mps,
                f.bank_rad,
                f.pitch_rad,
                f.turn_rate_rps,
                f.actuator_rad,
                f.mrac_gain_norm,
            )
            if not all(np.all(np.isfinite(a)) for a in arrays):
                return f"non-finite vehicle state at {host.time_ms} ms"
            if not (0.0 < float(f.airspeed_mps[0]) < MAX_AIRSPEED_MPS):
                return f"airspeed {float(f.airspeed_mps[0])} m/s out of bounds"
            if abs(float(f.bank_rad[0])) > math.pi / 2:
                return f"bank {float(f.bank_rad[0])} rad out of bounds"
        return None

    def rejected(self) -> int:
        """What both hosts refused (codec, setpoints, lockstep requests)."""
        return sum(int(h.endpoints[0].rejected) for h in self.hosts)

    def close(self) -> None:
        """Nothing to release (no sockets)."""
