"""Lockstep over SYSTEM_TIME: step requests, the host's stepping rule, "done at T".

The clock master (the manager) sends ``SYSTEM_TIME(time_unix_usec = 0,
time_boot_ms = T)``: "step to T" (:data:`mavlayer.profile.LOCKSTEP_UNIX_USEC`,
docs/lockstep.md). A vehicle notes the request; the host steps its one
batched fleet to T once every hosted vehicle that is not silent has asked
for T, so every vehicle's setpoints for the tick are in before the physics
moves, and then answers each vehicle, on its own link, with the same
message meaning "done at T". A request more than
:data:`mavlayer.clock.LOCKSTEP_MAX_JUMP_MS` ahead is refused (forged or
corrupt); a fresh participant may adopt its first request as its start (a
restarted vehicle rejoins its run). Over the host channel one request in the
channel's own block stands for every hosted vehicle's, and is answered by one
"done at T" block for the host (:mod:`mavlayer.host_step`). Pure: the run loop
decides when a wall wait has passed (``force``).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

from mavlayer.clock import lockstep_target_ok
from mavlayer.profile import LOCKSTEP_UNIX_USEC
from mavlayer.udp import Address
from sim_vehicle.endpoint import telemetry
from sim_vehicle.endpoint.ports import SteppedHost
from sim_vehicle.endpoint.vehicle_endpoint import Message, VehicleEndpoint

logger = logging.getLogger(__name__)

HOST_STEP_PEER: Address = ("host channel block", 0)
"""Where a request from the host channel's own block is answered: the host's one "done at T"
block (:meth:`Lockstep.take_host_done`), not a vehicle's link."""

LOCKSTEP_ADOPT_MAX_MS = 2**31
"""Largest first lockstep time a fresh participant adopts as its start (~24.8 days).

Beyond it, ``time_boot_ms`` (uint32) would soon overflow; such a request goes
through the ordinary 10 s jump rule instead (and is refused)."""


class Lockstep:
    """The hosted vehicles' pending step requests and the rule for answering them."""

    def __init__(
        self,
        host: SteppedHost,
        endpoints: Sequence[VehicleEndpoint],
        *,
        adopt_first: bool = False,
    ) -> None:
        self._host = host
        self._endpoints = endpoints
        self.adopt_first = adopt_first
        self._host_done_ms: int | None = None
        """Join a running lockstep simulation: the first request's T becomes our start
        (no physics for the gap); later requests keep the 10 s jump limit. ``sim-vehicle``
        turns it on, so a restarted vehicle process rejoins its run."""

    def on_system_time(self, ep: VehicleEndpoint, msg: Message, addr: Address) -> None:
        """SYSTEM_TIME: with ``time_unix_usec`` 0 a step request to ``time_boot_ms``, noted."""
        if int(msg.time_unix_usec) != LOCKSTEP_UNIX_USEC:
            ep.counters.ignored_messages += 1  # an ordinary GCS time message
            return
        self.request(ep, int(msg.time_boot_ms), addr)

    def on_host_step(self, target: int) -> None:
        """The host channel's own block asked every hosted vehicle to step to ``target``.

        Each vehicle notes it as its own request (:meth:`request`), answered by
        one "done at T" for the whole host (:meth:`take_host_done`), not one per
        vehicle (:mod:`mavlayer.host_step`).
        """
        for ep in self._endpoints:
            self.request(ep, target, HOST_STEP_PEER)

    def take_host_done(self) -> int | None:
        """The host-wide "done at T" owed since the last call (the latest T), if any."""
        done, self._host_done_ms = self._host_done_ms, None
        return done

    def request(self, ep: VehicleEndpoint, target: int, addr: Address) -> None:
        """A step request to ``target`` for ``ep``, answered to ``addr``: noted, or refused."""
        host = self._host
        if self.adopt_first and not host.started and host.time_ms < target <= LOCKSTEP_ADOPT_MAX_MS:
            # A participant started into a running simulation (a restarted vehicle):
            # its first step request is where it joins, not a gap to fly through.
            host.adopt_start_ms(target)
        elif not lockstep_target_ok(host.time_ms, target):
            # Forged or corrupt: following it would compute hours of physics.
            ep.counters.lockstep_refused += 1
            logger.debug("vehicle %d: lockstep request to %d ms refused", ep.sysid, target)
            return
        host.started = True
        ep.lockstep_silent = False
        if ep.lockstep_target_ms is None or target > ep.lockstep_target_ms:
            ep.lockstep_target_ms = target
        if addr not in ep.lockstep_replies:
            ep.lockstep_replies.append(addr)

    def pending_ms(self) -> int | None:
        """The latest lockstep time requested (by any vehicle) since its answer, if any."""
        targets = [
            ep.lockstep_target_ms for ep in self._endpoints if ep.lockstep_target_ms is not None
        ]
        return max(targets) if targets else None

    def discard(self) -> None:
        """Forget lockstep requests (a real-time vehicle does not follow them)."""
        for ep in self._endpoints:
            ep.lockstep_target_ms = None
            ep.lockstep_replies.clear()

    def ready(self) -> bool:
        """True when :meth:`finish` can answer without waiting for anyone.

        That is: some vehicle has a request pending and either every hosted
        vehicle that is not silent has one too (the fleet may step: every
        vehicle's setpoints for the tick are in), or a pending request needs
        no physics (its time is not past the host's next inner step).
        """
        pending = False
        missing = False
        next_ms = self._host.time_ms + self._host.dt_ms
        for ep in self._endpoints:
            target = ep.lockstep_target_ms
            if target is None:
                missing = missing or not ep.lockstep_silent
            elif target < next_ms:
                return True
            else:
                pending = True
        return pending and not missing

    def finish(self, *, force: bool = True) -> int | None:
        """Step to the earliest requested lockstep time and queue each "done at T"; returns T.

        The batched fleet has one clock, so it steps only once every hosted,
        non-silent vehicle has asked (:meth:`ready`): every vehicle's
        setpoints for the tick are applied before the physics moves,
        whichever datagram came first. ``force`` (the run loop's wall wait
        passed) steps without the vehicles that did not ask; they are marked
        silent (counted in ``lockstep_not_waited``) and not waited for again
        until their next request. A vehicle is answered, on its own link,
        once the host's time reaches its request; a later request stays
        pending. With one vehicle this is the plain protocol.
        """
        host = self._host
        pending = [ep for ep in self._endpoints if ep.lockstep_target_ms is not None]
        if not pending:
            return None
        missing = [
            ep for ep in self._endpoints if ep.lockstep_target_ms is None and not ep.lockstep_silent
        ]
        if not missing or force:
            for ep in missing:
                ep.lockstep_silent = True
                ep.counters.lockstep_not_waited += 1
                logger.warning("vehicle %d: no lockstep request; stepping without it", ep.sysid)
            host.step_to_ms(min(ep.lockstep_target_ms or 0 for ep in pending))
        next_ms = host.time_ms + host.dt_ms
        answered: int | None = None
        for ep in pending:
            target = ep.lockstep_target_ms
            if target is None or target >= next_ms:
                continue
            done_ms = max(target, host.time_ms)
            ep.lockstep_target_ms = None
            for addr in ep.lockstep_replies:
                if addr == HOST_STEP_PEER:
                    if self._host_done_ms is None or done_ms > self._host_done_ms:
                        self._host_done_ms = done_ms
                else:
                    ep.send_fields(telemetry.system_time_done_fields(done_ms), addr)
                ep.counters.lockstep_steps += 1
            ep.lockstep_replies.clear()
            answered = done_ms if answered is None else max(answered, done_ms)
        return answered
