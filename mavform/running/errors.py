"""The error of the running layer: a run that cannot start or finish."""

from __future__ import annotations

from mavlayer.errors import MavformError


class RunError(MavformError):
    """A run could not be started or did not finish (the message says why, in one line)."""
