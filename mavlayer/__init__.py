"""mavlayer: the layer both sides of mavform stand on.

The simulated vehicles (``sim_vehicle``) and the ground-side manager
(``mavform``) both speak MAVLink 2 and share a few physical facts. This
package owns them once: the codec and framing (:mod:`mavlayer.codec`), the
MAVLink profile constants (:mod:`mavlayer.profile`), the UDP endpoint
(:mod:`mavlayer.udp`), signing key files (:mod:`mavlayer.keyfile`), flight
modes (:mod:`mavlayer.modes`), the clock (:mod:`mavlayer.clock`), geodesy
(:mod:`mavlayer.geodesy`), flight physics facts (:mod:`mavlayer.flight`) and
the error base every package error derives from (:mod:`mavlayer.errors`).
It imports nothing from ``mavform`` or ``sim_vehicle``.
"""
