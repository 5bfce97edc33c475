"""The disk cache's bound: a size limit kept by evicting the least recently used entries, no write on a
nearly full disk, and an inventory for ``cinelens cache info`` / ``clear``.

A cache folder holds entries of a few kinds (:func:`inventory`): PSF banks (``psf-<version>-<key>.pt``
with their JSON sidecars, evicted together), filter kernels (``<kind>-<key>.npy``), partial files of a
write in progress (``.<name>.tmp<pid>-<id>.<ext>``, :func:`cinelens.image.atomic.atomic_path`) and
entries of an older cache version (``psf-*`` under another version tag), removed the first time a process
looks at the folder (:func:`sweep`). An entry's last use is its
file's modification time: a read marks it (:func:`touch`).

Before an entry is written, :func:`make_room` evicts the least recently used entries until the folder
and the new entry fit the limit (:func:`cache_limit`: ``$CINELENS_CACHE_MAX``, default the smaller of
2 GiB and a tenth of what the disk has free, ``0`` disables the cache), and refuses the write, with
one warning, where the disk would be left nearly full (under :data:`MIN_FREE_BYTES` free). Several
processes may share a folder: an entry is removed by ``unlink``, which never disturbs a process that
has it mapped (its pages stay until it lets go of them, on a network filesystem too: the client keeps
an open file as a hidden ``.nfs`` file), and a reader whose entry is gone rebuilds it.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import threading
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

from cinelens.errors import OptionError

#: The PSF banks' format version: part of every bank's key and of its entry's name (``psf-v<N>-<key>.pt``);
#: bump when the numbers a bank holds change for the same parameters. Entries under another version are an
#: older cinelens's, removed when a process first looks at the folder (:func:`sweep`). 4: tables may be stored
#: floored (:func:`cinelens.focus.build_psf_bank`'s ``floor``).
PSF_CACHE_VERSION = 4
#: The version tag of the current PSF entries' names.
PSF_VERSION_TAG = f"v{PSF_CACHE_VERSION}"

#: The environment variable naming the cache folder (both caches).
CACHE_DIR_ENV = "CINELENS_CACHE_DIR"
#: The environment variable of the cache's size limit: ``2G``, ``500M``, ``0`` (no cache), bytes.
CACHE_MAX_ENV = "CINELENS_CACHE_MAX"
#: The default limit, bytes (a smaller share of the free disk where that is less: :data:`FREE_SHARE`).
DEFAULT_LIMIT_BYTES = 2 * 1024**3
#: The default limit is at most this share of what the cache's disk has free (plus what it holds).
FREE_SHARE = 0.10
#: No entry is written that would leave less than this free on the cache's disk, bytes.
MIN_FREE_BYTES = 512 * 1024**2
#: Partial files older than this (s) are a killed writer's and are removed.
STALE_PARTIAL_S = 3600.0

_UNITS = {"": 1, "B": 1, "K": 1024, "M": 1024**2, "G": 1024**3, "T": 1024**4}
_SIZE = re.compile(r"^\s*([0-9]*\.?[0-9]+)\s*([KMGT]?)(I?B)?\s*$", re.IGNORECASE)
_PARTIAL = re.compile(r"^\..+\.tmp\d+-[0-9a-f]{8}(\.[A-Za-z0-9]+)?$")
_PSF = re.compile(r"^psf-(?:(v\d+)-)?([0-9a-f]{16,64})(?:\.[0-9a-f]+)?\.(pt|json)$")
_KERNEL = re.compile(r"^[a-z_]+-[0-9a-f]{20}\.npy$")

_swept: set = set()
_lock = threading.Lock()


class CacheWarning(UserWarning):
    """The cache skipped a write (the disk is nearly full); the render goes on."""


@dataclass(frozen=True)
class Entry:
    """One cache entry: its files (a bank and its sidecars), kind, bytes and last use (epoch s)."""

    key: str
    kind: str
    paths: tuple
    size: int
    used: float


def env_cache_dir() -> Path | None:
    """``$CINELENS_CACHE_DIR`` as a path, or None when it is unset or empty."""
    env = os.environ.get(CACHE_DIR_ENV)
    return Path(env) if env else None


def default_cache_dir() -> Path:
    """The PSF cache's folder: $CINELENS_CACHE_DIR, else $XDG_CACHE_HOME/cinelens/psf, else
    ~/.cache/cinelens/psf."""
    env = env_cache_dir()
    if env is not None:
        return env
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".cache"
    return base / "cinelens" / "psf"


def parse_size(text, option: str = "cache size") -> int:
    """Bytes from ``2G``, ``1.5GB``, ``500M``, ``64k``, ``0`` or a plain number of bytes (powers of 1024);
    ``option`` names the value in the error.

    Raises
    ------
    OptionError
        For anything else, or a negative size.
    """
    m = _SIZE.match(str(text))
    size = float(m.group(1)) * _UNITS[m.group(2).upper()] if m is not None else math.nan
    if not 0 <= size < 2**63:
        raise OptionError(option, text, "a size such as 2G, 500M or 0 (no cache)")
    return int(size)


def cache_limit(folder: str | os.PathLike, limit=None, held: int | None = None) -> int:
    """The folder's size limit, bytes: ``limit`` (bytes or a size text) when given, else
    ``$CINELENS_CACHE_MAX``, else the smaller of :data:`DEFAULT_LIMIT_BYTES` and :data:`FREE_SHARE` of the
    free space of the folder's disk plus what the cache holds (``held`` bytes, when the caller has listed
    it). 0: no cache."""
    if limit is None:
        limit = os.environ.get(CACHE_MAX_ENV) or None
    if limit is not None:
        return limit if isinstance(limit, int) else parse_size(limit, CACHE_MAX_ENV)
    free = _free_bytes(Path(folder))
    if free is None:
        return DEFAULT_LIMIT_BYTES
    if held is None:
        held = sum(e.size for e in inventory(folder))
    return int(min(DEFAULT_LIMIT_BYTES, FREE_SHARE * (free + held)))


def inventory(folder: str | os.PathLike, version: str | None = None) -> list[Entry]:
    """The folder's entries, least recently used first. ``version`` (e.g. ``"v4"``): PSF entries under
    another version tag are of kind ``"old"``; without it every PSF entry is ``"psf"``."""
    root = Path(folder)
    try:
        names = os.listdir(root)
    except OSError:
        return []
    groups: dict = {}
    for name in names:
        path = root / name
        try:
            st = path.stat()
        except OSError:  # removed meanwhile (another process's eviction or rename)
            continue
        if _PARTIAL.match(name):
            kind, key = "partial", name
        elif (m := _PSF.match(name)) is not None:
            tag = m.group(1)
            kind = "psf" if version is None or tag == version else "old"
            key = f"psf-{tag}-{m.group(2)}" if tag else f"psf-{m.group(2)}"
        elif _KERNEL.match(name):
            kind, key = "kernel", name
        else:
            continue  # not ours: never counted, never removed
        g = groups.setdefault(key, {"kind": kind, "paths": [], "size": 0, "used": 0.0, "main": None})
        g["paths"].append(path)
        g["size"] += st.st_size
        g["used"] = max(g["used"], st.st_mtime)
        if not name.endswith(".json"):  # the entry itself, not a sidecar: its time is the last use
            g["main"] = st.st_mtime
    entries = []
    for k, g in groups.items():
        used = g["used"] if g["main"] is None else g["main"]
        entries.append(Entry(k, g["kind"], tuple(sorted(g["paths"])), g["size"], used))
    return sorted(entries, key=lambda e: (e.used, e.key))


def touch(path: str | os.PathLike) -> None:
    """Mark an entry as just used (its modification time: the LRU order); a read-only folder is fine."""
    try:
        os.utime(path)
    except OSError:
        pass


def remove(entry: Entry) -> int:
    """Remove an entry's files (what another process has mapped stays readable to it); bytes freed."""
    freed = 0
    for p in entry.paths:
        try:
            size = p.stat().st_size
            p.unlink()
            freed += size
        except OSError:  # gone already, or not ours to remove: skip
            continue
    return freed


