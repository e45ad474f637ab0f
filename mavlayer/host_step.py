"""The host channel's own block: one lockstep step for every vehicle a host carries (pure).

Over a host channel (:mod:`mavlayer.channel`) each vehicle's block is the
datagram its own socket would carry. In lockstep that used to include, per
vehicle and tick, the manager's step request ``SYSTEM_TIME(0, T)`` and the
vehicle's "done at T" (docs/lockstep.md): two MAVLink messages per vehicle
each way, encoded, decoded and dispatched one by one, although a host steps
its vehicles as one fleet. A block for :data:`HOST_SYSID` (0, MAVLink's
broadcast id, never a vehicle's) carries one ``SYSTEM_TIME(0, T)`` for the
whole host instead: from the manager "every vehicle you carry: step to T",
from the host, after every vehicle's telemetry of the step, "every vehicle
that asked: done at T". The vehicles' own blocks then carry only their
radio traffic (setpoints, telemetry).

The frame is ordinary MAVLink 2 (CRC-checked on receipt), from the sender's
own identity: the manager's GCS ids, the host's :data:`HOST_SYSID` with
component 0. The manager uses it only on links that are neither signed nor
impaired, so a vehicle's signed or impaired link keeps its own clock pair.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

from mavlayer.codec import FieldDecoder, MavlinkCodec
from mavlayer.profile import LOCKSTEP_UNIX_USEC

HOST_SYSID = 0
"""The channel block sysid of the host itself (MAVLink's broadcast id: no vehicle has it)."""
HOST_COMPID = 0
"""The component id of the host's own frames."""

_SYSTEM_TIME = mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME
_MAX_MS = 2**32 - 1


class HostStepCodec:
    """Encode and read the host block's ``SYSTEM_TIME(0, T)`` (a step request or "done at T")."""

    def __init__(self, sysid: int, compid: int) -> None:
        self._codec = MavlinkCodec(sysid, compid)
        self._decoder = FieldDecoder(
            self._codec, {_SYSTEM_TIME: ("time_unix_usec", "time_boot_ms")}
        )
        self._found: int | None = None

    def encode(self, t_ms: int) -> bytes:
        """One frame: ``SYSTEM_TIME(time_unix_usec = 0, time_boot_ms = t_ms)``."""
        if not 0 <= t_ms <= _MAX_MS:
            raise ValueError(f"lockstep time {t_ms} ms out of 0..{_MAX_MS}")
        return self._codec.encode_fields(
            mavlink2.MAVLink_system_time_message, (LOCKSTEP_UNIX_USEC, int(t_ms))
        )

    def decode(self, block: bytes) -> int | None:
        """T of the last lockstep ``SYSTEM_TIME`` in ``block``; None when it holds none.

        Anything else in the block (another message, a bad CRC, garbage) is
        ignored; what the codec refused is counted in :attr:`rejected`.
        """
        self._found = None
        self._decoder.decode(block, self._on_fields)
        return self._found

    @property
    def rejected(self) -> int:
        """What was refused so far: bad CRCs, garbage, unknown ids (:class:`CodecStats`)."""
        return int(self._codec.stats.rejected)

    def _on_fields(
        self,
        msg_id: int,
        _src_system: int,
        _src_component: int,
        values: tuple[int, ...] | None,
        _frame: bytes | bytearray,
    ) -> None:
        if msg_id == _SYSTEM_TIME and values is not None and values[0] == LOCKSTEP_UNIX_USEC:
            self._found = int(values[1])
