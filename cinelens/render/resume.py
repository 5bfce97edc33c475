"""``--resume``, the same for ``shot render`` and ``cinelens focus``'s sequences.

A finished frame's EXR carries a key in its metadata (a digest of cinelens's version and everything
that changes its pixels: :func:`key_digest`); ``--resume`` skips a frame whose EXR reads back whole,
finite and with this run's key (:func:`finished_exr`), and without ``--resume`` or ``--overwrite``
existing frame files are refused, not lost (:func:`split_frames`).
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TypeVar

import numpy as np

from cinelens.errors import CinelensError, InputError
from cinelens.image.io import ExrImage, read_exr

F = TypeVar("F")


def key_digest(*parts: str) -> str:
    """A resume key: the first 32 hex digits of the SHA-256 of ``parts``, in order."""
    h = hashlib.sha256()
    for part in parts:
        h.update(part.encode())
    return h.hexdigest()[:32]


def finished_exr(path: Path, key_field: str, key: str) -> ExrImage | None:
    """``path`` read back if it is whole, its pixels finite and ``metadata[key_field] == key``; else None."""
    if not path.is_file():
        return None
    try:
        img = read_exr(path)  # reads every pixel: a damaged file fails here
    except CinelensError:
        return None
    if img.metadata.get(key_field) != key or not np.isfinite(img.pixels).all():
        return None
    return img


def split_frames(
    frames: Iterable[F],
    output: Callable[[F], Path],
    is_done: Callable[[F], bool],
    *,
    resume: bool,
    overwrite: bool,
    verb: str,
) -> tuple[list[F], list[F]]:
    """``(to do, skipped)``: with ``resume``, the frames ``is_done`` says are finished are skipped.

    Raises
    ------
    InputError
        Without ``resume`` or ``overwrite``, when frames' ``output`` files exist: the first, how many
        others, and the two flags (``--overwrite`` to ``verb`` them again).
    """
    todo, skipped, existing = [], [], []
    for f in frames:
        if resume and is_done(f):
            skipped.append(f)
            continue
        if output(f).exists() and not (resume or overwrite):
            existing.append(f)
        todo.append(f)
    if existing:
        raise InputError(
            f"{output(existing[0])} and {len(existing) - 1} other frame file(s) exist: pass --resume to keep "
            f"finished frames or --overwrite to {verb} them again"
        )
    return todo, skipped
