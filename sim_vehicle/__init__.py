"""sim_vehicle: simulated fixed-wing UAVs speaking MAVLink 2 over UDP.

The paper's 8-state linear aircraft (Liu et al., ICUAS 2015, Sec. IV) with
unicycle kinematics (eq 1), stuck-actuator faults (eq 5-6) and the onboard
direct adaptive MRAC (eq 14-18).
"""

__version__ = "0.1.0"
