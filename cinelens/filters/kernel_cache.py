"""The kernel cache: built kernels kept in memory, and on disk when a cache folder is given.

Keys are hashes of every parameter that shapes a kernel (:mod:`cinelens.filters.kernels`); a disk
entry ``<key>.npy`` is stored through :mod:`cinelens.cache` (written atomically, so an interrupted write
never leaves a broken entry), in ``$CINELENS_CACHE_DIR`` unless a folder is given.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections import OrderedDict
from pathlib import Path

import numpy as np
import torch

from cinelens.cache import env_cache_dir, read_array, write_array


class KernelCache:
    """Memory LRU of built kernels, optionally backed by ``.npy`` files in a directory.

    Parameters
    ----------
    maxsize : int
        Kernels kept in memory.
    directory : path-like, optional
        Where to keep kernels on disk; default ``$CINELENS_CACHE_DIR`` when set, else memory only.
    """

    def __init__(self, maxsize: int = 16, directory: str | os.PathLike | None = None):
        self.maxsize = maxsize
        self._directory = directory
        self._mem: OrderedDict[str, np.ndarray] = OrderedDict()
        self.hits = 0
        self.misses = 0

    @property
    def directory(self) -> Path | None:
        if self._directory is not None:
            return Path(self._directory) if self._directory else None
        return env_cache_dir()

    @staticmethod
    def key(kind: str, params: dict) -> str:
        text = json.dumps({"kind": kind, **params}, sort_keys=True, default=str)
        return kind + "-" + hashlib.sha1(text.encode()).hexdigest()[:20]

    def get(self, key: str) -> np.ndarray | None:
        if key in self._mem:
            self._mem.move_to_end(key)
            self.hits += 1
            return self._mem[key]
        d = self.directory
        arr = read_array(d / f"{key}.npy") if d is not None else None
        if arr is not None:
            self.hits += 1
            self._remember(key, arr)
            return arr
        self.misses += 1
        return None

    def put(self, key: str, arr: np.ndarray) -> None:
        """Keep ``arr`` in memory and, with a directory, write ``<key>.npy`` there atomically (where the
        cache's size limit makes room for it: :func:`cinelens.cache_limit.make_room`).

        A failed disk write raises (the kernel stays cached in memory) and leaves no partial file.
        """
        self._remember(key, arr)
        d = self.directory
        if d is not None:
            write_array(d / f"{key}.npy", arr)

    def _remember(self, key: str, arr: np.ndarray) -> None:
        self._mem[key] = arr
        self._mem.move_to_end(key)
        while len(self._mem) > self.maxsize:
            self._mem.popitem(last=False)

    def clear(self) -> None:
        self._mem.clear()


#: The process-wide kernel cache.
KERNEL_CACHE = KernelCache()

_TENSORS: OrderedDict[tuple[str, str], torch.Tensor] = OrderedDict()


def shared_tensor(key: str, arr: np.ndarray, device) -> torch.Tensor:
    """The same tensor object for the same kernel and device, so FFT spectra of it can be reused."""
    dkey = (key, str(torch.device(device) if device is not None else torch.device("cpu")))
    t = _TENSORS.get(dkey)
    if t is None or t.shape != arr.shape:
        t = torch.as_tensor(arr, device=device)
        _TENSORS[dkey] = t
        while len(_TENSORS) > 16:
            _TENSORS.popitem(last=False)
    _TENSORS.move_to_end(dkey)
    return t
