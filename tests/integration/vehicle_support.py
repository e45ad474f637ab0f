"""Helpers for integration tests that need a sim-vehicle: the process and a MAVLink client.

:func:`start_sim_vehicle` starts ``python -m sim_vehicle.cli --listen 127.0.0.1:0 ...``
and reads the "listening on" line to learn the port; :class:`MavClient` is a
GCS-like MAVLink 2 endpoint (sysid 255, compid 190) on its own loopback UDP
port with bounded waits. The fixtures in ``conftest.py`` wrap both so that
every process and socket is cleaned up.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

from mavlayer.clock import wall_s
from mavlayer.codec import MavlinkCodec
from mavlayer.udp import Address, UdpEndpoint

Message = mavlink2.MAVLink_message
START_TIMEOUT_S = 15.0
STOP_TIMEOUT_S = 5.0


@dataclass
class VehicleProcess:
    """A running ``sim-vehicle`` and the address it listens on."""

    proc: subprocess.Popen[str]
    sysid: int
    address: Address
    args: tuple[str, ...] = field(default_factory=tuple)

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> int:
        """SIGTERM, wait (bounded), SIGKILL if needed; returns the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=timeout_s)
        return int(self.proc.returncode)

    def stderr_text(self) -> str:
        """stderr after the process ended (empty while it runs)."""
        if self.proc.poll() is None or self.proc.stderr is None:
            return ""
        return self.proc.stderr.read()


def start_sim_vehicle(*args: str, timeout_s: float = START_TIMEOUT_S) -> VehicleProcess:
    """Start ``sim-vehicle`` with ``args`` (``--listen 127.0.0.1:0`` unless given)."""
    argv = list(args)
    if "--listen" not in argv:
        argv += ["--listen", "127.0.0.1:0"]
    sysid = int(argv[argv.index("--sysid") + 1]) if "--sysid" in argv else 0
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_vehicle.cli", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    assert proc.stdout is not None
    deadline = wall_s() + timeout_s
    line = ""
    while wall_s() < deadline:
        ready, _, _ = select.select([proc.stdout], [], [], max(0.0, deadline - wall_s()))
        if ready:
            line = proc.stdout.readline()
            break
    if not line.startswith(f"sim-vehicle {sysid} listening on "):
        proc.kill()
        _, err = proc.communicate(timeout=STOP_TIMEOUT_S)
        raise RuntimeError(f"sim-vehicle did not start: {line!r} {err.strip()}")
    host, port = line.rsplit(" ", 1)[1].strip().rsplit(":", 1)
    return VehicleProcess(proc, sysid, (host, int(port)), tuple(argv))


class MavClient:
    """A GCS-like MAVLink 2 client on loopback: send to one vehicle, wait for replies."""

    def __init__(
        self,
        target: Address | None = None,
        *,
        sysid: int = 255,
        compid: int = 190,
        port: int = 0,
        codec: MavlinkCodec | None = None,
    ) -> None:
        self.codec = codec or MavlinkCodec(sysid, compid)
        self.mav = self.codec.mav
        self.udp = UdpEndpoint("127.0.0.1", port)
        self.target = target
        self.received: list[Message] = []
        self._pending: list[Message] = []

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
    ) -> Message:
        """The first message of ``msg_type`` meeting ``cond`` within ``timeout_s``.

        Messages before it are consumed; those after it stay for the next call.
        """
        deadline = wall_s() + timeout_s
        while True:
            batch = self.poll(min(0.05, max(0.0, deadline - wall_s())))
            for k, msg in enumerate(batch):
                if msg.get_type() == msg_type and (cond is None or cond(msg)):
                    self._pending = batch[k + 1 :] + self._pending
                    return msg
            if wall_s() >= deadline:
                raise TimeoutError(f"no {msg_type} within {timeout_s} s")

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
                    return out
        raise TimeoutError(f"no lockstep done at {t_ms} ms within {timeout_s} s")

    def close(self) -> None:
        """Close the socket."""
        self.udp.close()
