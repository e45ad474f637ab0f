"""Running scenarios.

- :mod:`~mavform.running.options`: :class:`~mavform.running.options.RunOptions`;
- :mod:`~mavform.running.runner`: one run end to end (and the command lines it starts);
- :mod:`~mavform.running.processes`: start, read ports, stop the child processes;
- :mod:`~mavform.running.respawn`: restart a crashed vehicle;
- :mod:`~mavform.running.vehicles`: the scenario -> VehicleConfig mapping, start states;
- :mod:`~mavform.running.manager`: the ground loop;
- :mod:`~mavform.running.lockstep`: waiting for the participants' "done at T";
- :mod:`~mavform.running.recording`: each tick's rows and avoidance events;
- :mod:`~mavform.running.inprocess`: a scenario flown without MAVLink;
- :mod:`~mavform.running.demo`: the paper's two scenarios beside the paper;
- :mod:`~mavform.running.errors`: :class:`~mavform.running.errors.RunError`.
"""
