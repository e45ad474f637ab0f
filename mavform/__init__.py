"""mavform: ground-side leader-follower formation manager over MAVLink 2.

Implements the outer loop of Liu et al., ICUAS 2015 (leader-follower PI law,
eq 2-8, and semi-rigid collision avoidance, eq 9-13) against simulated or real
vehicles, with supervision on a zenoh bus.
"""

__version__ = "0.1.0"
