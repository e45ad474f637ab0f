"""``python -m mavform``: the ``mavform`` command."""

import sys

from mavform.cli.main import main

sys.exit(main())
