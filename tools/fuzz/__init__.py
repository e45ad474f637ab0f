"""Fuzz every parser that faces the network (issue 5, "Hostile input").

Targets (one module each, built by name through :data:`TARGET_FACTORIES`):
the codec's ``decode`` (``codec``), the vehicle's ``handle_datagram``
(``vehicle``), the manager link's receive path over a real loopback socket
(``link``), the traffic source's receive path with the manager's ADS-B
decode (``traffic``), and the bridge's frame splitter (``bridge``).

Inputs come from a deterministic :class:`Generator` (``numpy.random.default_rng``
of ``(seed, target)``); :func:`run_target` feeds them and counts crashes,
hangs and broken invariants (no exception escapes, no state turns NaN/inf,
the vehicle keeps flying, no datagram moves a clock more than the lockstep
jump limit). A target whose code is missing fails the run.

    python -m tools.fuzz --target all --count 100000 --seed 0

writes tools/results/fuzz.json and prints a table (:mod:`tools.fuzz.cli`).

Modules: :mod:`~tools.fuzz.frames` (hand-built MAVLink 2 frames and keys),
:mod:`~tools.fuzz.values` (hostile field values), :mod:`~tools.fuzz.templates`
(targeted messages and the :class:`Profile` of a target),
:mod:`~tools.fuzz.generator`, :mod:`~tools.fuzz.targets` (protocol and
registry), one ``*_target`` module per target, :mod:`~tools.fuzz.runner`
and :mod:`~tools.fuzz.cli`.
"""

from __future__ import annotations

from tools.fuzz.frames import FUZZ_KEY, WRONG_KEY, frame_v2
from tools.fuzz.generator import Generator, ordered_values
from tools.fuzz.runner import TargetReport, run_all, run_target
from tools.fuzz.targets import TARGET_FACTORIES, FuzzTarget, TargetUnavailableError
from tools.fuzz.templates import MANAGER_TEMPLATES, TEMPLATES, VEHICLE_TEMPLATES, Profile

__all__ = [
    "FUZZ_KEY",
    "MANAGER_TEMPLATES",
    "TARGET_FACTORIES",
    "TEMPLATES",
    "VEHICLE_TEMPLATES",
    "WRONG_KEY",
    "FuzzTarget",
    "Generator",
    "Profile",
    "TargetReport",
    "TargetUnavailableError",
    "frame_v2",
    "ordered_values",
    "run_all",
    "run_target",
]
