"""Writing outputs: one atomic writer for files, one result-set writer for directories.

* ``atomic_output(path)``: every output file is written to a temporary name beside its
  target and renamed into place on success (removed on any failure, Ctrl-C included).
* ``OutputDir(out)``: a command's whole result set is staged in a hidden directory beside
  ``out`` and swapped in by one rename (an atomic exchange with ``renameat2`` where the
  kernel has it), so ``out`` holds either the old result set or the new one, never a mix.
  It refuses an ``out`` that overlaps an input, or that holds anything but an earlier
  lunarhda result, and it locks ``out`` against a concurrent run. On every failure path
  the stage and the lock file are removed.
* ``OutLock(out)``: that lock on its own, for the commands that keep resumable state in
  ``out`` itself (``map``, ``montecarlo``): one ``flock`` on a file beside ``out``.
* ``check_writable(path)``: refuse an output nobody can write, before the work.
* a full disk (``ENOSPC``, ``EDQUOT``, or GDAL's "Write failed" with no space left) is
  ``DiskFullError``: one line naming the file and the free space; the temporary file is
  removed, so nothing final-looking is left.
* ``flush_behind(path)``: while a big file is being written, hand its pages to the disk
  as they are written and drop them from the page cache once they are clean.
"""
from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import json
import os
import shutil
import tempfile
import threading
import time

import numpy as np

from .errors import DiskFullError, InputError

__all__ = ["atomic_output", "flush_behind", "write_text", "write_json", "write_npy", "OutputDir",
           "OutLock", "check_writable", "disk_full", "json_default", "nan_to_none"]


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


@contextlib.contextmanager
def atomic_output(path):
    """Write one file atomically: ``with atomic_output(p) as tmp: write to tmp``.

    The temporary file sits beside ``path`` (same filesystem, so the final
    ``os.replace`` is atomic), gets the permissions the umask gives a new file, and is
    removed on any exception (KeyboardInterrupt included); ``path`` is then untouched.
    This is the one writer of the project: every output file goes through it. A full
    disk (``disk_full``) raises ``DiskFullError`` naming ``path`` and the free space,
    whatever library was writing.

    Yields
    ------
    str
        The temporary path to write to.
    """
    path = os.fspath(path)
    d = os.path.dirname(os.path.abspath(path)) or "."
    try:
        fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix="-" + os.path.basename(path), dir=d)
    except OSError as exc:
        raise (disk_full(exc, path) or exc) from None
    os.close(fd)
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; honour the umask
        yield tmp
        os.replace(tmp, path)
    except BaseException as exc:
        full = disk_full(exc, path)      # before the unlink gives the space back
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        if full is not None:
            raise full from None
        raise


#: free space (bytes) under which a write error that names no cause (GDAL's "Write
#: failed") is taken for a full disk
DISK_FULL_BYTES = 1 << 20
_DISK_FULL_ERRNOS = (errno.ENOSPC, errno.EDQUOT)


def _size(n: int) -> str:
    for unit, k in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= k:
            return f"{n / k:.1f} {unit}"
    return f"{n} bytes"


def disk_full(exc: BaseException, path) -> DiskFullError | None:
    """``DiskFullError`` for ``exc`` raised while writing ``path`` if the disk is full, else None.

    Full: ``exc`` or an exception it was raised from (``__cause__``, ``__context__``) is
    an ``OSError`` with ``ENOSPC`` or ``EDQUOT`` or says "No space left on device", or it
    is a write error of a library that keeps the cause to itself (GDAL's "Write failed.
    See previous exception", any rasterio error) while fewer than ``DISK_FULL_BYTES``
    are free where ``path`` lies. Call it before removing what the failed write left,
    which gives the space back.

    Parameters
    ----------
    exc : BaseException
        What the write raised (Ctrl-C and SIGTERM are never a full disk).
    path : str
        The file being written (or the directory written in).

    Returns
    -------
    DiskFullError or None
        One line: the path, the free space and the fix.
    """
    if isinstance(exc, DiskFullError):
        return exc
    if not isinstance(exc, Exception):
        return None
    d = os.path.dirname(os.path.abspath(os.fspath(path)))
    while d and not os.path.isdir(d):
        d = os.path.dirname(d)
    try:
        free = shutil.disk_usage(d or ".").free
    except OSError:
        free = None
    chain, e = [], exc
    while e is not None and e not in chain and len(chain) < 16:
        chain.append(e)
        e = e.__cause__ or e.__context__
    texts = [str(e).lower() for e in chain]
    said = any(isinstance(e, OSError) and e.errno in _DISK_FULL_ERRNOS for e in chain) \
        or any("no space left on device" in t or "disk quota exceeded" in t for t in texts)
    gdal = any(type(e).__module__.startswith("rasterio") for e in chain) or any("write failed" in t for t in texts)
    if not (said or (gdal and free is not None and free < DISK_FULL_BYTES)):
        return None
    left = "unknown" if free is None else _size(free)
    return DiskFullError(f"no space left on the disk while writing {os.fspath(path)} ({left} free there): "
                         "free some space or choose another --out")


