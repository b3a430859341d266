"""Warnings and progress for Python users: ``LunarhdaWarning`` and the ``lunarhda`` logger.

A result's warnings (``HdaResult.warnings``: a detection limit, an estimated noise model,
a P(safe) that could not be computed, ...) stay on the result, and a result handed to
code outside the package is also announced through ``warnings.warn`` as a
``LunarhdaWarning``, attributed to the caller's line, so that a notebook shows it and
``warnings.filterwarnings("error", category=lunarhda.LunarhdaWarning)`` makes it fatal.
A call made by the package itself (the command line, a campaign, a stream of frames)
does not warn: the outer layer reports the warnings once, its own way.

Progress goes to ``logging.getLogger("lunarhda")`` at INFO, one record per long stage,
with the stage's rough duration estimate in ``record.seconds`` (None when there is
none); the library adds no handler but a ``NullHandler``. The command line prints its
own progress lines from the same calls (``progress=`` callables).

Examples
--------
>>> import logging, warnings
>>> logging.basicConfig(level=logging.INFO)             # doctest: +SKIP
>>> warnings.simplefilter("error", LunarhdaWarning)       # doctest: +SKIP
"""
from __future__ import annotations

import logging
import sys
import warnings

__all__ = ["LunarhdaWarning", "logger", "stage", "warn_result"]

#: the package's logger: progress records (INFO); no output unless the user configures logging
logger = logging.getLogger("lunarhda")
logger.addHandler(logging.NullHandler())

_PACKAGE = __name__.rpartition(".")[0]       # "lunarhda"


class LunarhdaWarning(UserWarning):
    """A warning of lunarhda about a result (the text of one entry of its ``warnings``)."""


def stage(progress, message: str, seconds: float | None = None):
    """A long stage starts: one INFO record on the ``lunarhda`` logger, then ``progress``
    (a ``callable(message, seconds)`` or None) is told, as the command line's reporter is."""
    logger.info(message, extra={"seconds": seconds})
    if progress is not None:
        progress(message, seconds)


def _inside(frame) -> bool:
    name = frame.f_globals.get("__name__", "")
    return name == _PACKAGE or name.startswith(_PACKAGE + ".")


def warn_result(messages, depth: int = 1) -> int:
    """``warnings.warn`` each message as a ``LunarhdaWarning`` when the public function
    ``depth`` frames up was called from outside the package; returns how many were issued.

    The warning is attributed to the first frame outside the package (the user's line),
    so Python's filters show each distinct warning once per calling line.
    """
    messages = [m for m in messages if m]
    if not messages:
        return 0
    frame = sys._getframe(depth)        # the public function
    caller = frame.f_back
    if caller is None or _inside(caller):
        return 0
    level = depth + 1                   # in frames above warn_result's caller
    for m in messages:
        warnings.warn(str(m), LunarhdaWarning, stacklevel=level + 1)
    return len(messages)
