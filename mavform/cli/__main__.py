"""``python -m mavform.cli``: the ``mavform`` command."""

from mavform.cli.main import console

console()
