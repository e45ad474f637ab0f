"""The endpoint's one error: a host configured wrongly (never raised for bad MAVLink input)."""

from __future__ import annotations

from mavlayer.errors import MavformError


class EndpointError(MavformError):
    """The host was configured wrongly (sysids, sizes); never raised for bad input."""
