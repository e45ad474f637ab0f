"""The vehicles' MAVLink 2 endpoint: telemetry, commands, parameters, setpoints, lockstep."""
