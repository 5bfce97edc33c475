"""Stable integer surface ids for prim paths (no ``pxr`` here).

A prim's id is the first three bytes of the BLAKE2b hash of its path, so it is the same in every
shot and every run, and below 2**24 so that it is exact in a float32 channel (EXR ``id``). When two
paths of one shot collide, the paths are taken in sorted order and each later one moves to the
next free id (linear probing): still deterministic, and a collision among a few thousand prims is
rare (about n**2 / 2**25).
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable

#: Ids are in ``[0, ID_LIMIT)``; -1 is "no surface" in sample buffers.
ID_LIMIT = 2**24


def path_hash_id(path: str) -> int:
    """The preferred id of a prim path, in ``[0, 2**24)``."""
    return int.from_bytes(hashlib.blake2b(path.encode("utf-8"), digest_size=3).digest(), "big")


def assign_ids(paths: Iterable[str]) -> dict[str, int]:
    """Map each distinct path to a distinct id in ``[0, 2**24)``; deterministic for a set of paths."""
    taken: set[int] = set()
    out: dict[str, int] = {}
    for p in sorted(set(paths)):
        i = path_hash_id(p)
        while i in taken:
            i = (i + 1) % ID_LIMIT
        taken.add(i)
        out[p] = i
    return out