def check_writable(path, option: str = "--out"):
    """Refuse an output ``path`` that cannot be written, before any work.

    ``path`` is the file or directory to be created or written in: the nearest folder
    that exists (``path`` itself when it is an existing directory) must be writable by
    ``os.access``: a read-only filesystem or a folder without write permission is
    refused (root passes permission bits, as its writes would).

    Parameters
    ----------
    path : str
        The output file or directory.
    option : str
        The option that named it, for the message.

    Raises
    ------
    InputError
        Naming ``option``, ``path``, the folder that cannot be written and why.
    """
    given = os.fspath(path)
    d = os.path.abspath(given)
    while not os.path.lexists(d):
        d = os.path.dirname(d)
    if not os.path.isdir(d):
        return                           # a file in the way: the caller says so
    if not os.access(d, os.W_OK | os.X_OK, effective_ids=os.access in os.supports_effective_ids):
        why = "the filesystem is read-only" if _read_only(d) else "no write permission"
        raise InputError(f"{option} {given}: cannot write in {d} ({why}); choose a writable directory")


def _read_only(d: str) -> bool:
    try:
        return bool(os.statvfs(d).f_flag & os.ST_RDONLY)
    except (OSError, AttributeError):
        return False


@contextlib.contextmanager
def flush_behind(path, every_s: float = 0.2):
    """Write-behind for one big output file being written at ``path`` (by this process or a
    library it calls, such as GDAL): every ``every_s`` seconds, and once at the end, the
    kernel is told its written pages are not needed again (``POSIX_FADV_DONTNEED``).

    Linux then starts writing the dirty pages out without waiting for them and drops the
    pages already clean. Why: a process writing gigabytes through the page cache
    otherwise lets its dirty pages pile up to the kernel's background limit, and then
    waits, with every other writer, while gigabytes are flushed at once (measured: a
    16 384^2 map's write pass with two workers spent a fifth of a core in I/O wait, and
    its staging copies, deleted right after use, were written to disk too). The file's
    contents are untouched; this is a hint, so where the platform has no
    ``posix_fadvise`` it does nothing. Do not use it on a file that is read back soon.
    """
    advise = getattr(os, "posix_fadvise", None)
    if advise is None:
        yield
        return
    fd = os.open(os.fspath(path), os.O_RDONLY)
    stop = threading.Event()

    def loop():
        while not stop.wait(every_s):
            advise(fd, 0, 0, os.POSIX_FADV_DONTNEED)

    t = threading.Thread(target=loop, name="lunarhda-flush-behind", daemon=True)
    t.start()
    try:
        yield
    finally:
        stop.set()
        t.join()
        try:
            advise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
        finally:
            os.close(fd)


def write_text(path, text: str):
    """Write UTF-8 text atomically."""
    with atomic_output(path) as tmp, open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)


def json_default(o):
    """``json.dump`` default for NumPy scalars and arrays."""
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def nan_to_none(o):
    """``o`` with every non-finite float replaced by None (JSON has no NaN: null)."""
    if isinstance(o, float) and not np.isfinite(o):
        return None
    if isinstance(o, dict):
        return {k: nan_to_none(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [nan_to_none(v) for v in o]
    return o


def write_json(path, record: dict):
    """Write JSON atomically (NaN is not allowed: write None for a missing number)."""
    write_text(path, json.dumps(record, indent=2, allow_nan=False, default=json_default) + "\n")


def write_npy(path, array: np.ndarray):
    """Write a .npy atomically."""
    with atomic_output(path) as tmp, open(tmp, "wb") as fh:
        np.save(fh, array)


# ------------------------------------------------------------------------ result sets

_AT_FDCWD = -100
_RENAME_EXCHANGE = 2
try:
    _renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
except (OSError, AttributeError):  # pragma: no cover - not glibc >= 2.28
    _renameat2 = None


def _exchange(a: str, b: str) -> bool:
    """Atomically swap two paths (Linux ``renameat2(RENAME_EXCHANGE)``); False if unsupported."""
    if _renameat2 is None:
        return False
    if _renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), b)


