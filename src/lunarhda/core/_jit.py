"""The one place that decides how kernels are compiled.

``NUMBA_DISABLE_JIT=1`` makes every kernel plain Python (numba honours it itself);
the test suite runs the kernel tests once in that mode so that coverage and
tracebacks see the kernels' source.
"""
from __future__ import annotations

import numba

__all__ = ["njit", "prange"]

prange = numba.prange


def njit(*args, parallel: bool = False, **kwargs):
    """``numba.njit`` with the project's defaults (cached, fastmath off).

    fastmath stays off on purpose: NaN marks unknown cells everywhere, and
    fastmath lets LLVM assume that no NaN exists.

    Developers: numba's on-disk cache is invalidated by the timestamp of the file that
    defines a kernel, not by the files of the kernels it calls. After editing a kernel
    that another module's kernel calls (``core.lmeds`` is called from
    ``core.fastplanes``), delete the caches: ``find src -name '*.nb[ic]' -delete``.
    """
    kwargs.setdefault("cache", True)
    kwargs.setdefault("nogil", True)
    if args and callable(args[0]):
        return numba.njit(parallel=parallel, **kwargs)(args[0])
    return numba.njit(*args, parallel=parallel, **kwargs)
