"""A failed frame's one line, the same in ``shot render`` and in ``cinelens focus``'s sequences.

A frame that fails does not stop the others: its loop catches the exception and reports
:func:`frame_error`'s line (and, for a bug, where its traceback was logged).
"""

from __future__ import annotations

import sys
import traceback
from pathlib import Path

from cinelens.budget import allocation_failure
from cinelens.crashlog import write_crash_log
from cinelens.errors import CinelensError


def frame_error(err: Exception, where: str) -> tuple[str, bool]:
    """The one-line error of a frame that raised ``err``, and whether it is a bug in cinelens.

    A :class:`CinelensError` is its own message on one line; an ``OSError`` (disk full, permissions:
    outside the library's own checks) its file and reason; anything else is a bug: its traceback goes
    to a crash log (``where`` names the frame, e.g. ``shot.usda, frame 12``) and the line names the
    exception, the file and line it came from, and the log.
    """
    if isinstance(err, CinelensError):
        return " ".join(str(err).split()), False
    if isinstance(err, OSError):
        at = f"{err.filename}: " if err.filename else ""
        return f"{at}{err.strerror or err}", False
    if line := allocation_failure(err):
        return line, False
    tb = traceback.extract_tb(err.__traceback__)[-1]
    log = write_crash_log(err, sys.argv[1:], where=where)
    line = f"internal error {type(err).__name__}: {err} ({Path(tb.filename).name}:{tb.lineno})"
    return line + (f"; the traceback is in {log}" if log else ""), True
