"""Dask clusters for campaigns and region maps: start one, or connect to one, safely.

``dask_client(workers=..., scheduler=...)`` is a context manager yielding a
``distributed.Client``: a ``LocalCluster`` of single-threaded worker processes on this
machine, or the existing cluster at ``scheduler``. Before Dask touches an external
address it is probed with a plain socket and a timeout: a closed port, a silent server,
or one that does not speak Dask's protocol (a Dask scheduler sends a small length-prefixed
handshake as soon as a client connects) is refused in a few seconds with one line, where
Dask itself would wait minutes or try to allocate what garbage bytes declare.
"""
from __future__ import annotations

import contextlib
import logging
import os
import socket
import struct
import sys
from urllib.parse import urlparse

from ._validate import positive, positive_int
from .io.errors import InputError, require

__all__ = ["probe_scheduler", "dask_client", "quiet_dask", "worker_environ", "MALLOC_ENV",
           "child_processes", "kill_processes"]

_HANDSHAKE_MAX = 1 << 20  # a Dask handshake is a few hundred bytes of msgpack


def probe_scheduler(address: str, timeout_s: float = 5.0) -> str:
    """Check that ``address`` (``tcp://host:port`` or ``host:port``) is a Dask scheduler.

    Returns the normalised ``tcp://host:port``; raises ``InputError`` otherwise.
    """
    positive("timeout_s", timeout_s)
    text = address if "://" in address else f"tcp://{address}"
    u = urlparse(text)
    if u.scheme != "tcp":
        raise InputError(f"--scheduler {address!r}: only tcp://HOST:PORT addresses are supported")
    try:
        host, port = u.hostname, u.port
    except ValueError:
        host, port = None, None
    if not host or not port:
        raise InputError(f"--scheduler {address!r}: expected tcp://HOST:PORT")
    try:
        with socket.create_connection((host, port), timeout=timeout_s) as sock:
            sock.settimeout(timeout_s)
            head = _recv(sock, 8)
            (n,) = struct.unpack("<Q", head)
            if not 0 < n <= _HANDSHAKE_MAX:
                raise InputError(f"--scheduler {address}: the server there does not speak Dask's protocol "
                                 f"(its first message declares {n} bytes)")
            _recv(sock, n)
    except socket.timeout:
        raise InputError(f"--scheduler {address}: no Dask scheduler answered within {timeout_s:g} s "
                         "(is that the scheduler's port?)") from None
    except (ConnectionError, OSError) as exc:
        if isinstance(exc, InputError):
            raise
        raise InputError(f"--scheduler {address}: cannot connect ({exc.strerror or exc})") from None
    return f"tcp://{host}:{port}"


def _recv(sock, n: int) -> bytes:
    buf = b""
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        if not chunk:
            raise ConnectionError("the server closed the connection")
        buf += chunk
    return buf


def quiet_dask():
    """Silence Dask's and Tornado's loggers (used when stopping on Ctrl-C)."""
    for name in ("distributed", "tornado", "asyncio"):
        logging.getLogger(name).setLevel(logging.CRITICAL + 1)


def local_workers(n) -> int:
    """Worker processes for a LocalCluster on this machine: 1 to 4 per core (each is a
    process of a few hundred MB; more only thrash). Raises ValueError naming the value."""
    n = positive_int("workers", n, 1)
    cap = 4 * (os.cpu_count() or 1)
    if n > cap:
        raise ValueError(f"workers must be at most {cap} on this machine ({os.cpu_count()} cores, "
                         f"4 worker processes per core), got {n}")
    return n


