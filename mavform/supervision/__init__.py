"""Supervision over zenoh.

- :mod:`~mavform.supervision.ports`: what supervision needs of the ground loop;
- :mod:`~mavform.supervision.supervisor`: payloads, queryables, operator commands;
- :mod:`~mavform.supervision.bus`: the one bus interface and the zenoh bus;
- :mod:`~mavform.supervision.schema`: payload dataclasses and their JSON;
- :mod:`~mavform.supervision.commands`: operator commands, their MAC and replay window;
- :mod:`~mavform.supervision.watch`: the watcher's view model and rendering;
- :mod:`~mavform.supervision.bridge`: MAVLink over zenoh.
"""
