"""Helpers and a pytest plugin for users' own loopback SITL tests (docs/testing-plugin.md).

- :mod:`~mavform.testing.plugin`: the fixtures (``mavform_vehicle``,
  ``mavform_fleet``, ``mavform_client``, ``mavform_run``, ``mavform_signing_key``),
  registered with pytest on install;
- :mod:`~mavform.testing.vehicles`: ``sim-vehicle`` processes on free loopback
  ports (:func:`start_vehicle`, :func:`start_fleet`, :func:`start_sim_vehicle`);
- :mod:`~mavform.testing.client`: :class:`MavClient`, a GCS-like MAVLink 2
  client with bounded waits on messages and on simulation time;
- :mod:`~mavform.testing.runs`: :func:`fly` a scenario, in-process or end to
  end, with the paper's law or a user's -> :class:`RunRecord`;
- :mod:`~mavform.testing.assertions`: :func:`assert_separation_kept`,
  :func:`assert_in_slot`, :func:`assert_fault_recovered`.

The names below are loaded on first use (``from mavform.testing import fly``),
so that pytest loading the plugin imports nothing heavy.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "MavClient": "mavform.testing.client",
    "SitlVehicle": "mavform.testing.vehicles",
    "SitlFleet": "mavform.testing.vehicles",
    "fault": "mavform.testing.vehicles",
    "start_vehicle": "mavform.testing.vehicles",
    "start_fleet": "mavform.testing.vehicles",
    "start_sim_vehicle": "mavform.testing.vehicles",
    "RunRecord": "mavform.testing.runs",
    "fly": "mavform.testing.runs",
    "assert_separation_kept": "mavform.testing.assertions",
    "assert_in_slot": "mavform.testing.assertions",
    "assert_fault_recovered": "mavform.testing.assertions",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'mavform.testing' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
