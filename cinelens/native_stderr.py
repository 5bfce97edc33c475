"""What native libraries (USD's Tf, libpng through OpenImageIO) print straight to file descriptor 2.

Their messages bypass Python; cinelens reports the same failures itself as one located line, so
the native text is captured instead of reaching the terminal.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
from collections.abc import Iterator


@contextlib.contextmanager
def quiet_stderr() -> Iterator[list[str]]:
    """Capture what C++ writes to file descriptor 2 (Tf warnings) for the duration.

    Yields a list that receives the captured text (one string) on exit. Falls back to doing
    nothing where fd 2 cannot be duplicated.
    """
    captured: list[str] = []
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):
        yield captured
        return
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        try:
            os.dup2(tmp.fileno(), 2)
            yield captured
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            captured.append(tmp.read().decode("utf-8", "replace"))
