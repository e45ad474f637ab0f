"""The vehicles' MAVLink 2 endpoint, one module per microservice (as MAVSDK cuts its own).

- ``host``: :class:`~sim_vehicle.endpoint.host.VehicleHost`, the fleet and its endpoints, the clock;
- ``vehicle_endpoint``: one vehicle's MAVLink state and outbox;
- ``dispatch``: datagram -> messages -> handler, addressing;
- ``commands``: COMMAND_LONG/INT, the command table, COMMAND_ACK;
- ``param_protocol``: PARAM_REQUEST_LIST/READ, PARAM_SET (``params``: the table itself);
- ``offboard``: arming, flight modes, setpoints, the setpoint-timeout failsafe;
- ``streams``: telemetry scheduling, message intervals (``telemetry``: the message builders);
- ``lockstep``: SYSTEM_TIME step requests and "done at T";
- ``failures``: MAV_CMD_INJECT_FAILURE and timed faults;
- ``status``: departure and signing-refusal STATUSTEXTs;
- ``ports``: the Protocols and handler signatures the services share; ``errors``;
- ``loops``: the thin UDP transport (real time, lockstep).

All but ``loops`` are pure: no sockets, no wall clock.
"""
