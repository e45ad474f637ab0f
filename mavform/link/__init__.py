"""The manager's MAVLink link to each vehicle, and the impairment seam on it."""
