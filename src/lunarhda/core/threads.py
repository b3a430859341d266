"""How many threads the parallel kernels use for a grid of a given size.

numba's parallel kernels split their outer loop over a pool of threads and wait for the
slowest. On a small grid (a 128^2 flash frame) each kernel call is a few hundred
microseconds of work, and when another process holds one of the cores the thread that
lands there arrives late at every join. ``benchmarks/bench_frame.py`` on this project's
2-core machine (2026-12-22, medians, one process): the default frame (P(safe) on) took
103 ms on one thread with the other core idle or busy alike, and 78 ms idle but 132 ms
busy on the pool of two; the thesis chain alone 40-45 ms on one thread, 29 ms idle and
112 ms busy on two. One thread costs a quarter of the frame on an idle machine and keeps
the frame time the same when the machine is shared, which is what a frame budget needs.
Grids below ``SMALL_GRID_CELLS`` therefore run every kernel on the calling thread;
larger ones use numba's pool.

``numba.set_num_threads`` is thread-local, so a run inside a worker thread (the command
line's interruptible runner, a Dask worker) changes only its own thread.
"""
from __future__ import annotations

import contextlib

import numba

__all__ = ["SMALL_GRID_CELLS", "kernel_threads"]

#: grids with fewer cells run their kernels on one thread (module docstring)
SMALL_GRID_CELLS = 300 * 300


@contextlib.contextmanager
def kernel_threads(n_cells: int):
    """Run the enclosed kernels on one thread when ``n_cells < SMALL_GRID_CELLS``."""
    if n_cells >= SMALL_GRID_CELLS:
        yield
        return
    before = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(before)
