"""The ``mavform`` command lines: they turn errors into one line and an exit code."""
