"""Airframe names: ``linear`` (the paper's model) and ``jsbsim:MODEL``, parsed; their error.

The lowest module of the airframe seam: the airframes themselves
(:mod:`~sim_vehicle.dynamics.jsbsim_model`, :mod:`~sim_vehicle.dynamics.jsbsim_fleet`)
raise :class:`AirframeError`, and :mod:`~sim_vehicle.dynamics.airframe` builds a fleet
from a name.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from mavlayer.errors import MavformError

LINEAR = "linear"
"""The paper's linear airframe."""
JSBSIM_PREFIX = "jsbsim:"
"""Prefix of a JSBSim airframe name."""
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")


class AirframeError(MavformError, ValueError):
    """An airframe name that is malformed or unknown, or an airframe that cannot fly as asked."""


@dataclass(frozen=True)
class AirframeSpec:
    """A parsed airframe name."""

    kind: str
    """"linear" or "jsbsim"."""
    model: str | None = None
    """JSBSim model name (kind "jsbsim" only)."""

    @property
    def name(self) -> str:
        """The name it was parsed from, normalised ("linear", "jsbsim:small-uav")."""
        return LINEAR if self.kind == LINEAR else f"{JSBSIM_PREFIX}{self.model}"


def parse_airframe(name: str) -> AirframeSpec:
    """ "linear" or "jsbsim:MODEL" -> :class:`AirframeSpec`; AirframeError if malformed.

    Only the form is checked here; :func:`check_airframe` also looks the model up.
    """
    if not isinstance(name, str):
        raise AirframeError(f"airframe must be a string, got {name!r}")
    text = name.strip()
    if text == LINEAR:
        return AirframeSpec(LINEAR)
    if text.startswith(JSBSIM_PREFIX):
        model = text[len(JSBSIM_PREFIX) :]
        if not _NAME.fullmatch(model):
            raise AirframeError(f"bad JSBSim model name in airframe {name!r}")
        return AirframeSpec("jsbsim", model)
    raise AirframeError(f"unknown airframe {name!r} (use 'linear' or 'jsbsim:MODEL')")