def sweep(folder: str | os.PathLike, version: str | None) -> None:
    """Once per process and folder: remove the entries of other cache versions and partial files older
    than :data:`STALE_PARTIAL_S` (a killed writer's)."""
    key = (str(Path(folder).resolve()) if Path(folder).exists() else str(folder), version)
    with _lock:
        if key in _swept:
            return
        _swept.add(key)
    now = time.time()
    for e in inventory(folder, version):
        if e.kind == "old" or (e.kind == "partial" and now - e.used > STALE_PARTIAL_S):
            remove(e)


def make_room(folder: str | os.PathLike, nbytes: int, version: str | None = None, limit=None) -> bool:
    """Whether an entry of ``nbytes`` may be written to ``folder``, after evicting the least recently used
    entries as far as the limit needs (:func:`cache_limit`). False (nothing evicted) when the cache is
    off (limit 0), the entry alone is over the limit, or the write would leave the disk under
    :data:`MIN_FREE_BYTES` free (then with a :class:`CacheWarning`)."""
    root = Path(folder)
    sweep(root, version)
    listed = inventory(root, version)
    cap = cache_limit(root, limit, held=sum(e.size for e in listed))
    if cap <= 0 or nbytes > cap:
        return False
    free = _free_bytes(root)
    entries = [e for e in listed if e.kind != "partial"]
    held = sum(e.size for e in entries)
    for e in entries:  # least recently used first
        if held + nbytes <= cap:
            break
        got = remove(e)
        held -= e.size
        if free is not None:
            free += got
    if free is not None and free - nbytes < MIN_FREE_BYTES:
        warnings.warn(
            CacheWarning(
                f"{root}: the disk is nearly full ({free / 1024**2:.0f} MiB free): PSF tables are not cached"
                " (each frame builds its own)"
            ),
            stacklevel=2,
        )
        return False
    return True


def clear(folder: str | os.PathLike, older_than_days: float | None = None, version=None) -> list:
    """Remove every entry of ``folder`` (with ``older_than_days``, those unused for longer); the entries
    removed."""
    now = time.time()
    gone = []
    for e in inventory(folder, version):
        if older_than_days is None or now - e.used > older_than_days * 86400.0:
            remove(e)
            gone.append(e)
    return gone


def _free_bytes(folder: Path) -> int | None:
    """Free bytes on the disk that holds ``folder`` (or its nearest existing parent); None if unknown."""
    p = folder
    while not p.exists() and p != p.parent:
        p = p.parent
    try:
        return shutil.disk_usage(p).free
    except OSError:
        return None
