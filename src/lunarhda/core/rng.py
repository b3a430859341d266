"""Counter-based random draws for kernels that run in parallel.

A kernel that loops over cells with ``prange`` cannot share one sequential random
stream without making the result depend on the thread schedule. Instead every draw is
a pure function of ``(key, cell, draw)``: ``key`` is a 32-bit integer taken once from
the caller's ``numpy.random.Generator``, so one seed still fixes everything, and the
result is identical for any number of threads or workers.

The mixer is Chris Wellons' ``lowbias32`` (public domain, "Hash Prospector",
2018). Every product is split into 16-bit halves so that all intermediate values stay
below 2**63: the same integers come out of numba (int64, wrapping) and of plain Python
(unbounded ints, under ``NUMBA_DISABLE_JIT=1``).
"""
from __future__ import annotations

from ._jit import njit

MASK32 = 0xFFFFFFFF


@njit
def mul32(x: int, c: int) -> int:
    """``(x * c) mod 2**32`` for 32-bit ``x`` and ``c`` without int64 overflow."""
    lo = x * (c & 0xFFFF)
    hi = ((x * (c >> 16)) & 0xFFFF) << 16
    return (lo + hi) & 0xFFFFFFFF


@njit
def lowbias32(x: int) -> int:
    """Bijective 32-bit integer mixer (Wellons' lowbias32)."""
    x &= 0xFFFFFFFF
    x ^= x >> 16
    x = mul32(x, 0x7FEB352D)
    x ^= x >> 15
    x = mul32(x, 0x846CA68B)
    x ^= x >> 16
    return x


@njit
def cell_stream(key: int, cell: int) -> int:
    """Per-cell stream state from the campaign key and the cell's linear index."""
    return lowbias32((key ^ lowbias32(cell & 0xFFFFFFFF)) + (cell >> 32))


@njit
def draw_u32(state: int, counter: int) -> int:
    """The ``counter``-th 32-bit draw of a stream."""
    return lowbias32((state + mul32(counter & 0xFFFFFFFF, 0x9E3779B9)) & 0xFFFFFFFF)


@njit
def distinct_triple(state: int, draw: int, n: int):
    """Three distinct indices in ``[0, n)``, uniform over unordered triples; n >= 3."""
    i = draw_u32(state, 3 * draw) % n
    j = draw_u32(state, 3 * draw + 1) % (n - 1)
    if j >= i:
        j += 1
    k = draw_u32(state, 3 * draw + 2) % (n - 2)
    a = min(i, j)
    b = max(i, j)
    if k >= a:
        k += 1
    if k >= b:
        k += 1
    return i, j, k
