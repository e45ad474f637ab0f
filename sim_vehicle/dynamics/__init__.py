"""The vehicle's dynamics: aircraft, discretisation, design, MRAC, faults, kinematics, fleet.

Airframes (airframe.py): the paper's linear model (fleet.py, the default) or a
JSBSim 6-DOF airframe (jsbsim_model.py, jsbsim_fleet.py; aircraft_data/ holds
small-uav), behind the same inner loop; mixed_fleet.py for one per vehicle.
Numerical cores (numpy and scipy; JSBSim for the nonlinear airframe): no
sockets, no MAVLink, no wall time.
"""
