"""Designs every run computes the same way, computed once and shipped: scipy's exact bits.

Each vehicle host designs its inner loop at start (``design_nominal``: a ZOH,
a discrete Riccati and a discrete Lyapunov equation, ``scipy.linalg``), and the
manager's avoidance its impedance filter (``impedance_zoh``: one 3x3 ``expm``).
For the bundled airframes, rates and impedances the inputs, and so the results,
are the same every run, yet importing ``scipy.linalg`` costs each process about
0.15 s of its start (most of it scipy's array-API shim importing ``numpy.f2py``
and ``numpy.testing``), on the path to the first tick.

:data:`mavlayer.precomputed_table.TABLE` holds those results, written by
``tools/make_precomputed.py`` from the very scipy calls, as exact float hex.
:func:`lookup` finds an entry by the exact bytes of its inputs (any other input
is computed as before), so a run gives the same bits either way on the
platform that wrote it. ``tests/unit/test_precomputed.py`` recomputes every
entry with scipy and requires the same bits there (a scipy that computes
differently fails the test; then the table is written again).

scipy's last bits follow the CPU (BLAS and LAPACK kernels differ between
AVX-512 and AVX2 machines), so :data:`~mavlayer.precomputed_table.PLATFORM`
names the platform that wrote the table. Elsewhere the table's bits, not the
local scipy's, are the design: a run's bytes then do not depend on the local
BLAS, and the test requires every entry within :data:`RELATIVE_TOLERANCE` of
the local scipy's instead.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from typing import Literal

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def key_of(kind: str, inputs: Sequence[FloatArray | float | Sequence[float]]) -> str:
    """The table key of ``kind`` at ``inputs``: a digest of their float64 bytes and shapes."""
    digest = hashlib.sha256(kind.encode())
    for x in inputs:
        arr = np.ascontiguousarray(np.asarray(x, dtype=np.float64))
        digest.update(repr(arr.shape).encode())
        digest.update(arr.tobytes())
    return f"{kind}:{digest.hexdigest()[:32]}"


def lookup(
    kind: str, inputs: Sequence[FloatArray | float | Sequence[float]]
) -> list[FloatArray] | None:
    """The precomputed arrays of ``kind`` at exactly ``inputs`` (read-only), or None."""
    from mavlayer.precomputed_table import TABLE

    entry = TABLE.get(key_of(kind, inputs))
    return None if entry is None else decode(entry)


def decode(entry: Entry) -> list[FloatArray]:
    """A table value's arrays, read-only, each in the memory order it was computed in."""
    out: list[FloatArray] = []
    for shape, order_text, hexes in entry:
        order: Literal["C", "F"] = "F" if order_text == "F" else "C"
        flat = np.array([float.fromhex(h) for h in hexes], dtype=np.float64)
        arr = np.asarray(flat.reshape(shape, order=order), order=order)
        arr.setflags(write=False)
        out.append(arr)
    return out


Entry = list[tuple[tuple[int, ...], str, tuple[str, ...]]]
"""A table value: per array its shape, memory order ('C' or 'F', as computed: a product's
summation may follow the layout) and the exact float hex of each element in that order."""


def encode(arrays: Sequence[FloatArray]) -> Entry:
    """``arrays`` (each C- or F-contiguous) as a table value."""
    out: Entry = []
    for a in arrays:
        arr = np.asarray(a, dtype=np.float64)
        order: Literal["C", "F"]
        if arr.flags.c_contiguous:
            order = "C"
        elif arr.flags.f_contiguous:
            order = "F"
        else:
            raise ValueError("a precomputed array must be contiguous")
        values = np.ravel(arr, order=order)
        out.append((tuple(int(d) for d in arr.shape), order, tuple(float(v).hex() for v in values)))
    return out


RELATIVE_TOLERANCE = 1e-12
"""How far (relative to an array's largest magnitude) a table entry may lie from the local
scipy's on a platform other than the table's: last-bit differences of BLAS kernels are
up to 5e-14 (measured 2026-12-17: the AVX-512 machine's table on an AVX2 machine)."""


def off_by(made: FloatArray, read: FloatArray) -> float:
    """The largest element-wise distance between two arrays of one shape."""
    return float(np.max(np.abs(made - read), initial=0.0))


def close(made: FloatArray, read: FloatArray, tolerance: float = RELATIVE_TOLERANCE) -> bool:
    """``read`` is ``made`` up to ``tolerance`` of its largest magnitude, in the same layout."""
    return (
        made.shape == read.shape
        and made.dtype == read.dtype
        and made.strides == read.strides
        and bool(np.all(np.isfinite(read)))
        and off_by(made, read) <= tolerance * float(np.max(np.abs(made), initial=0.0))
    )
