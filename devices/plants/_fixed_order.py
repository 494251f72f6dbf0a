"""Fixed-order arithmetic for per-cycle code: the same bits on every x86-64 or arm64 CPU.

Why: numpy's ``@`` and ``dot`` on float arrays call BLAS, and OpenBLAS picks its
kernel per CPU (with it the summation order and whether products are fused);
numpy's reductions (``sum``, ``linalg.norm``) and transcendental ufuncs pick SIMD
paths per CPU. Either can move the last bit of a result, and one bit can cross a
quantisation boundary (a JR3 count, an ADC code, a motor step) and change a
frame. Python float arithmetic is IEEE double with one rounding per operation,
never fused, so a sum of products written out in a fixed order is the same on
every CPU (elementwise numpy ``+ - * /`` and ``sqrt`` are too; scalar
trigonometry goes through ``math``, i.e. libm).

Start-up code (designs, calibrations) may keep numpy, BLAS and LAPACK; these
helpers apply the fixed matrices it produces, and :func:`inverse` serves the
few matrices a plant derives while running.

An identical copy lives in ``devices/plants/`` and in ``controllers/`` (the
import rules let neither side import the other); ``tests/test_fixed_order.py``
keeps the two identical.
"""

from __future__ import annotations

import math
from typing import Callable, Sequence


def matvec(matrix) -> Callable[[Sequence[float]], tuple[float, ...]]:
    """``y = A x`` for a fixed small matrix A (copied now): a function of a sequence of
    floats returning a tuple. Row i is ``a_i0 x0 + a_i1 x1 + ...`` summed left to
    right, the entries compiled in as constants (repr round-trips a float exactly);
    zero entries are left out (for finite x they add only signed zeros)."""
    rows = [[float(v) for v in row] for row in matrix]
    n = len(rows[0]) if rows else 0
    if n == 0 or any(len(row) != n for row in rows):
        raise ValueError("matvec needs a non-empty rectangular matrix")
    if not all(math.isfinite(v) for row in rows for v in row):
        raise ValueError("matvec needs finite entries")
    names = [f"x{j}" for j in range(n)]
    sums = [
        " + ".join(f"{a!r} * {x}" for a, x in zip(row, names) if a != 0.0) or "0.0" for row in rows
    ]
    source = f"def product(x):\n    {', '.join(names)}, = x\n    return ({', '.join(sums)},)\n"
    scope: dict = {}
    exec(compile(source, "<fixed-order matvec>", "exec"), scope)
    return scope["product"]


def dot(a: Sequence[float], b: Sequence[float]) -> float:
    """``sum a_i b_i`` summed left to right (builtin ``sum`` changed its float
    algorithm in Python 3.12; this loop does not depend on the version)."""
    total = 0.0
    for u, v in zip(a, b):
        total += u * v
    return total


def inverse(matrix) -> list[list[float]]:
    """Inverse of a small square matrix by Gauss-Jordan elimination with partial
    pivoting, in a fixed order (for matrices a plant derives while running, where
    LAPACK would give CPU-dependent bits). ValueError if it is singular."""
    n = len(matrix)
    work = [
        [float(v) for v in row] + [1.0 if i == j else 0.0 for j in range(n)]
        for i, row in enumerate(matrix)
    ]
    for col in range(n):
        pivot = max(range(col, n), key=lambda r: abs(work[r][col]))
        if work[pivot][col] == 0.0:
            raise ValueError("matrix is singular")
        work[col], work[pivot] = work[pivot], work[col]
        lead = work[col]
        scale = 1.0 / lead[col]
        lead[:] = [v * scale for v in lead]
        for r in range(n):
            if r != col and work[r][col] != 0.0:
                row, factor = work[r], work[r][col]
                row[:] = [v - factor * p for v, p in zip(row, lead)]
    return [row[n:] for row in work]
