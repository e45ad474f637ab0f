"""Connection strings and the stream framer (pure: no sockets, no ports opened)."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mavform.link.endpoints import EndpointError, LinkEndpoint, parse_endpoint
from mavform.link.transports import StreamFramer
from mavlayer.codec import MavlinkCodec


def test_connection_strings() -> None:
    assert parse_endpoint("tcpout://127.0.0.1:5760") == LinkEndpoint("tcpout", "127.0.0.1", 5760)
    assert parse_endpoint("127.0.0.1:14550") == LinkEndpoint("udpout", "127.0.0.1", 14550)
    assert parse_endpoint("udpin://127.0.0.1:0").port == 0
    serial = parse_endpoint("serial:///dev/ttyUSB0:57600")
    assert (serial.device, serial.baud, serial.is_stream) == ("/dev/ttyUSB0", 57600, True)
    assert str(serial) == "serial:///dev/ttyUSB0:57600"
    assert parse_endpoint("tcpout://10.0.0.2:5760", allow_remote=True).host == "10.0.0.2"
    for bad, why in (
        ("tcpout://10.0.0.2:5760", "not loopback"),
        ("ftp://127.0.0.1:21", "unknown scheme"),
        ("tcpout://127.0.0.1:0", "out of range"),
        ("tcpout://127.0.0.1:x", "not a number"),
        ("serial:///dev/ttyUSB0:12345", "baud"),
        ("serial://ttyUSB0:57600", "expected serial"),
    ):
        with pytest.raises(EndpointError, match=why):
            parse_endpoint(bad)


def _frames() -> list[bytes]:
    codec = MavlinkCodec(1, 1)
    msgs = [
        mavlink2.MAVLink_heartbeat_message(1, 12, 0, 0, 4, 3),
        mavlink2.MAVLink_system_time_message(0, 1234),
        mavlink2.MAVLink_attitude_message(5, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0),
    ]
    return [codec.encode(m) for m in msgs]


def test_framer_cuts_a_stream_fed_byte_by_byte() -> None:
    frames = _frames()
    framer = StreamFramer()
    out: list[bytes] = []
    for byte in b"".join(frames):
        out += framer.feed(bytes([byte]))
    assert out == frames and framer.counters.dropped_bytes == 0


def test_framer_resynchronises_after_noise_and_a_broken_frame() -> None:
    a, b, c = _frames()
    broken = bytearray(b)
    broken[-1] ^= 0xFF  # bad CRC
    noise = b"\x00\x11\xfd\x03garbage"  # includes a false start marker
    framer = StreamFramer()
    out = framer.feed(noise + a + bytes(broken) + c)
    assert out == [a, c]
    assert framer.counters.dropped_bytes >= len(noise) + 1
