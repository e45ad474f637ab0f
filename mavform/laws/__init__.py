"""The formation laws: pure numerical cores of the outer loop (Liu et al. 2015, eq 2-13).

Leader-follower geometry (:mod:`~mavform.laws.geometry`, eq 2), the PI
formation law (:mod:`~mavform.laws.formation`, eq 8), the semi-rigid
avoidance (:mod:`~mavform.laws.avoidance`, eq 9-13), and the controller that
combines them for a whole formation (:mod:`~mavform.laws.controller`). They
know nothing of sockets, files or wall time.
"""
