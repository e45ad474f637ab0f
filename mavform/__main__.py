"""``python -m mavform``: the ``mavform`` command."""

from mavform.cli.main import console

console()
