"""The vehicle's dynamics: aircraft, discretisation, design, MRAC, faults, kinematics, fleet.

Pure numerical cores (numpy and scipy only): no sockets, no MAVLink, no wall time.
"""
