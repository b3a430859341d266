"""Errors and guards shared by the readers.

Every problem with an input raises ``InputError`` (a ``ValueError``) whose message is
one line naming the file and what is wrong. ``ResourceError`` (also a ``ValueError``)
says that a request would need more memory or time than the configured limit, with the
numbers, before anything large is allocated. ``DiskFullError`` (a ``ResourceError``) says
that an output could not be written for want of disk space, naming the file and the
space left. ``file_sha256`` identifies an input by its content (for ``--resume``).
"""
from __future__ import annotations

import os

__all__ = ["InputError", "ResourceError", "DiskFullError", "MissingExtraError", "check_file",
           "check_declared", "check_points", "require", "file_sha256"]


class InputError(ValueError):
    """A file that cannot be used as asked; the message is one line."""


class ResourceError(ValueError):
    """A request refused up front because it exceeds a size limit (message gives the numbers)."""


class DiskFullError(ResourceError):
    """An output that could not be written because its disk (or quota) is full; the
    message names the file and the free space, and nothing final-looking was left."""


class MissingExtraError(ImportError):
    """An optional dependency is missing; the message names the extra to install."""


def require(module: str, extra: str, what: str):
    """Import ``module`` or raise ``MissingExtraError`` naming ``pip install 'lunarhda[extra]'``."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise MissingExtraError(f"{what} needs the optional package {module.split('.')[0]!r}: "
                                f"pip install 'lunarhda[{extra}]'") from None


def check_file(path) -> str:
    """``path`` as a string if it is an existing readable regular file, else ``InputError``."""
    path = os.fspath(path)
    if not os.path.exists(path):
        if os.path.islink(path):
            raise InputError(f"file not found (dangling symbolic link): {path}")
        raise InputError(f"file not found: {path}")
    if os.path.isdir(path):
        raise InputError(f"expected a file, got a directory: {path}")
    if not os.path.isfile(path):
        raise InputError(f"expected a regular file: {path}")
    if not os.access(path, os.R_OK):
        raise InputError(f"file not readable: {path}")
    return path


def check_declared(path: str, what: str, count: int, item_bytes: int, available: int):
    """Refuse a header that declares more data than the file holds, before reading it.

    ``count * item_bytes`` bytes are declared, ``available`` are in the file: a header
    claiming billions of records in a small file is corrupt, and reading it as declared
    would allocate without bound.
    """
    if count < 0:
        raise InputError(f"{path}: {what}: negative count {count} in the header")
    need = count * item_bytes
    if need > available:
        raise InputError(f"{path}: the header declares {count} {what} ({need} bytes) but the file "
                         f"holds {available} bytes after the header: truncated or corrupt")


def check_points(path: str, n: int, max_points: int | None):
    """Refuse a file that declares (or holds) more than ``max_points`` points."""
    if max_points is not None and n > max_points:
        raise ResourceError(f"{path}: {n:,} points exceed the limit of {max_points:,} (--max-points)")


def file_sha256(path) -> str:
    """SHA-256 of a file's whole content, streamed in 1 MiB blocks (hex digest).

    The whole file, not a sample of it: a sample misses a change in place between its
    blocks, and ``--resume`` must never mix results of two different inputs. Hashing
    runs at disk speed (about 1 s per GB), small beside any computation on that file.
    """
    import hashlib

    h = hashlib.sha256()
    with open(os.fspath(path), "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
