"""Airframes behind the one inner loop: names, errors, and the fleet factory.

A vehicle's guidance, reference model, MRAC (eq 14-18), eq 5 faults and
public API are the same whatever flies underneath; the airframe is the
plant:

- ``"linear"``: the paper's 8-state linear model (eq 4, sim_vehicle/dynamics/
  aircraft.py) with the eq 1 kinematics: :class:`~sim_vehicle.dynamics.fleet.Fleet`,
  the default, whose outputs for the paper's scenarios are unchanged;
- ``"jsbsim:MODEL"``: a JSBSim 6-DOF airframe (``small-uav``, this package's
  Aerosonde, or any model shipped with the ``jsbsim`` package, e.g. ``c172p``),
  with the inner loop designed on its own trim and linearisation:
  :class:`~sim_vehicle.dynamics.jsbsim_fleet.JsbsimFleet`.

A bad or unknown name raises :class:`AirframeError` (one line; command lines
turn it into exit code 2).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from mavlayer.errors import MavformError

if TYPE_CHECKING:
    from sim_vehicle.dynamics.fleet import Fleet, InitialState, VehicleConfig
    from sim_vehicle.dynamics.jsbsim_fleet import JsbsimOptions
    from sim_vehicle.dynamics.mixed_fleet import MixedFleet
    from sim_vehicle.dynamics.weather import Weather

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


def check_airframe(name: str) -> AirframeSpec:
    """:func:`parse_airframe`, and for JSBSim also that the model exists."""
    spec = parse_airframe(name)
    if spec.kind == "jsbsim":
        from sim_vehicle.dynamics.jsbsim_model import model_root

        assert spec.model is not None
        model_root(spec.model)
    return spec


def make_fleet(
    config: VehicleConfig,
    initial: Sequence[InitialState],
    airframe: str | Sequence[str] = LINEAR,
    *,
    weather: Weather | None = None,
    jsbsim: JsbsimOptions | None = None,
    vehicle_keys: Sequence[int] | None = None,
) -> Fleet | MixedFleet:
    """The fleet of ``initial`` vehicles on ``airframe``: one name for all, or one per vehicle.

    ``vehicle_keys`` (one int per vehicle, e.g. its MAVLink sysid) key each
    vehicle's turbulence stream: vehicle k draws from
    ``default_rng([weather.seed, key_k])``, so that a vehicle flies the same
    air whichever process hosts it and with whom (None: the keys 0..n-1 of
    this fleet's own order).

    Vehicles on the same airframe form one batched fleet; several airframes
    give a :class:`~sim_vehicle.dynamics.mixed_fleet.MixedFleet` over them.
    ``weather`` and ``jsbsim`` apply to JSBSim airframes only; with only the
    linear airframe they are an AirframeError (the linear model has no
    atmosphere), so that a misconfiguration is not silently ignored.
    """
    names = [airframe] * len(initial) if isinstance(airframe, str) else list(airframe)
    if len(names) != len(initial):
        raise AirframeError(f"{len(names)} airframes for {len(initial)} vehicles")
    if vehicle_keys is not None and len(vehicle_keys) != len(initial):
        raise AirframeError(f"{len(vehicle_keys)} vehicle keys for {len(initial)} vehicles")
    specs = [check_airframe(name) for name in names]
    groups: dict[str, list[int]] = {}
    for i, spec in enumerate(specs):
        groups.setdefault(spec.name, []).append(i)
    if set(groups) == {LINEAR}:
        if weather is not None and not weather.calm:
            raise AirframeError("wind and turbulence need a JSBSim airframe, not 'linear'")
        if jsbsim is not None:
            raise AirframeError("JSBSim options given for the 'linear' airframe")
    fleets = [
        (
            _single(
                config,
                [initial[i] for i in members],
                name,
                weather,
                jsbsim,
                None if vehicle_keys is None else [vehicle_keys[i] for i in members],
            ),
            members,
        )
        for name, members in groups.items()
    ]
    if len(fleets) == 1:
        return fleets[0][0]
    from sim_vehicle.dynamics.mixed_fleet import MixedFleet

    return MixedFleet(config, fleets)


def _single(
    config: VehicleConfig,
    initial: Sequence[InitialState],
    name: str,
    weather: Weather | None,
    jsbsim: JsbsimOptions | None,
    keys: Sequence[int] | None,
) -> Fleet:
    from sim_vehicle.dynamics.fleet import Fleet

    spec = parse_airframe(name)
    if spec.kind == LINEAR:
        return Fleet(config, initial)
    from sim_vehicle.dynamics.jsbsim_fleet import JsbsimFleet, JsbsimOptions

    assert spec.model is not None
    return JsbsimFleet(
        config,
        initial,
        spec.model,
        weather=weather,
        options=jsbsim or JsbsimOptions(),
        vehicle_keys=keys,
    )
