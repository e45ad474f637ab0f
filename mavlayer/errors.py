"""The one error base of the project.

Every error that ``mavlayer``, ``sim_vehicle`` or ``mavform`` raises on
purpose derives from :class:`MavformError`, so a command line (or a user's
program) can catch them all in one place and turn them into one clear line
and an exit code. Library code never prints or exits; it raises these.
Errors that callers also catch by their built-in kind keep it as a second
base (``class ScenarioError(MavformError, ValueError)``).
"""

from __future__ import annotations


class MavformError(Exception):
    """Base of every error raised on purpose by mavlayer, sim_vehicle and mavform."""
