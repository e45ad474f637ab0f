"""Set-up shared by every test: the Hypothesis profile.

Hypothesis runs derandomised (``derandomize=True``: the examples depend
only on the test, not on a random seed), so a failure in CI is the same
failure on a laptop. The examples database is off, so what one run found
does not change what the next one tries. Select another profile with
``--hypothesis-profile`` (e.g. a random exploration run: register one with
``derandomize=False`` and ``print_blob=True``).
"""

from __future__ import annotations

from hypothesis import settings

settings.register_profile("mavform", derandomize=True, database=None, print_blob=True)
settings.load_profile("mavform")
