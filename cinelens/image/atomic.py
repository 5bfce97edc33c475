"""Atomic file writes: write beside the target under a temporary name, check, fsync, then rename.

Every file cinelens writes (EXR, PNG, GIF, contact sheet, JSON, the PSF and kernel caches) goes
through :func:`atomic_path`: the writer fills a temporary file in the target's folder, the write
is checked, the file is flushed to the disk (``fsync``), renamed over the target, and the folder
is flushed so that the rename itself survives a crash. An interrupted or failed write (Ctrl-C, a
crash, a full disk, a read-only folder) never leaves a file under the final name, and the
temporary file is removed. Failures are :class:`~cinelens.errors.ImageIOError` naming the final
path: ``<path>: cannot write: No space left on device``.

OpenImageIO's writers do not raise: :func:`oiio_write` checks every call's result (``open``,
the write, ``close``) and raises with OIIO's message.
"""

from __future__ import annotations

import contextlib
import errno
import os
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import OpenImageIO as oiio

from cinelens.errors import CinelensError, ImageIOError


def _reason(e: BaseException) -> str:
    """An OSError's reason without its path (the caller names the path): ``No space left on device``."""
    return (getattr(e, "strerror", None) or str(e) or type(e).__name__) if isinstance(e, OSError) else str(e)


def write_error(path: str | os.PathLike, e: BaseException | str) -> ImageIOError:
    """``<path>: cannot write: <reason>`` as an :class:`ImageIOError`."""
    reason = e if isinstance(e, str) else _reason(e)
    return ImageIOError(f"{path}: cannot write: {' '.join(str(reason).split()) or 'unknown error'}")


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(folder: Path) -> None:
    """Flush a folder's entries (the rename); a filesystem that cannot is left as it is."""
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError as e:
        if e.errno not in (errno.EINVAL, errno.EBADF, errno.ENOTSUP):
            raise
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` (same extension); on success, fsync and rename it.

    The body writes the temporary file (and raises if that fails). The temporary name is unique
    to the call, so two writers of one file (processes or threads) never share it; the last
    rename wins.

    Raises
    ------
    ImageIOError
        ``<path>: cannot write: <reason>`` for an OSError in the body, a missing temporary
        file, or a failed fsync or rename; the temporary file is removed and nothing new appears
        under ``path``. Other errors of the body (a CinelensError, Ctrl-C) propagate as they are,
        with the same clean-up.
    """
    final = Path(path)
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise write_error(final, e) from None
    tmp = final.with_name(f".{final.stem}.tmp{os.getpid()}-{uuid.uuid4().hex[:8]}{final.suffix}")
    try:
        try:
            yield tmp
        except CinelensError:
            raise
        except OSError as e:
            raise write_error(final, e) from None
        try:
            if not tmp.is_file():
                raise write_error(final, "the writer produced no file")
            _fsync_file(tmp)
            os.replace(tmp, final)
            _fsync_dir(final.parent)
        except OSError as e:
            raise write_error(final, e) from None
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()


def oiio_write(
    path: str | os.PathLike, tmp: Path, spec, write: Callable[[object], bool], what: str = "write"
) -> None:
    """Write ``tmp`` through an OpenImageIO ``ImageOutput``: ``open``, ``write(out)``, ``close``.

    OIIO does not raise: a call returns False, or (the PNG writer, on a short write) returns True
    and leaves the failure in ``geterror()``. Both are checked after every call; either raises
    :class:`ImageIOError` naming ``path`` with OIIO's message. ``what`` names ``write`` in it.
    """
    out = oiio.ImageOutput.create(str(tmp))
    if out is None:
        raise write_error(path, oiio_error(default="no writer for this file type"))

    def check(ok: bool, step: str) -> None:
        message = oiio_error(out, default="").replace(str(tmp), Path(path).name)
        if not ok or message:
            raise write_error(path, _full_disk(tmp) + f"{step} failed" + (f": {message}" if message else ""))

    opened = False
    try:
        check(out.open(str(tmp), spec), "opening the file")
        opened = True
        check(write(out), what)
    except BaseException:
        if opened:
            out.close()
        raise
    check(out.close(), "closing the file")  # buffered data reaches the disk here
    if tmp.stat().st_size == 0:
        raise write_error(path, _full_disk(tmp) + "OpenImageIO wrote no data")
    _check_last_rows(path, tmp)


def _check_last_rows(path: str | os.PathLike, tmp: Path) -> None:
    """Read the last rows of ``tmp`` back: the file is complete only if they are there.

    OpenEXR flushes its last chunks from a destructor that swallows write errors, so on a full disk
    (or past a file-size limit) ``close`` can succeed on a file whose tail is missing. Its chunk
    offset table then points past the end, and reading the last scanline fails.
    """
    why = read_back_error(tmp)
    if why:
        raise write_error(path, _full_disk(tmp) + why)


def read_back_error(path: str | os.PathLike) -> str | None:
    """None when the image at ``path`` opens and its last rows read; else why not, on one line.

    What the atomic writer checks of every file it writes (:func:`_check_last_rows`), and what a farm's
    client checks of each frame a worker says it wrote.
    """
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        return "the file written does not read back: " + oiio_error()
    try:
        spec = inp.spec()
        y = spec.y + spec.height - 1
        if spec.deep:
            ok = inp.read_native_deep_scanlines(0, 0, y, y + 1, 0, 0, spec.nchannels) is not None
        else:
            ok = inp.read_scanline(y, 0, "float") is not None
        message = oiio_error(inp, default="")
    finally:
        inp.close()
    if not ok or message:
        return "the file written is incomplete" + (f": {message}" if message else "")
    return None


def _full_disk(tmp: Path) -> str:
    """``No space left on device: `` when the folder's filesystem is full (OIIO's messages do not say)."""
    try:
        full = os.statvfs(tmp.parent).f_bavail == 0
    except (OSError, AttributeError):
        full = False
    return f"{os.strerror(errno.ENOSPC)}: " if full else ""


#: What :func:`oiio_error` says when OIIO's message is not text (a damaged header quoted back).
NOT_UTF8 = "the file's header is corrupt (its text is not UTF-8)"


def oiio_error(source=None, default: str = "unknown error") -> str:
    """OIIO's pending error message, on one line (``default`` when there is none).

    ``source`` is an ``ImageInput`` / ``ImageOutput`` (else the global error). OIIO quotes what it
    read from a damaged header; bytes that are not UTF-8 make the binding raise
    ``UnicodeDecodeError`` while converting the message, which becomes :data:`NOT_UTF8` instead.
    """
    try:
        text = source.geterror() if source is not None else oiio.geterror()
    except UnicodeDecodeError:
        return NOT_UTF8
    return " ".join(str(text).split()) or default


def write_deep_atomic(path: str | os.PathLike, spec: oiio.ImageSpec, deep: oiio.DeepData) -> Path:
    """Write ``deep`` (filled to ``spec``) as a deep image at ``path``, atomically (:func:`atomic_path`).

    Raises :class:`ImageIOError` (one line) when no writer takes the file type, the format cannot hold
    deep data, or the write fails; nothing is left under ``path`` then."""
    probe = oiio.ImageOutput.create(str(path))
    if probe is None:
        raise write_error(path, oiio_error(default="no writer for this file type"))
    if not probe.supports("deepdata"):
        raise ImageIOError(f"{path}: this format cannot hold deep data; use .exr")
    with atomic_path(path) as tmp:
        oiio_write(path, tmp, spec, lambda out: out.write_deep_image(deep), "writing the deep samples")
    return Path(path)


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write a text file atomically (checked, fsynced); return its path."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)
