"""The files a farm's frames read, as the client sees them: absolute paths with their size and content hash.

A farm's workers are other processes, often on other machines, started in folders of their own. Every path a
task carries is therefore made absolute by the client (:func:`absolute`), and every file it reads is listed
with its size and a digest of its content (:class:`SharedFile`), so that a worker can check it sees the very
same file before it renders (:func:`check_shared`): a worker that does not (storage not mounted there, mounted
elsewhere, or a stale copy) fails its frame with one line naming itself and the path, instead of rendering
something else or nothing.
"""

from __future__ import annotations

import functools
import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

from cinelens.errors import InputError

#: Bytes read at a time while hashing.
_CHUNK = 1 << 20


class SharedStorageError(InputError):
    """A worker cannot see a file as the client does (missing, or another size or content).

    ``worker`` is the worker's address and ``path`` the file; both also in the one-line message.
    """

    def __init__(self, message: str, worker: str = "", path: str = ""):
        super().__init__(message)
        self.worker = worker
        self.path = path

    def __reduce__(self):  # travels back from the worker with its fields (dask pickles exceptions)
        return (type(self), (str(self), self.worker, self.path))


@dataclass(frozen=True)
class SharedFile:
    """One file a task reads: its absolute path, size (bytes) and content digest (BLAKE2b-128, hex)."""

    path: str
    size: int
    digest: str

    @staticmethod
    def of(path: str | os.PathLike) -> SharedFile:
        """The file at ``path`` (made absolute) as this process sees it; OSError if it cannot be read."""
        p = absolute(path)
        st = os.stat(p)
        return SharedFile(p, st.st_size, content_digest(p, st.st_size, st.st_mtime_ns))


def absolute(path: str | os.PathLike) -> str:
    """``path`` absolute, from this process's working folder (symlinks kept: farms mount names)."""
    return os.path.abspath(os.path.expanduser(os.fspath(path)))


@functools.lru_cache(maxsize=4096)
def content_digest(path: str, size: int, mtime_ns: int) -> str:
    """The BLAKE2b-128 digest of the file's bytes (cached per process by path, size and mtime)."""
    h = hashlib.blake2b(digest_size=16)
    with open(path, "rb") as f:
        while chunk := f.read(_CHUNK):
            h.update(chunk)
    return h.hexdigest()


def shot_files(shot_path: str | os.PathLike) -> list[str]:
    """The shot's files as USD resolves them from here: its layer, sublayers, references and file assets.

    Absolute paths of the files that exist (an asset USD cannot resolve is the shot's own error, reported
    when it is read). Needs usd-core.
    """
    from pxr import Sdf, UsdUtils

    layers, assets, _unresolved = UsdUtils.ComputeAllDependencies(Sdf.AssetPath(absolute(shot_path)))
    found = [layer.realPath for layer in layers if layer.realPath] + [str(a) for a in assets]
    out: list[str] = []
    for p in found:
        p = absolute(p)
        if os.path.isfile(p) and p not in out:
            out.append(p)
    return out


def describe(paths: list[str]) -> tuple[SharedFile, ...]:
    """:meth:`SharedFile.of` each path; InputError (one line) for one this process cannot read."""
    out = []
    for p in paths:
        try:
            out.append(SharedFile.of(p))
        except OSError as e:
            raise InputError(f"{p}: cannot read it to send to the farm: {e.strerror or e}") from None
    return tuple(out)


def check_shared(files: tuple[SharedFile, ...], worker: str) -> None:
    """Raise :class:`SharedStorageError` unless this process sees each file as the client did."""
    for f in files:
        try:
            st = os.stat(f.path)
        except OSError as e:
            why = e.strerror or str(e)
            raise SharedStorageError(
                f"worker {worker}: cannot read {f.path}: {why} (is the shared storage mounted there, at the "
                "same path as on the client?)",
                worker,
                f.path,
            ) from None
        if st.st_size != f.size:
            raise SharedStorageError(
                f"worker {worker}: {f.path} is {st.st_size} bytes there but {f.size} on the client (another "
                "copy, or storage not shared)",
                worker,
                f.path,
            )
        try:
            digest = content_digest(f.path, st.st_size, st.st_mtime_ns)
        except OSError as e:
            raise SharedStorageError(
                f"worker {worker}: cannot read {f.path}: {e.strerror or e}", worker, f.path
            ) from None
        if digest != f.digest:
            raise SharedStorageError(
                f"worker {worker}: {f.path} differs from the client's (same size, other content: another "
                "copy, or storage not shared)",
                worker,
                f.path,
            )


def frame_files_missing(paths: dict[str, str]) -> str | None:
    """None when every file a worker said it wrote is here and reads back (header and last rows); else why.

    ``paths`` maps a kind (``exr``, ``png``, ...) to the file; EXR and PNG files are read back as the atomic
    writer does, any other file must exist.
    """
    from cinelens.image.atomic import read_back_error

    for path in paths.values():
        p = Path(path)
        if not p.is_file():
            return f"{path}: not here, though the worker reported it written"
        if p.suffix.lower() in (".exr", ".png"):
            why = read_back_error(p)
            if why:
                return f"{path}: does not read back here: {why}"
    return None
