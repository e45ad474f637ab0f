"""Where a vehicle is reached: connection strings in the style of MAVSDK and mavlink-router.

``udpout://HOST:PORT``
    send to a vehicle listening there (the simulated vehicle; ``HOST:PORT`` alone means this).
``udpin://HOST:PORT``
    listen there for a vehicle that sends to us (PX4 SITL's or a radio's UDP output);
    replies go to whoever sent last.
``tcpout://HOST:PORT``
    connect to a vehicle serving TCP (ArduPilot SITL on 5760 + 10 x instance, a TCP bridge).
``tcpin://HOST:PORT``
    listen for one vehicle (or bridge) connecting to us.
``serial:///dev/ttyUSB0:57600``
    a serial port (telemetry radio) at a baud rate, through pyserial.

Pure: :func:`parse_endpoint` only checks the text; the transports that open
them are :mod:`mavform.link.transports`. Addresses other than loopback are
refused unless ``allow_remote`` (the project's default, as for UDP).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from mavlayer.errors import MavformError

Scheme = Literal["udpin", "udpout", "tcpin", "tcpout", "serial"]
SCHEMES: tuple[Scheme, ...] = ("udpin", "udpout", "tcpin", "tcpout", "serial")
"""The connection-string schemes."""
BAUD_RATES = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 921600, 1500000)
"""Serial rates accepted (telemetry radios: 57600 or 115200)."""


class EndpointError(MavformError, ValueError):
    """A connection string that cannot be used; the message says why."""


@dataclass(frozen=True)
class LinkEndpoint:
    """One parsed connection string."""

    scheme: Scheme
    """How: ``udpin``, ``udpout``, ``tcpin``, ``tcpout`` or ``serial``."""
    host: str = ""
    """Address (network schemes)."""
    port: int = 0
    """Port (network schemes; 0 for ``udpin``/``tcpin``: a free one)."""
    device: str = ""
    """Serial device path (``serial``)."""
    baud: int = 0
    """Serial rate, baud (``serial``)."""

    @property
    def is_stream(self) -> bool:
        """TCP and serial carry a byte stream (frames are cut out of it), UDP datagrams."""
        return self.scheme in ("tcpin", "tcpout", "serial")

    def __str__(self) -> str:
        if self.scheme == "serial":
            return f"serial://{self.device}:{self.baud}"
        return f"{self.scheme}://{self.host}:{self.port}"


def _host_port(text: str, where: str, allow_zero: bool) -> tuple[str, int]:
    host, colon, port_text = text.rpartition(":")
    if not colon or not host:
        raise EndpointError(f"{where}: expected HOST:PORT")
    host = host.strip("[]")
    try:
        port = int(port_text)
    except ValueError:
        raise EndpointError(f"{where}: port {port_text!r} is not a number") from None
    if not (0 if allow_zero else 1) <= port < 65536:
        raise EndpointError(f"{where}: port {port} out of range")
    return host, port


def is_loopback_host(host: str) -> bool:
    """127.0.0.0/8, ::1 or ``localhost``."""
    return host.startswith("127.") or host in ("::1", "localhost")


def parse_endpoint(text: str, *, allow_remote: bool = False) -> LinkEndpoint:
    """A connection string -> :class:`LinkEndpoint`; a bare ``HOST:PORT`` is ``udpout``.

    Raises :class:`EndpointError` naming what is wrong.
    """
    where = repr(text)
    scheme_text, sep, rest = text.partition("://")
    if not sep:
        scheme_text, rest = "udpout", text
    if scheme_text not in SCHEMES:
        known = ", ".join(SCHEMES)
        raise EndpointError(f"{where}: unknown scheme {scheme_text!r} (one of {known})")
    scheme: Scheme = scheme_text
    if scheme == "serial":
        device, colon, baud_text = rest.rpartition(":")
        if not colon or not device.startswith("/"):
            raise EndpointError(f"{where}: expected serial:///dev/DEVICE:BAUD")
        try:
            baud = int(baud_text)
        except ValueError:
            raise EndpointError(f"{where}: baud {baud_text!r} is not a number") from None
        if baud not in BAUD_RATES:
            raise EndpointError(f"{where}: baud {baud} (one of {', '.join(map(str, BAUD_RATES))})")
        return LinkEndpoint("serial", device=device, baud=baud)
    host, port = _host_port(rest, where, allow_zero=scheme in ("udpin", "tcpin"))
    if not allow_remote and not is_loopback_host(host):
        raise EndpointError(f"{where}: {host} is not loopback (allow remote addresses first)")
    return LinkEndpoint(scheme, host=host, port=port)
