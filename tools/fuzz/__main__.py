"""``python -m tools.fuzz`` (see :mod:`tools.fuzz.cli`)."""

from __future__ import annotations

import sys

from tools.fuzz.cli import main

sys.exit(main())
