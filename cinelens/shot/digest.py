"""A content digest of a shot: every layer it uses and every file asset (texture) it names.

The renderer stores it (with its options) in each frame so that ``--resume`` recognises frames
of the same shot and settings, and re-renders when the shot, a sublayer or a texture changed.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from pxr import Sdf

from cinelens.shot._usd import open_stage, quiet_stderr


def _file_digest(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def shot_digest(path: str | os.PathLike) -> str:
    """SHA-256 over the shot's used layers and the files of its asset-valued attributes."""
    stage = open_stage(path)
    files: set[str] = set()
    with quiet_stderr():
        for layer in stage.GetUsedLayers():
            if layer.realPath:
                files.add(layer.realPath)
        for prim in stage.Traverse():
            for attr in prim.GetAttributes():
                if attr.GetTypeName() != Sdf.ValueTypeNames.Asset:
                    continue
                value = attr.Get()
                resolved = getattr(value, "resolvedPath", "") if value is not None else ""
                if resolved and Path(resolved).is_file():
                    files.add(resolved)
    h = hashlib.sha256()
    for f in sorted(files):
        h.update(Path(f).name.encode())
        h.update(_file_digest(f).encode())
    return h.hexdigest()
