"""The set-up's objects kept out of the cyclic garbage collector's passes during a flight.

CPython's full collections walk every container object the process holds.
After set-up that is mostly what never dies while the process flies (modules,
numpy, pyproj and zenoh bindings, sessions, the vehicles' models). At 250
UAVs in real time the manager ran 31 full collections in a 40 s flight,
63-90 ms each (1.97 s in all, with a 50 ms tick), every one of them finding
nothing to free. :func:`frozen_setup` moves what exists when the flight starts
into the collector's permanent generation (``gc.freeze``, O(1)), so a full
collection walks only what the flight made, and gives it back
(``gc.unfreeze``) when the flight ends: a process that flies several runs, a
test session, does not keep a run's objects frozen. No value changes, only when
the collector looks; cycles made during set-up are freed after the flight.
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def frozen_setup() -> Iterator[None]:
    """Within the block, full collections skip every object that existed before it."""
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()