@contextlib.contextmanager
def dask_client(*, workers: int | None = None, scheduler: str | None = None, timeout_s: float = 10.0):
    """A ``distributed.Client`` on a new LocalCluster or on ``scheduler`` (see module doc).

    ``workers`` = worker processes of the LocalCluster (default one per core), each
    single-threaded, started with malloc settings that keep freed memory for the next
    task instead of Dask's (``worker_environ``).
    Closing is quiet and bounded in time, also after Ctrl-C.
    """
    require("distributed", "campaign", "running on Dask")
    from dask.distributed import Client, LocalCluster

    cluster = None
    client = None
    before = child_processes()
    # processes killed on Ctrl-C leave semaphores that multiprocessing's resource tracker
    # (a child that inherits these options) would report on our stderr at exit
    warn = "ignore::UserWarning:multiprocessing.resource_tracker"
    if warn not in sys.warnoptions:
        sys.warnoptions.append(warn)
    try:
        if scheduler is not None:
            addr = probe_scheduler(scheduler, min(timeout_s, 5.0))
            try:
                client = Client(addr, timeout=timeout_s)
            except OSError as exc:
                raise InputError(f"--scheduler {scheduler}: {' '.join(str(exc).split())}") from None
        else:
            import dask

            n = workers if workers is not None else (os.cpu_count() or 1)
            env = worker_environ()
            # Dask's nannies put these into this process's own environment before they
            # spawn a worker (and take any value found there over the config's): ours are
            # for the workers only, so this process's are put back once they are up
            saved = {k: os.environ.get(k) for k in env}
            try:
                with dask.config.set({"distributed.nanny.pre-spawn-environ": env,
                                      **_QUIET_WORKERS}):
                    # no dashboard; the scheduler's small HTTP server (health routes) on a
                    # free port, so that another cluster on this machine (port 8787) is no issue
                    cluster = LocalCluster(n_workers=local_workers(n), threads_per_worker=1,
                                           processes=True, dashboard_address=":0",
                                           scheduler_kwargs={"dashboard": False},
                                           silence_logs=logging.ERROR)
            finally:
                for k, v in saved.items():
                    if v is None:
                        os.environ.pop(k, None)
                    else:
                        os.environ[k] = v
            client = Client(cluster)
            # Ctrl-C at a terminal reaches the whole process group: our workers leave it to
            # this process (which kills them at once, below) instead of each dying on its
            # own with a traceback and the scheduler logging their loss
            client.run(_ignore_interrupt)
        yield client
    except KeyboardInterrupt:
        # Ctrl-C must stop us within a second: no graceful shutdown, kill the processes
        # this cluster started (and only those) and let the interrupt go on
        quiet_dask()
        kill_processes(child_processes() - before)
        client = cluster = None
        raise
    except BaseException:
        quiet_dask()
        raise
    finally:
        with contextlib.suppress(Exception):
            if client is not None:
                client.close(timeout=2)
        with contextlib.suppress(Exception):
            if cluster is not None:
                cluster.close(timeout=2)


def _ignore_interrupt():
    """On one of our LocalCluster's workers (its event loop runs in the main thread)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


#: our LocalClusters' settings. Dask's sampling profiler (every 10 ms) and GIL monitor
#: take a few per cent of a core from each worker whose tasks are long numba kernels; we
#: never read their reports
_QUIET_WORKERS = {"distributed.worker.profile.enabled": False,
                  "distributed.admin.system-monitor.gil.enabled": False,
                  # one task per single-threaded worker at a time: a task queued behind a
                  # long one on a busy worker would wait while another worker idles, and
                  # priorities then decide what runs next (regionmap's write pass)
                  "distributed.scheduler.worker-saturation": 1.0}


#: glibc malloc settings of our workers (``worker_environ``): arrays up to 32 MiB (glibc's
#: largest mmap threshold on 64-bit) come from the heap, and up to 1 GiB of freed heap is
#: kept for the next task instead of being handed back to the kernel
MALLOC_ENV = {"MALLOC_MMAP_THRESHOLD_": str(32 << 20), "MALLOC_TRIM_THRESHOLD_": str(1 << 30)}


def worker_environ() -> dict:
    """Dask's worker environment, with our malloc settings (``MALLOC_ENV``) in place of
    Dask's ``MALLOC_TRIM_THRESHOLD_=65536``.

    Dask's value hands freed memory back to the OS at once and freezes glibc's dynamic
    mmap threshold: every large array is then a fresh mapping that page-faults on first
    touch, and ``regionmap``'s plane fits ran 2.2x slower (measured at 2048^2). Without
    it, glibc's dynamic threshold still gives back and maps afresh most of a tile's
    arrays (a 1024^2 tile's: 9 MB each, about 160 MB a task): 40 000 page faults and 20 %
    of a planes task's time in the kernel zeroing pages, the part of the work that a
    second core shares worst. With ``MALLOC_ENV`` the next task reuses the memory:
    planes tasks 14-17 % faster in one process (8192^2 tiles, 1.2 M page faults -> 2 000),
    for a worker's resident memory staying at its largest task's heap (a few hundred
    MB) between tasks. Arrays above 32 MiB (a 16 384-wide band's) are still mappings.
    """
    import dask

    env = {k: str(v) for k, v in (dask.config.get("distributed.nanny.pre-spawn-environ", {})
                                  or {}).items() if v is not None}
    env.update(MALLOC_ENV)
    return env


def child_processes() -> set[int]:
    """Our Dask worker processes (spawned); not multiprocessing's resource tracker."""
    import psutil

    out = set()
    try:
        for c in psutil.Process().children(recursive=True):
            with contextlib.suppress(psutil.Error):
                if "resource_tracker" not in " ".join(c.cmdline()):
                    out.add(c.pid)
    except psutil.Error:  # pragma: no cover
        pass
    return out


def kill_processes(pids: set[int]):
    """Kill these processes (``child_processes`` of a cluster start) and wait up to 1 s."""
    import psutil

    procs = []
    for pid in pids:
        with contextlib.suppress(psutil.Error):
            p = psutil.Process(pid)
            p.kill()
            procs.append(p)
    psutil.wait_procs(procs, timeout=1.0)
