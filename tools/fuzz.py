"""Fuzz every parser that faces the network (issue 5, "Hostile input").

Targets: the codec's ``decode`` (mavform/mavlink_codec.py), the vehicle's
``handle_datagram`` (sim_vehicle/endpoint/dispatch.py), the manager link's receive path
(mavform/link.py, over a real loopback socket), the traffic source's receive
path and the manager's ADS-B decode, and the bridge's frame splitter
(mavform/bridge.py). A target whose module does not exist yet is skipped with
a message.

Inputs come from a deterministic generator (``numpy.random.default_rng`` of
``(seed, target)``): random bytes, bytes behind a MAVLink magic, valid
MAVLink 2 frames of any common-dialect message with hostile field values
(NaN, inf, 1e9, integer extremes), targeted frames (setpoints with
speed 1e9 / yaw rate NaN, unknown modes and commands, PARAM_SET of NaN,
SYSTEM_TIME jumps, ADS-B at the poles), sysid 0, unknown msgids, truncated
and oversized frames, bad CRCs, bit flips, several frames in one datagram,
and signed / unsigned / wrongly signed / replayed mixes.

Invariants after each input: no exception escapes, no input takes longer
than the per-input watchdog (a hang is a failure), no exposed state turns
NaN/inf, and the vehicle keeps flying (its time advances, its state stays
bounded).

    python tools/fuzz.py --target all --count 100000 --seed 0

writes tools/results/fuzz.json and prints a table. Exit code 1 if anything
crashed, hung or broke an invariant.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import importlib
import importlib.util
import json
import logging
import math
import signal
import socket
import struct
import sys
import traceback
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from mavlayer.clock import wall_s

RESULTS_PATH = Path(__file__).resolve().parent / "results" / "fuzz.json"
FUZZ_KEY = bytes(range(32))
"""The signing key the fuzzed endpoints trust (the generator also signs with others)."""
WRONG_KEY = bytes(range(1, 33))
VEHICLE_SYSID = 1
GCS_SYSID = 255
GCS_COMPID = 190
TRAFFIC_SYSID = 254
MAX_FAILURES_KEPT = 5
WATCHDOG_S = 2.0
MAX_HANGS = 5
"""A target that hangs this often is stopped (each hang costs the watchdog's time)."""

FLOAT32_MAX = 3.4028234663852886e38
HOSTILE_FLOATS = (
    math.nan,
    math.inf,
    -math.inf,
    1e9,
    -1e9,
    FLOAT32_MAX,
    -FLOAT32_MAX,
    0.0,
    -0.0,
    1e-45,
    1e30,
)


class FuzzTimeoutError(Exception):
    """One input ran longer than the watchdog."""


class TargetUnavailableError(Exception):
    """The target's module is not there (yet)."""


# --- frame building ----------------------------------------------------------


def x25(data: bytes, crc_extra: int | None) -> int:
    """MAVLink's CRC-16/MCRF4XX over ``data`` and the message's CRC_EXTRA."""
    crc = mavlink2.x25crc(data)
    if crc_extra is not None:
        crc.accumulate(bytes([crc_extra]))
    return crc.crc


def frame_v2(
    msgid: int,
    payload: bytes,
    *,
    sysid: int,
    compid: int,
    seq: int,
    crc_extra: int | None,
    key: bytes | None = None,
    link_id: int = 0,
    timestamp: int = 0,
    truncate: bool = True,
    incompat: int | None = None,
) -> bytes:
    """A MAVLink 2 frame, optionally signed, with the spec's trailing-zero truncation."""
    if truncate:
        payload = payload.rstrip(b"\x00") or payload[:1]
    payload = payload[:255]
    flags = (1 if key is not None else 0) if incompat is None else incompat
    header = struct.pack(
        "<BBBBBBBHB",
        0xFD,
        len(payload),
        flags & 0xFF,
        0,
        seq & 0xFF,
        sysid & 0xFF,
        compid & 0xFF,
        msgid & 0xFFFF,
        (msgid >> 16) & 0xFF,
    )
    frame = header + payload + struct.pack("<H", x25(header[1:] + payload, crc_extra))
    if key is not None:
        frame += bytes([link_id & 0xFF]) + struct.pack("<Q", timestamp)[:6]
        frame += hashlib.sha256(key + frame).digest()[:6]
    return frame


# --- value generation --------------------------------------------------------

_INT_RANGES = {
    "b": (-(2**7), 2**7 - 1),
    "B": (0, 2**8 - 1),
    "h": (-(2**15), 2**15 - 1),
    "H": (0, 2**16 - 1),
    "i": (-(2**31), 2**31 - 1),
    "I": (0, 2**32 - 1),
    "q": (-(2**63), 2**63 - 1),
    "Q": (0, 2**64 - 1),
}


class Values:
    """Hostile and plausible field values from one random generator."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def chance(self, p: float) -> bool:
        """True with probability ``p``."""
        return bool(self.rng.random() < p)

    def pick(self, options: tuple[Any, ...] | list[Any]) -> Any:
        """One of ``options``."""
        return options[int(self.rng.integers(len(options)))]

    def f(self, plausible: float = 10.0, hostile: float = 0.35) -> float:
        """A float32-packable value: hostile with probability ``hostile``."""
        if self.chance(hostile):
            return float(self.pick(HOSTILE_FLOATS))
        return float(self.rng.normal(0.0, plausible))

    def i(self, code: str, plausible: tuple[int, int] | None = None) -> int:
        """An integer of struct code ``code``: extremes, zero, or uniform."""
        lo, hi = _INT_RANGES[code]
        r = self.rng.random()
        if plausible is not None and r < 0.6:
            return int(self.rng.integers(plausible[0], plausible[1] + 1))
        if r < 0.8:
            return int(self.pick((lo, hi, 0, 1, lo + 1, hi - 1)))
        return int(
            self.rng.integers(lo, hi, endpoint=True, dtype=np.uint64 if code == "Q" else np.int64)
        )

    def raw(self, n: int) -> bytes:
        """``n`` random bytes."""
        return self.rng.bytes(n)

    def text(self, n: int, names: tuple[str, ...] = ()) -> bytes:
        """A char[n] field: a known name, printable junk, or raw bytes."""
        r = self.rng.random()
        if names and r < 0.5:
            return self.pick(names).encode()[:n]
        if r < 0.8:
            k = int(self.rng.integers(0, n + 1))
            return bytes(self.rng.integers(32, 127, size=k, dtype=np.uint8).tolist())
        return self.raw(n)

    def struct_payload(self, fmt: str) -> bytes:
        """A payload of the struct layout ``fmt`` filled with hostile/plausible values."""
        values: list[object] = []
        for count_text, code in _struct_items(fmt):
            count = int(count_text) if count_text else 1
            if code == "s":
                values.append(self.text(count))
            elif code in "fd":
                values.extend(self.f(1000.0, 0.4) for _ in range(count))
            elif code == "c":
                values.extend(self.raw(1) for _ in range(count))
            else:
                values.extend(self.i(code, (0, 10)) for _ in range(count))
        return struct.pack(fmt, *values)


def _struct_items(fmt: str) -> Iterator[tuple[str, str]]:
    digits = ""
    for ch in fmt.lstrip("<>=!@"):
        if ch.isdigit():
            digits += ch
        else:
            yield digits, ch
            digits = ""


# --- the generator -----------------------------------------------------------


@dataclass(frozen=True)
class Profile:
    """What a target receives in real life, to aim the generator."""

    target_sysid: int
    """sysid the target answers to (targeted frames carry it as target_system)."""
    src_sysid: int
    """sysid of the target's legitimate peer."""
    src_compid: int
    """compid of the legitimate peer."""
    templates: tuple[str, ...]
    """Names of the targeted message builders to favour."""
    param_names: tuple[str, ...] = ()
    """Known parameter names (PARAM_SET hits real entries)."""
    clock_jumps: bool = False
    """Lockstep SYSTEM_TIME(0, T) with T hours to weeks ahead (the "hostile clock" probe)."""


class Generator:
    """Deterministic stream of hostile datagrams for one target."""

    CATEGORIES = (
        ("random_bytes", 0.06),
        ("magic_junk", 0.05),
        ("generic_valid", 0.16),
        ("targeted", 0.38),
        ("truncated", 0.07),
        ("oversized", 0.06),
        ("bad_crc", 0.06),
        ("bit_flip", 0.05),
        ("unknown_msgid", 0.03),
        ("multi_frame", 0.04),
        ("replay", 0.04),
    )

    def __init__(self, seed: int, stream: int, profile: Profile, base_timestamp: int) -> None:
        self.rng = np.random.default_rng([seed, stream])
        self.v = Values(self.rng)
        self.profile = profile
        self._seq = 0
        self._timestamp = base_timestamp
        self._signed_history: list[bytes] = []
        names = [c for c, _ in self.CATEGORIES]
        weights = np.array([w for _, w in self.CATEGORIES])
        self._names = names
        self._cum = np.cumsum(weights / weights.sum())
        self._msg_classes = sorted(mavlink2.mavlink_map.items())
        self._templates = {name: TEMPLATES[name] for name in profile.templates}
        self._template_names = tuple(self._templates)

    def next(self) -> tuple[str, bytes]:
        """(category, datagram)."""
        if self.profile.clock_jumps:
            return "clock_jump", self._targeted()
        category = self._names[int(np.searchsorted(self._cum, self.rng.random(), side="right"))]
        return category, getattr(self, "_" + category)()

    # identity and signing of one frame
    def _identity(self) -> tuple[int, int]:
        p = self.profile
        if self.v.chance(0.8):
            return p.src_sysid, p.src_compid
        return self.v.pick((0, 1, 2, 254, 255, int(self.rng.integers(256)))), int(
            self.rng.integers(256)
        )

    def _frame(self, msgid: int, payload: bytes, crc_extra: int | None) -> bytes:
        sysid, compid = self._identity()
        self._seq += 1
        r = self.rng.random()
        key: bytes | None = None
        link_id = 0
        ts = 0
        if r < 0.45:  # correctly signed, fresh timestamp
            key = FUZZ_KEY
            self._timestamp += int(self.rng.integers(1, 2000))
            ts = self._timestamp
        elif r < 0.55:
            key = WRONG_KEY
            ts = self._timestamp + 1
        elif r < 0.6:  # right key, stale or absurd timestamp
            key = FUZZ_KEY
            ts = int(self.v.pick((0, 1, self._timestamp - 10**8, 2**48 - 1)))
            ts = max(ts, 0)
        elif r < 0.63:  # signed flag but no signature / unknown incompat flags
            frame = frame_v2(
                msgid,
                payload,
                sysid=sysid,
                compid=compid,
                seq=self._seq,
                crc_extra=crc_extra,
                incompat=int(self.v.pick((1, 2, 0xFE, 0xFF))),
            )
            return frame
        if key is not None:
            link_id = int(self.v.pick((0, 0, 0, 1, 255)))
        frame = frame_v2(
            msgid,
            payload,
            sysid=sysid,
            compid=compid,
            seq=self._seq,
            crc_extra=crc_extra,
            key=key,
            link_id=link_id,
            timestamp=ts,
            truncate=self.v.chance(0.9),
        )
        if key is FUZZ_KEY and len(self._signed_history) < 64:
            self._signed_history.append(frame)
        elif key is FUZZ_KEY:
            self._signed_history[int(self.rng.integers(64))] = frame
        return frame

    def _message_frame(self, msg: mavlink2.MAVLink_message) -> bytes:
        payload = msg.unpacker.pack(*_ordered_values(msg))
        return self._frame(msg.id, payload, msg.crc_extra)

    def _valid(self) -> bytes:
        if self._template_names and self.v.chance(0.7):
            return self._targeted()
        return self._generic_valid()

    # categories
    def _random_bytes(self) -> bytes:
        return self.v.raw(int(self.v.pick((0, 1, 2, 8, 11, 12, 20, 64, 280))))

    def _magic_junk(self) -> bytes:
        magic = bytes([self.v.pick((0xFD, 0xFE))])
        return magic + self.v.raw(int(self.rng.integers(0, 300)))

    def _generic_valid(self) -> bytes:
        msgid, cls = self._msg_classes[int(self.rng.integers(len(self._msg_classes)))]
        payload = self.v.struct_payload(cls.unpacker.format)
        return self._frame(msgid, payload, cls.crc_extra)

    def _targeted(self) -> bytes:
        if not self._template_names:
            return self._generic_valid()
        build = self._templates[self.v.pick(self._template_names)]
        return self._message_frame(build(self.v, self.profile))

    def _truncated(self) -> bytes:
        frame = self._valid()
        return frame[: int(self.rng.integers(0, len(frame)))]

    def _oversized(self) -> bytes:
        frame = self._valid()
        r = self.rng.random()
        if r < 0.3:
            return frame + self.v.raw(int(self.rng.integers(1, 64)))
        if r < 0.6:  # length byte claims more than is there
            return (
                frame[:1] + bytes([min(255, frame[1] + int(self.rng.integers(1, 200)))]) + frame[2:]
            )
        if r < 0.8:  # a full-length payload with a valid CRC for a real message
            msgid, cls = self._msg_classes[int(self.rng.integers(len(self._msg_classes)))]
            return self._frame(msgid, self.v.raw(255), cls.crc_extra)
        return frame * int(self.rng.integers(20, 200))  # a big datagram

    def _bad_crc(self) -> bytes:
        frame = bytearray(self._valid())
        signed = frame[2] & 1
        pos = len(frame) - (15 if signed else 2) + int(self.rng.integers(2))
        if 0 <= pos < len(frame):
            frame[pos] ^= int(self.rng.integers(1, 256))
        return bytes(frame)

    def _bit_flip(self) -> bytes:
        frame = bytearray(self._valid())
        for _ in range(int(self.rng.integers(1, 4))):
            pos = int(self.rng.integers(len(frame)))
            frame[pos] ^= 1 << int(self.rng.integers(8))
        return bytes(frame)

    def _unknown_msgid(self) -> bytes:
        msgid = int(self.v.pick((2**24 - 1, 9999, 60000, int(self.rng.integers(2**24)))))
        while msgid in mavlink2.mavlink_map:
            msgid = int(self.rng.integers(2**24))
        return self._frame(
            msgid, self.v.raw(int(self.rng.integers(1, 255))), int(self.rng.integers(256))
        )

    def _multi_frame(self) -> bytes:
        return b"".join(self._valid() for _ in range(int(self.rng.integers(2, 6))))

    def _replay(self) -> bytes:
        if not self._signed_history:
            return self._valid()
        return self.v.pick(self._signed_history)


def _ordered_values(msg: mavlink2.MAVLink_message) -> list[object]:
    """Field values in wire order with arrays flattened (what ``unpacker.pack`` takes)."""
    out: list[object] = []
    for name, length in zip(msg.ordered_fieldnames, msg.array_lengths, strict=True):
        value = getattr(msg, name)
        if length and not isinstance(value, bytes | str):
            out.extend(value)
        elif isinstance(value, str):
            out.append(value.encode("latin-1", "replace"))
        else:
            out.append(value)
    return out


# --- targeted message builders ----------------------------------------------

TemplateFn = Callable[[Values, Profile], mavlink2.MAVLink_message]


def _target(v: Values, p: Profile) -> tuple[int, int]:
    system = p.target_sysid if v.chance(0.75) else int(v.pick((0, 2, 255, v.i("B"))))
    component = int(v.pick((1, 1, 0, v.i("B"))))
    return system, component


def _px4_mode(v: Values) -> int:
    main = int(v.pick((1, 4, 6, 0, 2, 7, 255)))
    sub = int(v.pick((0, 3, 0, 1, 255)))
    return main << 16 | sub << 24 if v.chance(0.7) else v.i("I")


def t_heartbeat(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_heartbeat_message(
        v.pick((mavlink2.MAV_TYPE_GCS, mavlink2.MAV_TYPE_FIXED_WING, v.i("B"))),
        v.pick((mavlink2.MAV_AUTOPILOT_PX4, mavlink2.MAV_AUTOPILOT_INVALID, v.i("B"))),
        v.i("B", (0, 255)),
        _px4_mode(v),
        v.i("B", (0, 8)),
        v.pick((3, v.i("B"))),
    )


def t_setpoint(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    system, component = _target(v, p)
    frame = int(v.pick((mavlink2.MAV_FRAME_BODY_NED, mavlink2.MAV_FRAME_LOCAL_NED, v.i("B"))))
    mask = int(v.pick((1479, 1479, 3527, 0, 0xFFFF, v.i("H"))))
    speed = float(v.pick((1e9, -1e9, math.nan, math.inf, 0.0, -5.0, 15.0, v.f(30.0, 0.5))))
    yaw_rate = float(v.pick((math.nan, math.inf, -math.inf, 1e9, 0.05, -0.05, v.f(1.0, 0.5))))
    return mavlink2.MAVLink_set_position_target_local_ned_message(
        v.i("I", (0, 10**6)),
        system,
        component,
        frame,
        mask,
        v.f(),
        v.f(),
        v.f(),
        speed,
        v.f(),
        v.f(),
        v.f(),
        v.f(),
        v.f(),
        v.f(),
        yaw_rate,
    )


def t_attitude_target(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    system, component = _target(v, p)
    q = v.pick(
        (
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.0],
            [math.nan, 0.0, 0.0, 0.0],
            [v.f(), v.f(), v.f(), v.f()],
            [0.9, 0.43, 0.0, 0.0],
        )
    )
    return mavlink2.MAVLink_set_attitude_target_message(
        v.i("I", (0, 10**6)),
        system,
        component,
        v.i("B", (0, 255)),
        list(q),
        v.f(),
        v.f(),
        v.f(),
        float(v.pick((0.5, 1e9, math.nan, -1.0, v.f(1.0)))),
    )


_COMMANDS = (
    mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
    mavlink2.MAV_CMD_DO_SET_MODE,
    mavlink2.MAV_CMD_INJECT_FAILURE,
    mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
    mavlink2.MAV_CMD_REQUEST_MESSAGE,
    mavlink2.MAV_CMD_DO_CHANGE_SPEED,
    mavlink2.MAV_CMD_NAV_LOITER_UNLIM,
    mavlink2.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
)


def _command_params(v: Values, command: int) -> list[float]:
    params = [v.f(5.0) for _ in range(7)]
    if command == mavlink2.MAV_CMD_DO_SET_MODE and v.chance(0.7):
        params[0] = float(v.pick((1.0, 0.0, 217.0, math.nan, 1e9)))
        params[1] = float(v.pick((1.0, 4.0, 6.0, 0.0, 5.0, 99.0, -1.0, 1e9, math.nan, 6.5)))
        params[2] = float(v.pick((0.0, 3.0, 1.0, 255.0, math.nan, -3.0)))
    elif command == mavlink2.MAV_CMD_INJECT_FAILURE and v.chance(0.7):
        params[0] = float(v.pick((mavlink2.FAILURE_UNIT_SYSTEM_SERVO, 0.0, 99.0, math.nan)))
        params[1] = float(
            v.pick((mavlink2.FAILURE_TYPE_STUCK, mavlink2.FAILURE_TYPE_OK, 7.0, -1.0, math.inf))
        )
        params[2] = float(v.pick((1.0, 2.0, 3.0, 4.0, 0.0, 5.0, 1e9, math.nan)))
    elif command in (mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAV_CMD_REQUEST_MESSAGE):
        params[0] = float(v.pick((33.0, 30.0, 0.0, 2.0**24, math.nan, v.i("H"))))
        params[1] = float(v.pick((1.0, 0.0, -1.0, 1e12, math.nan, math.inf, 1e-9)))
    elif command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
        params[0] = float(v.pick((0.0, 1.0, math.nan, 2.0)))
        params[1] = float(v.pick((0.0, 21196.0, math.nan)))
    return params


def t_command_long(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    system, component = _target(v, p)
    command = int(v.pick((*_COMMANDS, *_COMMANDS, v.i("H"), 0, 65535)))
    return mavlink2.MAVLink_command_long_message(
        system, component, command, v.i("B", (0, 3)), *_command_params(v, command)
    )


def t_command_int(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    system, component = _target(v, p)
    command = int(v.pick((*_COMMANDS, v.i("H"))))
    params = _command_params(v, command)
    return mavlink2.MAVLink_command_int_message(
        system,
        component,
        v.i("B", (0, 11)),
        command,
        v.i("B", (0, 1)),
        v.i("B", (0, 1)),
        params[0],
        params[1],
        params[2],
        params[3],
        v.i("i"),
        v.i("i"),
        params[6],
    )


def t_param_set(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    system, component = _target(v, p)
    return mavlink2.MAVLink_param_set_message(
        system,
        component,
        v.text(16, p.param_names),
        v.f(10.0, 0.5),
        v.i("B", (0, 10)),
    )


def t_param_request_read(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    system, component = _target(v, p)
    return mavlink2.MAVLink_param_request_read_message(
        system, component, v.text(16, p.param_names), v.i("h", (-1, 40))
    )


def t_param_request_list(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    system, component = _target(v, p)
    return mavlink2.MAVLink_param_request_list_message(system, component)


def t_system_time(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    unix = 0 if v.chance(0.7) else v.i("Q")
    if p.clock_jumps:
        boot = int(v.pick((2**32 - 1, 2**31, 10**8, 10**7)))
    else:
        boot = int(v.pick((0, 10, 50, 1000, int(v.rng.integers(0, 5001)))))
    return mavlink2.MAVLink_system_time_message(unix, boot)


def t_set_mode(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    system, _ = _target(v, p)
    return mavlink2.MAVLink_set_mode_message(system, v.i("B", (0, 255)), _px4_mode(v))


def t_statustext(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_statustext_message(v.i("B", (0, 7)), v.text(50), v.i("H"), v.i("B"))


def t_global_position(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_global_position_int_message(
        v.i("I", (0, 10**6)),
        v.i("i", (473_000_000, 474_000_000)),
        v.i("i", (85_000_000, 86_000_000)),
        v.i("i", (400_000, 600_000)),
        v.i("i", (0, 200_000)),
        v.i("h", (-2000, 2000)),
        v.i("h", (-2000, 2000)),
        v.i("h", (-200, 200)),
        v.i("H", (0, 35999)),
    )


def t_attitude(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_attitude_message(
        v.i("I", (0, 10**6)), v.f(0.5), v.f(0.2), v.f(3.0), v.f(0.1), v.f(0.1), v.f(0.1)
    )


def t_vfr_hud(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_vfr_hud_message(
        v.f(15.0), v.f(15.0), v.i("h", (0, 359)), v.i("H", (0, 100)), v.f(500.0), v.f(2.0)
    )


def t_command_ack(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    command = int(v.pick((*_COMMANDS, v.i("H"))))
    return mavlink2.MAVLink_command_ack_message(
        command, v.i("B", (0, 9)), v.i("B"), v.i("i"), v.pick((255, v.i("B"))), v.i("B", (0, 190))
    )


def t_adsb(v: Values, p: Profile) -> mavlink2.MAVLink_message:
    flags = int(v.pick((0x1F, 0x07, 0x01, 0, 0xFFFF, v.i("H"))))
    return mavlink2.MAVLink_adsb_vehicle_message(
        v.i("I", (0, 10)),
        v.i("i", (-900_000_000, 900_000_000)),
        v.i("i", (-1_800_000_000, 1_800_000_000)),
        v.i("B", (0, 1)),
        v.i("i", (-(10**6), 10**7)),
        v.i("H", (0, 35999)),
        v.i("H", (0, 5000)),
        v.i("h", (-500, 500)),
        v.text(9),
        v.i("B", (0, 20)),
        v.i("B"),
        flags,
        v.i("H"),
    )


TEMPLATES: dict[str, TemplateFn] = {
    "heartbeat": t_heartbeat,
    "setpoint": t_setpoint,
    "attitude_target": t_attitude_target,
    "command_long": t_command_long,
    "command_int": t_command_int,
    "param_set": t_param_set,
    "param_request_read": t_param_request_read,
    "param_request_list": t_param_request_list,
    "system_time": t_system_time,
    "set_mode": t_set_mode,
    "statustext": t_statustext,
    "global_position": t_global_position,
    "attitude": t_attitude,
    "vfr_hud": t_vfr_hud,
    "command_ack": t_command_ack,
    "adsb": t_adsb,
}

VEHICLE_TEMPLATES = (
    "heartbeat",
    "setpoint",
    "setpoint",
    "setpoint",
    "attitude_target",
    "command_long",
    "command_long",
    "command_int",
    "param_set",
    "param_request_read",
    "param_request_list",
    "system_time",
    "set_mode",
    "adsb",
)
MANAGER_TEMPLATES = (
    "heartbeat",
    "global_position",
    "global_position",
    "attitude",
    "attitude",
    "vfr_hud",
    "command_ack",
    "system_time",
    "statustext",
    "adsb",
)


# --- targets -----------------------------------------------------------------


class FuzzTarget(Protocol):
    """One parser under fuzz."""

    profile: Profile

    def feed(self, data: bytes) -> bool:
        """Process one datagram; True if any message was used. Exceptions are crashes."""
        ...

    def check(self) -> str | None:
        """An invariant violation, described, or None."""
        ...

    def rejected(self) -> int:
        """The target's own count of refused input so far."""
        ...

    def close(self) -> None:
        """Release sockets and processes."""
        ...


def _require(module: str) -> Any:
    if importlib.util.find_spec(module) is None:
        raise TargetUnavailableError(f"{module} does not exist yet")
    return importlib.import_module(module)


def _finite(*values: float) -> bool:
    return all(math.isfinite(float(x)) for x in values)


class CodecTarget:
    """``MavlinkCodec.decode`` with signing on (accept only FUZZ_KEY) and off, alternately."""

    def __init__(self) -> None:
        codec_mod = _require("mavlayer.codec")
        self.profile = Profile(
            VEHICLE_SYSID, GCS_SYSID, GCS_COMPID, VEHICLE_TEMPLATES + MANAGER_TEMPLATES
        )
        self.plain = codec_mod.MavlinkCodec(VEHICLE_SYSID, 1)
        self.signed = codec_mod.MavlinkCodec(VEHICLE_SYSID, 1, timestamp_fn=lambda: 0)
        self.signed.setup_signing(FUZZ_KEY, allow_unsigned_callback=lambda msgid: msgid == 0)
        self._n = 0
        self._bad = ""

    def feed(self, data: bytes) -> bool:
        self._n += 1
        codec = self.signed if self._n % 2 else self.plain
        before = codec.stats.datagrams
        msgs = codec.decode(data)
        if codec.stats.datagrams != before + 1:
            self._bad = "datagram not counted"
        for msg in msgs:
            if msg.get_type().startswith(("BAD_DATA", "UNKNOWN_")):
                self._bad = f"decode returned {msg.get_type()}"
            if codec is self.signed and msg.get_msgId() != 0 and not msg.get_signed():
                self._bad = f"unsigned {msg.get_type()} passed a signing codec"
        return bool(msgs)

    def check(self) -> str | None:
        return self._bad or None

    def rejected(self) -> int:
        return self.plain.stats.rejected + self.signed.stats.rejected

    def close(self) -> None:
        pass


class LinkTarget:
    """``VehicleConnection.receive``: datagrams sent to the manager's socket over loopback."""

    def __init__(self, templates: tuple[str, ...] = MANAGER_TEMPLATES) -> None:
        connection = _require("mavform.link.connection")
        session_mod = _require("mavform.link.session")
        geodesy = _require("mavlayer.geodesy")
        self.profile = Profile(GCS_SYSID, 2, 1, templates)
        self._peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._peer.bind(("127.0.0.1", 0))
        self._peer.setblocking(False)
        port = self._peer.getsockname()[1]
        home = geodesy.Home(47.397742, 8.545594, 488.0)
        cfg = session_mod.SessionConfig(sysid=2, home=home)
        self.connection = connection.open_udp_connection(cfg, "127.0.0.1", port)
        self.link = self.connection.session
        self._addr = self.connection.transport.local_address
        self._now_s = 0.0
        self._bad = ""

    def feed(self, data: bytes) -> bool:
        before = self.link.counters.rx_messages
        self._peer.sendto(data, self._addr)
        self.connection.receive(self._now_s)
        self._now_s += 0.01
        self.link.update(self._now_s)
        with contextlib.suppress(BlockingIOError):
            for _ in range(100):  # drain what the link sent back (heartbeats, setpoints)
                self._peer.recv(65535)
        if len(self.link.traffic) > 1000:
            self.link.traffic.clear()
        return self.link.counters.rx_messages > before

    def check(self) -> str | None:
        state = self.link.state
        if state is not None:
            values = (
                state.time_s,
                state.north_m,
                state.east_m,
                state.down_m,
                state.heading_rad,
                state.speed_mps,
                state.turn_rate_rps,
                state.bank_rad,
            )
            if not _finite(*values):
                return f"non-finite state {state}"
        for report in self.link.traffic:
            obstacle = report.obstacle_at(self._now_s)
            if not _finite(
                obstacle.north_m, obstacle.east_m, obstacle.north_mps, obstacle.east_mps
            ):
                return f"non-finite obstacle {obstacle}"
        return None

    def rejected(self) -> int:
        c = self.link.counters
        return c.rx_bad + c.rx_rejected + c.rx_foreign

    def close(self) -> None:
        self.connection.close()
        self._peer.close()


class TrafficTarget:
    """The traffic source's receive path (``TrafficSource.handle`` -> ``advance_to_ms``)
    and the manager's ADS-B decode (a link fed ADS-B-heavy input)."""

    def __init__(self) -> None:
        traffic = _require("sim_vehicle.traffic")
        udp = _require("mavlayer.udp")
        geodesy = _require("mavlayer.geodesy")
        self.profile = Profile(
            TRAFFIC_SYSID, GCS_SYSID, GCS_COMPID, ("adsb", "adsb", "adsb", "system_time")
        )
        self._endpoint = udp.UdpEndpoint("127.0.0.1", 0)
        home = geodesy.Home(47.397742, 8.545594, 488.0)
        track = traffic.parse_track("2070,368,-20,-5") if hasattr(traffic, "parse_track") else None
        clock = _require("mavlayer.clock")
        self.source = traffic.TrafficSource(
            [track] if track else [], home, self._endpoint, wall=clock.SystemClock()
        )
        self.link = LinkTarget(templates=("adsb",))
        self._n = 0

    def feed(self, data: bytes) -> bool:
        self._n += 1
        if self._n % 2:
            return self.link.feed(data)
        t_ms = self.source.handle(data)
        return t_ms is not None and self.source.serve_step(t_ms)

    def check(self) -> str | None:
        return self.link.check()

    def rejected(self) -> int:
        return self.link.rejected() + self.source.codec.stats.rejected

    def close(self) -> None:
        self.link.close()
        self._endpoint.close()


class VehicleTarget:
    """``VehicleHost.handle_datagram`` then, as ``run_lockstep`` does, ``finish_lockstep``.

    Two hosts take the inputs alternately: one verifies signatures (FUZZ_KEY,
    unsigned HEARTBEAT allowed, as docs/mavlink-profile.md permits) and one does not. Each
    input also moves time one inner step, so the vehicles keep flying.
    """

    base_timestamp = 1

    def __init__(self) -> None:
        endpoint = _require("sim_vehicle.endpoint.host")
        vehicle_endpoint = _require("sim_vehicle.endpoint.vehicle_endpoint")
        fleet_mod = _require("sim_vehicle.dynamics.fleet")
        codec_mod = _require("mavlayer.codec")
        params = _require("sim_vehicle.endpoint.params")
        names = getattr(params.ParamTable(), "names", None)
        param_names = tuple(names()) if callable(names) else ()
        self.profile = Profile(VEHICLE_SYSID, GCS_SYSID, GCS_COMPID, VEHICLE_TEMPLATES, param_names)
        self.hosts = []
        for signed in (True, False):
            fleet = fleet_mod.Fleet(fleet_mod.VehicleConfig(), [fleet_mod.InitialState()])
            codec = codec_mod.MavlinkCodec(VEHICLE_SYSID, 1, timestamp_fn=lambda: 0)
            if signed:
                codec.setup_signing(FUZZ_KEY, allow_unsigned_callback=lambda msgid: msgid == 0)
            ident = vehicle_endpoint.VehicleIdentity(VEHICLE_SYSID, 47.397742, 8.545594, 488.0)
            cfg = fleet.config
            self.hosts.append(
                endpoint.VehicleHost(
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
        self._n += 1
        host = self.hosts[self._n % 2]
        link = host.endpoints[0]
        before = link.codec.stats.messages
        host.handle_datagram(data, self._addr)
        if host.pending_lockstep_ms() is not None:
            host.finish_lockstep()
        t0 = host.time_ms
        host.step_to_ms(t0 + host.dt_ms)
        if host.time_ms <= t0:
            self._bad = f"time did not advance past {t0} ms"
        link.take_outbox()
        return link.codec.stats.messages > before

    def check(self) -> str | None:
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
            if not (0.0 < float(f.airspeed_mps[0]) < 100.0):
                return f"airspeed {float(f.airspeed_mps[0])} m/s out of bounds"
            if abs(float(f.bank_rad[0])) > math.pi / 2:
                return f"bank {float(f.bank_rad[0])} rad out of bounds"
        return None

    def rejected(self) -> int:
        return sum(h.endpoints[0].rejected for h in self.hosts)

    def close(self) -> None:
        pass


class BridgeTarget:
    """The bridge's frame splitter and target reader (``FrameSplitter``, ``TargetReader``)."""

    def __init__(self) -> None:
        bridge = _require("mavform.supervision.bridge")
        self.profile = Profile(
            VEHICLE_SYSID, GCS_SYSID, GCS_COMPID, VEHICLE_TEMPLATES + MANAGER_TEMPLATES
        )
        self._bridge = bridge
        self.splitter = bridge.FrameSplitter()
        self.reader = bridge.TargetReader()
        self._bad = ""

    def feed(self, data: bytes) -> bool:
        frames = self.splitter.split(data)
        pos = 0
        for frame in frames:
            found = data.find(frame, pos)
            if found < 0:
                self._bad = "a split frame is not a byte-exact slice of its datagram"
            pos = max(pos, found + len(frame))
            self._bridge.frame_source(frame)
            target = self.reader.target_system(frame)
            if target is not None and not 0 <= target <= 255:
                self._bad = f"target_system {target} out of range"
        return bool(frames)

    def check(self) -> str | None:
        return self._bad or None

    def rejected(self) -> int:
        return self.splitter.skipped_bytes + self.splitter.truncated + self.reader.rejected

    def close(self) -> None:
        pass


TARGET_FACTORIES: dict[str, Callable[[], FuzzTarget]] = {
    "codec": CodecTarget,
    "vehicle": VehicleTarget,
    "link": LinkTarget,
    "traffic": TrafficTarget,
    "bridge": BridgeTarget,
}
"""Adding a target: a class with feed/check/rejected/close and one line here."""


# --- the driver ----------------------------------------------------------------


@dataclass
class TargetReport:
    """What one target went through."""

    target: str
    inputs: int = 0
    accepted: int = 0
    rejected: int = 0
    crashes: int = 0
    hangs: int = 0
    invariant_failures: int = 0
    wall_s: float = 0.0
    inputs_per_s: float = 0.0
    slowest_input_ms: float = 0.0
    stopped: str = ""
    categories: dict[str, int] = field(default_factory=dict)
    failures: list[dict[str, str]] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """Nothing crashed, hung or broke an invariant."""
        return self.crashes == 0 and self.hangs == 0 and self.invariant_failures == 0


def _on_alarm(_signum: int, _frame: object) -> None:
    raise FuzzTimeoutError


@contextlib.contextmanager
def _watchdog_installed() -> Iterator[bool]:
    """SIGALRM-based per-input watchdog (main thread on POSIX only)."""
    import threading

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
    """Feed ``count`` generated inputs to target ``name``; raises TargetUnavailableError.

    ``clock_probe``: only lockstep SYSTEM_TIME(0, T) with T far ahead, from
    any sender, signed or not (does one datagram freeze the target?).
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


CLOCK_PROBE_TARGETS = ("vehicle", "traffic")
CLOCK_PROBE_COUNT = 10


def run_all(names: list[str], count: int, seed: int) -> tuple[list[TargetReport], dict[str, str]]:
    """Run several targets; unavailable ones are returned as skipped with the reason.

    Lockstep participants also get a short hostile-clock probe (``<name>:clock``).
    """
    reports: list[TargetReport] = []
    skipped: dict[str, str] = {}
    for name in names:
        try:
            reports.append(run_target(name, count, seed))
            if name in CLOCK_PROBE_TARGETS:
                reports.append(
                    run_target(
                        name, CLOCK_PROBE_COUNT, seed, clock_probe=True, watchdog_s=1.0, max_hangs=3
                    )
                )
        except TargetUnavailableError as exc:
            skipped[name] = str(exc)
    return reports, skipped


def _table(reports: list[TargetReport], skipped: dict[str, str]) -> str:
    head = f"{'target':<14} {'inputs':>8} {'accepted':>9} {'rejected':>9} {'crashes':>8} "
    head += f"{'hangs':>6} {'invariant':>9} {'inputs/s':>9} {'slowest ms':>10}"
    lines = [head, "-" * len(head)]
    for r in reports:
        lines.append(
            f"{r.target:<14} {r.inputs:>8} {r.accepted:>9} {r.rejected:>9} {r.crashes:>8} "
            f"{r.hangs:>6} {r.invariant_failures:>9} {r.inputs_per_s:>9.0f} "
            f"{r.slowest_input_ms:>10.1f}"
        )
    for r in reports:
        if r.stopped:
            lines.append(f"{r.target:<14} {r.stopped}")
    for name, why in skipped.items():
        lines.append(f"{name:<14} skipped: {why}")
    for r in reports:
        for f in r.failures:
            lines.append(f"  {r.target} #{f['index']} [{f['category']}]: {f['what']}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """CLI entry point."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    choices = [*sorted(TARGET_FACTORIES), "vehicle", "bridge", "all"]
    parser.add_argument("--target", default="all", choices=sorted(set(choices)))
    parser.add_argument("--count", type=int, default=100_000, help="inputs per target")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=RESULTS_PATH)
    args = parser.parse_args(argv)
    if args.count <= 0:
        parser.error("--count must be positive")
    names = (
        ["codec", "vehicle", "link", "traffic", "bridge"] if args.target == "all" else [args.target]
    )
    known = [n for n in names if n in TARGET_FACTORIES]
    skipped_unknown = {n: "no harness for it yet" for n in names if n not in TARGET_FACTORIES}
    reports, skipped = run_all(known, args.count, args.seed)
    skipped.update(skipped_unknown)
    result = {
        "seed": args.seed,
        "count_per_target": args.count,
        "targets": {r.target: asdict(r) for r in reports},
        "skipped": skipped,
        "crashes": sum(r.crashes for r in reports),
        "hangs": sum(r.hangs for r in reports),
        "invariant_failures": sum(r.invariant_failures for r in reports),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(_table(reports, skipped))
    print(f"wrote {args.out}")
    return 0 if all(r.ok for r in reports) else 1


if __name__ == "__main__":
    sys.exit(main())
