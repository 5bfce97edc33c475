"""Crash logs: the traceback of an internal error (a bug), kept in a file instead of the terminal.

The CLI writes one for a command that fails on an exception that is not a user's error; the shot
loop writes one for each frame that does, and names it in that frame's failure line.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
import traceback
from pathlib import Path

from cinelens import __version__


def crash_log_dir() -> Path:
    """Where internal-error logs go: ``$XDG_STATE_HOME/cinelens`` (default ``~/.local/state/cinelens``)."""
    state = os.environ.get("XDG_STATE_HOME") or os.path.join(os.path.expanduser("~"), ".local", "state")
    return Path(state) / "cinelens"


def write_crash_log(exc: BaseException, argv: list[str], *, where: str = "") -> Path | None:
    """Write ``exc``'s traceback and the command line to a new log file; return its path.

    The file is ``crash-<UTC time>-<pid>.log`` in :func:`crash_log_dir`, or in the temporary
    directory when that cannot be written; ``None`` when neither can.
    """
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    name = f"crash-{stamp}-{os.getpid()}.log"
    text = (
        f"cinelens {__version__}, Python {sys.version.split()[0]}\n"
        f"command: cinelens {' '.join(argv)}\n"
        + (f"in: {where}\n" if where else "")
        + "\n"
        + "".join(traceback.format_exception(exc))
    )
    for folder in (crash_log_dir(), Path(tempfile.gettempdir()) / "cinelens"):
        try:
            folder.mkdir(parents=True, exist_ok=True)
            path = folder / name
            path.write_text(text, encoding="utf-8")
            return path
        except OSError:
            continue
    return None
