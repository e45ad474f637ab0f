"""Hostile and plausible field values drawn from one seeded random generator."""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

FLOAT32_MAX = 3.4028234663852886e38
HOSTILE_FLOATS = (
    math.nan,
    math.inf,
    -math.inf,
    1e9,
    -1e9,
    FLOAT32_MAX,
    -FLOAT32_MAX,
    0.0,
    -0.0,
    1e-45,
    1e30,
)
"""Float values every parser must survive (all float32-packable)."""

INT_RANGES = {
    "b": (-(2**7), 2**7 - 1),
    "B": (0, 2**8 - 1),
    "h": (-(2**15), 2**15 - 1),
    "H": (0, 2**16 - 1),
    "i": (-(2**31), 2**31 - 1),
    "I": (0, 2**32 - 1),
    "q": (-(2**63), 2**63 - 1),
    "Q": (0, 2**64 - 1),
}
"""Range of each integer struct code."""


class Values:
    """Hostile and plausible field values from one random generator."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def chance(self, p: float) -> bool:
        """True with probability ``p``."""
        return bool(self.rng.random() < p)

    def pick(self, options: Sequence[Any]) -> Any:
        """One of ``options``."""
        return options[int(self.rng.integers(len(options)))]

    def f(self, plausible: float = 10.0, hostile: float = 0.35) -> float:
        """A float32-packable value: hostile with probability ``hostile``."""
        if self.chance(hostile):
            return float(self.pick(HOSTILE_FLOATS))
        return float(self.rng.normal(0.0, plausible))

    def i(self, code: str, plausible: tuple[int, int] | None = None) -> int:
        """An integer of struct code ``code``: extremes, zero, or uniform."""
        lo, hi = INT_RANGES[code]
        r = self.rng.random()
        if plausible is not None and r < 0.6:
            return int(self.rng.integers(plausible[0], plausible[1] + 1))
        if r < 0.8:
            return int(self.pick((lo, hi, 0, 1, lo + 1, hi - 1)))
        return int(
            self.rng.integers(lo, hi, endpoint=True, dtype=np.uint64 if code == "Q" else np.int64)
        )

    def raw(self, n: int) -> bytes:
        """``n`` random bytes."""
        return self.rng.bytes(n)

    def text(self, n: int, names: tuple[str, ...] = ()) -> bytes:
        """A char[n] field: a known name, printable junk, or raw bytes."""
        r = self.rng.random()
        if names and r < 0.5:
            return str(self.pick(names)).encode()[:n]
        if r < 0.8:
            k = int(self.rng.integers(0, n + 1))
            return bytes(self.rng.integers(32, 127, size=k, dtype=np.uint8).tolist())
        return self.raw(n)

    def struct_payload(self, fmt: str) -> bytes:
        """A payload of the struct layout ``fmt`` filled with hostile/plausible values."""
        values: list[object] = []
        for count_text, code in struct_items(fmt):
            count = int(count_text) if count_text else 1
            if code == "s":
                values.append(self.text(count))
            elif code in "fd":
                values.extend(self.f(1000.0, 0.4) for _ in range(count))
            elif code == "c":
                values.extend(self.raw(1) for _ in range(count))
            else:
                values.extend(self.i(code, (0, 10)) for _ in range(count))
        return struct.pack(fmt, *values)


def struct_items(fmt: str) -> Iterator[tuple[str, str]]:
    """(repeat count text, code) of each item of a struct format string."""
    digits = ""
    for ch in fmt.lstrip("<>=!@"):
        if ch.isdigit():
            digits += ch
        else:
            yield digits, ch
            digits = ""
