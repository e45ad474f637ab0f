"""The manager's MAVLink link to each vehicle.

- :mod:`~mavform.link.session`: :class:`~mavform.link.session.VehicleSession`, the pure
  session with one vehicle (datagrams in -> state and events; commands -> datagrams);
- :mod:`~mavform.link.messages`: message mapping (telemetry -> VehicleState, ADS-B ->
  traffic, setpoints and commands -> messages);
- :mod:`~mavform.link.bring_up`: the ARM -> OFFBOARD state machine;
- :mod:`~mavform.link.wire`: the filter seam, per-link counters, frames -> datagrams;
- :mod:`~mavform.link.local_frame`: the scenario's NED frame, one point at a time;
- :mod:`~mavform.link.transport`: the transport interface and UDP;
- :mod:`~mavform.link.connection`: a session on a transport;
- :mod:`~mavform.link.impairment`: loss, delay, reordering, outages (the filter seam).
"""
