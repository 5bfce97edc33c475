"""Atomic file writes: write beside the target under a temporary name, then rename.

An interrupted write (Ctrl-C, a crash, a full disk) never leaves a half-written file under the
final name; the temporary file is removed on failure.
"""

from __future__ import annotations

import contextlib
import os
import uuid
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` (same extension); rename it to ``path`` on success.

    The temporary name is unique to the call, so two writers of one file (processes or threads)
    never share it; the last rename wins.
    """
    final = Path(path)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.with_name(f".{final.stem}.tmp{os.getpid()}-{uuid.uuid4().hex[:8]}{final.suffix}")
    try:
        yield tmp
        os.replace(tmp, final)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write a text file atomically; return its path."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)