def _overlaps(a: str, b: str) -> bool:
    return a == b or a.startswith(b.rstrip(os.sep) + os.sep) or b.startswith(a.rstrip(os.sep) + os.sep)


_HELD: dict = {}    # id -> OutLock held by this process


class OutLock:
    """Exclusive lock of one output directory against a concurrent lunarhda run.

    ``flock`` on ``.<name>.lunarhda-lock`` beside ``path`` (the parent is made if
    missing); a second run on the same ``path`` is refused at once, touching nothing.
    The lock file is removed on release; the kernel drops the lock of a killed run.

    Parameters
    ----------
    path : str
        The output directory (absolute; it need not exist).
    given : str
        ``path`` as the user wrote it, for the messages.
    option : str
        The option that named it.
    """

    def __init__(self, path, given: str | None = None, option: str = "--out"):
        self.final = os.path.abspath(os.fspath(path))
        self.given = os.fspath(path) if given is None else given
        self.option = option
        self.parent = os.path.dirname(self.final)
        self.path = os.path.join(self.parent, f".{os.path.basename(self.final)}.lunarhda-lock")
        self._fd = None

    def acquire(self):
        """Take the lock or raise ``InputError`` (held by another run, or not writable)."""
        try:
            os.makedirs(self.parent, exist_ok=True)
        except OSError as exc:
            raise InputError(f"cannot create the directory {self.parent} for {self.option}: "
                             f"{exc.strerror}") from None
        while True:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666 & ~_umask())
            except OSError as exc:
                raise InputError(f"cannot write in {self.parent} ({self.option}): {exc.strerror}") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                raise InputError(f"another lunarhda run is writing {self.option} {self.given} (locked by "
                                 f"{self.path}); wait for it or choose another directory") from None
            # the holder before us may have removed the file after we opened it: retry
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                self._fd = fd
                _HELD[id(self)] = self
                return self
            os.close(fd)

    def release(self):
        """Remove the lock file and drop the lock (idempotent)."""
        _HELD.pop(id(self), None)
        if self._fd is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.path)
            os.close(self._fd)
            self._fd = None

    @staticmethod
    def release_all():
        """Release every lock this process holds: for a process about to ``os._exit`` on
        Ctrl-C or SIGTERM, whose abandoned worker thread would have released its own."""
        for lock in list(_HELD.values()):
            with contextlib.suppress(OSError):
                lock.release()

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()
        return False


