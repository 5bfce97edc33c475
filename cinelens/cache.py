"""The disk caches' storage: where they live, entries read memory-mapped, entries written atomically.

Two caches keep built numbers between runs, both keyed by a hash of every parameter of the build (the
keys are their owners' business):

* the PSF banks (:func:`cinelens.focus.build_psf_bank`): one entry ``psf-<version>-<key>.pt`` per bank,
  a ``torch.save`` dict of tensors read back memory-mapped, beside a small JSON sidecar
  ``psf-<version>-<key>.<family>.json`` through which a nearly equal lens finds the bank without reading
  it (:class:`EntryFolder`); in :func:`default_cache_dir`;
* the filter kernels (:class:`cinelens.filters.kernel_cache.KernelCache`): one ``<key>.npy`` per kernel
  (:func:`read_array`, :func:`write_array`), in ``$CINELENS_CACHE_DIR`` only (:func:`env_cache_dir`).

Every write goes through :func:`cinelens.image.atomic.atomic_path`: an interrupted write never leaves a
broken entry under its final name, and an entry that is in use (mapped) is replaced, never rewritten.
Every write first makes room within the cache's size limit (:func:`cinelens.cache_limit.make_room`:
least recently used entries evicted; no write on a nearly full disk), and every read marks its entry as
used.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import torch

from cinelens._heap import note_mapped
from cinelens.cache_limit import CACHE_DIR_ENV, default_cache_dir, env_cache_dir, make_room, sweep, touch
from cinelens.errors import ImageIOError
from cinelens.image.atomic import atomic_path

__all__ = [
    "CACHE_DIR_ENV",
    "PSF_PREFIX",
    "EntryFolder",
    "default_cache_dir",
    "env_cache_dir",
    "read_array",
    "read_tensors",
    "tensor_bytes",
    "write_array",
    "write_json",
    "write_tensors",
]

#: The PSF cache's entries are ``<PSF_PREFIX>-<version>-<key>.pt``.
PSF_PREFIX = "psf"
#: A write that fails with one of these only costs the next build its time: a read-only or full folder
#: (``torch.save`` raises RuntimeError when the disk fills; :func:`atomic_path` removes the partial file).
_WRITE_FAILURES = (OSError, ImageIOError, RuntimeError)


def read_tensors(path: str | os.PathLike) -> dict:
    """A ``torch.save`` entry (a dict of tensors), memory-mapped: a table's pages are read when it is first
    used (a frame uses a few dozen of a 4K bank's hundreds of tables). The ``tables`` among them are noted
    as mapped (:func:`cinelens._heap.note_mapped`), so that their pages can be handed back once read. The
    entry is marked as used (the cache's eviction order).

    Raises whatever :func:`torch.load` raises for a missing or damaged file (the caller rebuilds).
    """
    data = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    note_mapped(data.get("tables", []))
    touch(path)
    return data


def tensor_bytes(data) -> int:
    """The bytes of the tensors in ``data`` (a tensor, or a dict or list of them, nested)."""
    if isinstance(data, torch.Tensor):
        return data.numel() * data.element_size()
    if isinstance(data, dict):
        return sum(tensor_bytes(v) for v in data.values())
    if isinstance(data, list | tuple):
        return sum(tensor_bytes(v) for v in data)
    return 0


def write_tensors(path: str | os.PathLike, data: dict, version: str | None = None, limit=None) -> bool:
    """``data`` (a dict of tensors and lists of tensors) to ``path`` atomically, where the cache's limit
    makes room for it (:func:`~cinelens.cache_limit.make_room`; ``version`` its entries' version tag,
    ``limit`` bytes or a size text over the default); whether it was written (a folder that cannot take
    it is not an error)."""
    try:
        if not make_room(Path(path).parent, tensor_bytes(data), version, limit):
            return False
        with atomic_path(path) as tmp:
            torch.save(data, tmp)
    except _WRITE_FAILURES:
        return False
    return True


def write_json(path: str | os.PathLike, obj) -> bool:
    """``obj`` as JSON to ``path`` atomically; whether it was written."""
    try:
        text = json.dumps(obj)
        with atomic_path(path) as tmp:
            Path(tmp).write_text(text)
    except _WRITE_FAILURES:
        return False
    return True


def read_array(path: str | os.PathLike) -> np.ndarray | None:
    """A ``.npy`` entry, or None when it is missing or damaged; marked as used."""
    p = Path(path)
    if not p.is_file():
        return None
    try:
        arr = np.load(p)
    except (OSError, ValueError):
        return None
    touch(p)
    return arr


def write_array(path: str | os.PathLike, arr: np.ndarray) -> bool:
    """``arr`` to ``path`` (``.npy``) atomically, where the cache's limit makes room for it
    (:func:`~cinelens.cache_limit.make_room`); whether it was written.

    Raises
    ------
    ImageIOError
        ``<path>: cannot write: <reason>``; nothing is left under ``path``.
    """
    if not make_room(Path(path).parent, int(arr.nbytes)):
        return False
    with atomic_path(path) as tmp:
        np.save(tmp, arr)
    return True


class EntryFolder:
    """A folder of entries ``<prefix>-<version>-<key>.pt`` and their sidecars
    ``<prefix>-<version>-<key>.<tag>.json``.

    Parameters
    ----------
    folder : path-like or None
        The folder (default :func:`default_cache_dir`); made on the first write.
    prefix : str
        The entries' name prefix (:data:`PSF_PREFIX`).
    version : str or None
        The entries' version tag (e.g. ``"v4"``): entries of other tags are an older cache's, removed
        when a process first looks at the folder (:func:`~cinelens.cache_limit.sweep`). None: no tag.
    limit : int, str or None
        The folder's size limit (bytes or a size text; default :func:`~cinelens.cache_limit.cache_limit`).
    """

    def __init__(
        self, folder: str | os.PathLike | None = None, prefix: str = PSF_PREFIX, version=None, limit=None
    ):
        self.folder = Path(folder) if folder is not None else default_cache_dir()
        self.prefix = prefix if version is None else f"{prefix}-{version}"
        self.version = version
        self.limit = limit

    def entry(self, key: str) -> Path:
        """The path of entry ``key``."""
        return self.folder / f"{self.prefix}-{key}.pt"

    def has(self, key: str) -> bool:
        """Whether entry ``key`` is there. The first look at the folder in a process removes the entries of
        other version tags (:func:`~cinelens.cache_limit.sweep`)."""
        if self.version is not None:
            sweep(self.folder, self.version)
        return self.entry(key).exists()

    def read(self, key: str) -> dict:
        """Entry ``key``, memory-mapped (:func:`read_tensors`)."""
        return read_tensors(self.entry(key))

    def write(self, key: str, data: dict) -> bool:
        """Entry ``key``, atomically, within the limit; whether it was written (:func:`write_tensors`)."""
        return write_tensors(self.entry(key), data, self.version, self.limit)

    def write_sidecar(self, key: str, tag: str, obj) -> bool:
        """The sidecar ``<prefix>-<key>.<tag>.json`` of entry ``key``; whether it was written."""
        return write_json(self.folder / f"{self.prefix}-{key}.{tag}.json", obj)

    def sidecars(self, tag: str) -> list:
        """The parsed sidecars with this tag, in the order of their names; unreadable ones left out."""
        if not self.folder.is_dir():
            return []
        out = []
        for side in sorted(self.folder.glob(f"{self.prefix}-*.{tag}.json")):
            try:
                out.append(json.loads(side.read_text()))
            except (OSError, ValueError):
                continue
        return out
