"""Compatibility name for the old manager-side link module (``Home`` and ``LocalFrame`` only).

The link is now :mod:`mavform.link.session` (pure), :mod:`mavform.link.messages`,
:mod:`mavform.link.bring_up`, :mod:`mavform.link.transport` and
:mod:`mavform.link.connection`. ``sim_vehicle.traffic`` still imports the local
frame from here until it uses :mod:`mavlayer.geodesy`; remove this module then.
"""

from mavform.link.local_frame import Home, LocalFrame

__all__ = ["Home", "LocalFrame"]
