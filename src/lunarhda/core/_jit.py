"""The one place that decides how kernels are compiled, and that watches them compile.

``NUMBA_DISABLE_JIT=1`` makes every kernel plain Python (numba honours it itself);
the test suite runs the kernel tests once in that mode so that coverage and
tracebacks see the kernels' source.

Kernels are compiled lazily, on their first call, for the argument types of that call,
and cached on disk (``cache=True``): a command compiles only the kernels it runs, and a
later run loads them. Every compiled specialisation costs a full compilation, so the
public layer hands each kernel one set of types (C-contiguous float64 / int64 arrays,
Python ints and floats); ``lunarhda warmup`` fills the cache for every command at once.

Two numba habits compile a kernel that another kernel calls more than once, and the
kernels avoid them (``tests/test_coldstart.py`` counts the specialisations):

* a ``prange`` loop's index is ``uint64`` in the parallel loop but ``int64`` where numba
  first types the loop body, so a function called with it compiles twice: pass
  ``np.int64(r)``;
* a counter started at the literal ``0`` and passed to a jitted function is typed
  ``Literal[int](0)`` for a while, and numba compiles the callee for that type too:
  start it at ``np.int64(0)``. (Constants passed on purpose, such as ``_grad``'s axis,
  do specialise, once per value.)

``CompileWatch`` sees real compilations only (numba's ``numba:compile`` event fires on
a cache miss, not on a load): the command line uses it to say that it is compiling,
and which kernel, instead of quoting an estimate that the compilation makes wrong.
"""
from __future__ import annotations

import threading
import time

import numba
from numba.core import event as _event

__all__ = ["njit", "prange", "CompileWatch", "compile_watch", "kernel_name"]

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


def kernel_name(dispatcher) -> str:
    """``module.function`` of a dispatcher, without the ``lunarhda.`` prefix."""
    f = dispatcher.py_func
    return f"{f.__module__.removeprefix('lunarhda.')}.{f.__qualname__}"


class CompileWatch(_event.Listener):
    """Counts numba compilations (cache misses) in this process, from any thread.

    ``current()`` is the outermost kernel being compiled now (with the time it started),
    or None; ``log`` lists ``(kernel, seconds)`` of every finished outermost compilation
    (the kernels it calls compile inside it). Loading a kernel from the cache is not a
    compilation and is not seen.

    Examples
    --------
    >>> from lunarhda.core._jit import compile_watch
    >>> w = compile_watch()
    >>> n = w.count              # compilations so far in this process
    """

    def __init__(self):
        self._lock = threading.Lock()
        self._stack: list[tuple[str, float]] = []
        self.log: list[tuple[str, float]] = []
        self.count = 0              # every compilation, nested ones included

    def on_start(self, event):
        with self._lock:
            self._stack.append((kernel_name(event.data["dispatcher"]), time.monotonic()))

    def on_end(self, event):
        with self._lock:
            self.count += 1
            if self._stack:
                name, t0 = self._stack.pop()
                if not self._stack:
                    self.log.append((name, time.monotonic() - t0))

    def current(self) -> tuple[str, float] | None:
        with self._lock:
            return self._stack[0] if self._stack else None

    def seconds(self) -> float:
        """Seconds spent in finished outermost compilations."""
        with self._lock:
            return sum(s for _, s in self.log)


_WATCH: CompileWatch | None = None


def compile_watch() -> CompileWatch:
    """The process's one ``CompileWatch``, registered with numba on first use."""
    global _WATCH
    if _WATCH is None:
        _WATCH = CompileWatch()
        _event.register("numba:compile", _WATCH)
    return _WATCH