class OutputDir:
    """Stage a command's outputs, then swap them into ``path`` as one result set.

    ``with OutputDir(out, inputs=[...]) as stage: ...write stage.file(name)...``. On an
    exception (Ctrl-C included) the stage is deleted and ``out`` is left as it was.

    Parameters
    ----------
    path : str
        The result directory. It may not exist yet, be empty, or hold an earlier lunarhda
        result set (recognised by its ``.lunarhda`` marker), which is replaced as a whole.
    inputs : iterable of str
        Input files or directories: ``path`` may not overlap any of them.
    command : str
        Recorded in the marker.
    need_bytes : int
        About how much the result set will take: a disk with less free space is refused
        when the stage is made, before any file is written (GDAL's writers print libtiff's
        own lines on stderr when they meet a full disk).
    """

    MARKER = ".lunarhda"

    def __init__(self, path, *, inputs=(), command: str = "", need_bytes: int = 0):
        given = os.fspath(path)
        if not given.strip():
            raise InputError(f"--out must name a directory, got {given!r}")
        final = os.path.abspath(given)
        ancestor = final
        while not os.path.lexists(ancestor):
            ancestor = os.path.dirname(ancestor)
        if ancestor != final and not os.path.isdir(ancestor):
            raise InputError(f"--out {given}: {ancestor} is a file, not a directory")
        check_writable(os.path.dirname(final) if ancestor == final else final)
        if os.path.islink(final):
            target = os.path.realpath(final)
            if not os.path.exists(target):
                raise InputError(f"--out {given} is a dangling symbolic link (to {os.readlink(final)})")
            final = target
        if os.path.exists(final) and not os.path.isdir(final):
            raise InputError(f"--out must be a directory, got an existing file: {given}")
        final = os.path.realpath(final)
        for inp in inputs:
            if inp is None:
                continue
            named = os.path.abspath(os.fspath(inp))
            # the path as given (a symbolic link inside --out would be replaced with it) and
            # the file it names (an input reached through a link)
            if _overlaps(final, named) or _overlaps(final, os.path.realpath(named)) \
                    or _overlaps(os.path.abspath(given), named):
                raise InputError(f"--out {given} overlaps the input {inp}: outputs may never replace or "
                                 "sit inside an input; choose another directory")
        if os.path.isdir(final):
            entries = sorted(os.listdir(final))
            if entries and self.MARKER not in entries:
                raise InputError(f"--out {given} is not empty and holds no lunarhda result ({len(entries)} "
                                 f"entries: {_shown(entries)}); choose a new or empty directory")
            if entries:
                ours = set(_marker_files(os.path.join(final, self.MARKER))) | {self.MARKER}
                foreign = [e for e in entries if e not in ours]
                if foreign:
                    raise InputError(f"--out {given} holds files that are not part of its lunarhda result "
                                     f"({_shown(foreign)}): the new result would delete them; move them or "
                                     "choose another directory")
        self.final = final
        self.given = given
        self.parent = os.path.dirname(final)
        self.command = command
        self.path = None
        self.need_bytes = int(need_bytes)
        self._lock_obj = OutLock(final, given)
        self._stage_prefix = f".{os.path.basename(final)}.lunarhda-stage-"

    def __enter__(self):
        self._lock_obj.acquire()
        try:
            for name in os.listdir(self.parent):  # stages of killed runs (we hold the lock)
                if name.startswith(self._stage_prefix):
                    shutil.rmtree(os.path.join(self.parent, name), ignore_errors=True)
            free = shutil.disk_usage(self.parent).free
            if self.need_bytes > free:
                raise DiskFullError(f"not enough space to write --out {self.given}: the result set needs about "
                                    f"{_size(self.need_bytes)}, {_size(free)} free in {self.parent}: free some "
                                    "space or choose another --out")
            self.path = tempfile.mkdtemp(prefix=self._stage_prefix, dir=self.parent)
            os.chmod(self.path, 0o777 & ~_umask())
        except DiskFullError:
            self._lock_obj.release()
            raise
        except BaseException as exc:
            self._lock_obj.release()
            full = disk_full(exc, os.path.join(self.parent, self._stage_prefix))
            if full is not None:
                raise full from None
            if isinstance(exc, OSError):
                raise InputError(f"cannot write in {self.parent} (--out): {exc.strerror}") from None
            raise
        return self

    def file(self, name: str) -> str:
        return os.path.join(self.path, name)

    def _commit(self):
        files = sorted(os.listdir(self.path))
        write_json(self.file(self.MARKER), {"lunarhda": _version(), "command": self.command,
                                            "written": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                                            "files": files})
        if os.path.isdir(self.final):
            if _exchange(self.path, self.final):
                shutil.rmtree(self.path, ignore_errors=True)  # the stage now holds the old set
                return
            old = self.path + "-old"
            os.rename(self.final, old)
            try:
                os.rename(self.path, self.final)
            except BaseException:
                os.rename(old, self.final)
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(self.path, self.final)

    def __exit__(self, exc_type, exc, tb):
        try:
            if exc_type is None:
                try:
                    self._commit()
                except OSError as err:
                    raise InputError(f"cannot move the results into --out {self.given}: "
                                     f"{err.strerror or err}") from None
        finally:
            if self.path is not None and os.path.exists(self.path):
                shutil.rmtree(self.path, ignore_errors=True)
            self._lock_obj.release()
        return False


def _shown(names: list[str]) -> str:
    return ", ".join(repr(e) for e in names[:3]) + (", ..." if len(names) > 3 else "")


def _marker_files(path: str) -> list[str]:
    try:
        with open(path, encoding="utf-8") as fh:
            files = json.load(fh).get("files", [])
        return [str(f) for f in files]
    except (OSError, ValueError, AttributeError):
        return []


def _version() -> str:
    from .. import __version__

    return __version__
