"""A GCS-like MAVLink 2 client on loopback for tests: send to a vehicle, wait for replies.

:class:`MavClient` is sysid 255, compid 190 by default, on its own UDP port
bound at 0 (``address`` gives it, for a vehicle's ``--out``), with bounded
waits only: :meth:`MavClient.wait_for` a message, :meth:`MavClient.collect_until`
a condition, :meth:`MavClient.wait_sim_time` the vehicle's simulation time
(real time), and :meth:`MavClient.lockstep_to` / :meth:`MavClient.step_to` for
a lockstep vehicle, whose time advances only when it is told. The wall clock
bounds the waits and is read only through :mod:`mavlayer.clock`.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink2

from mavlayer.clock import wall_s
from mavlayer.codec import MavlinkCodec, MAVLinkMessage
from mavlayer.keyfile import load_key_file
from mavlayer.udp import Address, UdpEndpoint

HEARTBEAT_ID = mavlink2.MAVLINK_MSG_ID_HEARTBEAT

Message = MAVLinkMessage
"""A decoded MAVLink message (pymavlink's ``MAVLink_message``; untyped)."""


class MavClient:
    """A GCS-like MAVLink 2 client on loopback: send to one vehicle, wait for replies.

    ``signing_key_file`` signs everything it sends with that key and refuses
    unsigned input (HEARTBEAT excepted, as the signing specification allows);
    ``codec`` replaces the codec altogether.
    """

    def __init__(
        self,
        target: Address | None = None,
        *,
        sysid: int = 255,
        compid: int = 190,
        port: int = 0,
        codec: MavlinkCodec | None = None,
        signing_key_file: Path | None = None,
    ) -> None:
        if codec is None:
            codec = MavlinkCodec(sysid, compid)
            if signing_key_file is not None:
                key = load_key_file(signing_key_file)
                codec.setup_signing(
                    key.reveal(),
                    sign_outgoing=True,
                    allow_unsigned_callback=lambda msgid: msgid == HEARTBEAT_ID,
                )
        self.codec = codec
        self.mav = self.codec.mav
        self.udp = UdpEndpoint("127.0.0.1", port)
        self.target = target
        self.received: list[Message] = []
        self._pending: list[Message] = []
        self.lockstep_ms = 0
        """The last lockstep time this client stepped a vehicle to, ms."""

    @property
    def address(self) -> Address:
        """Our bound address (give it to ``--out``)."""
        return self.udp.address

    def send(self, msg: Message) -> None:
        """Encode and send one message to the target."""
        assert self.target is not None, "no target yet"
        self.udp.send_to(self.codec.encode(msg), self.target)

    def send_raw(self, data: bytes) -> None:
        """Send raw bytes (garbage, replays) to the target."""
        assert self.target is not None
        self.udp.send_to(data, self.target)

    def heartbeat(self) -> None:
        """Send a GCS heartbeat (makes us a peer of a --listen vehicle)."""
        self.send(self.mav.heartbeat_encode(6, 8, 0, 0, 0))

    def poll(self, timeout_s: float) -> list[Message]:
        """Messages not yet consumed plus whatever arrives within ``timeout_s`` (one wait)."""
        out = self._pending
        self._pending = []
        for data, addr in self.udp.receive(0.0 if out else timeout_s):
            if self.target is None:
                self.target = addr
            msgs = self.codec.decode(data)
            self.received.extend(msgs)
            out.extend(msgs)
        return out

    def wait_for(
        self,
        msg_type: str,
        timeout_s: float = 10.0,
        cond: Callable[[Message], bool] | None = None,
        *,
        any_type: bool = False,
    ) -> Message:
        """The first message of ``msg_type`` (any with ``any_type``) meeting ``cond``.

        TimeoutError after ``timeout_s``. Messages before it are consumed;
        those after it stay for the next call.
        """
        deadline = wall_s() + timeout_s
        while True:
            batch = self.poll(min(0.05, max(0.0, deadline - wall_s())))
            for k, msg in enumerate(batch):
                if (any_type or msg.get_type() == msg_type) and (cond is None or cond(msg)):
                    self._pending = batch[k + 1 :] + self._pending
                    return msg
            if wall_s() >= deadline:
                raise TimeoutError(f"no {msg_type or 'message'} within {timeout_s} s")

    def collect_until(
        self, done: Callable[[list[Message]], bool], timeout_s: float = 10.0
    ) -> list[Message]:
        """Everything received until ``done(messages so far)`` holds; TimeoutError after
        ``timeout_s``. Waiting for a condition, not for a fixed window, keeps a test
        right under load: a slow machine just takes longer to meet it."""
        deadline = wall_s() + timeout_s
        out: list[Message] = []
        while not done(out):
            if wall_s() >= deadline:
                raise TimeoutError(f"condition not met within {timeout_s} s ({len(out)} messages)")
            out.extend(self.poll(min(0.05, max(0.0, deadline - wall_s()))))
        return out

    def command(
        self, command: int, *params: float, timeout_s: float = 10.0, target_system: int = 0
    ) -> Message:
        """Send COMMAND_LONG and return its COMMAND_ACK."""
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        self.send(self.mav.command_long_encode(target_system, 1, command, 0, *p))
        return self.wait_for("COMMAND_ACK", timeout_s, lambda m: m.command == command)

    def lockstep_to(self, t_ms: int, timeout_s: float = 5.0) -> list[Message]:
        """Lockstep master step: SYSTEM_TIME(0, T), then everything up to "done at T"."""
        self.send(self.mav.system_time_encode(0, t_ms))
        deadline = wall_s() + timeout_s
        out: list[Message] = []
        while wall_s() < deadline:
            for msg in self.poll(min(0.05, max(0.0, deadline - wall_s()))):
                out.append(msg)
                if (
                    msg.get_type() == "SYSTEM_TIME"
                    and msg.time_unix_usec == 0
                    and msg.time_boot_ms >= t_ms
                ):
                    self.lockstep_ms = t_ms
                    return out
        raise TimeoutError(f"no lockstep done at {t_ms} ms within {timeout_s} s")

    def wait_sim_time(self, t_s: float, timeout_s: float = 30.0) -> Message:
        """The first message stamped (``time_boot_ms``) at or after ``t_s`` of simulation time.

        For a vehicle in real time; the wall-clock bound ``timeout_s`` only
        stops a wait that would never end. Messages before it are consumed.
        """
        t_ms = round(t_s * 1000.0)
        return self.wait_for(
            "", timeout_s, lambda m: getattr(m, "time_boot_ms", -1) >= t_ms, any_type=True
        )

    def step_to(self, t_s: float, tick_ms: int = 50, timeout_s: float = 5.0) -> list[Message]:
        """Lockstep master: step a lockstep vehicle tick by tick until ``t_s``; everything sent.

        Each step waits (bounded by ``timeout_s``) for the vehicle's "done at T".
        """
        out: list[Message] = []
        t_end = round(t_s * 1000.0)
        t = self.lockstep_ms
        while t < t_end:
            t = min(t + tick_ms, t_end)
            out += self.lockstep_to(t, timeout_s)
        return out

    def close(self) -> None:
        """Close the socket."""
        self.udp.close()
