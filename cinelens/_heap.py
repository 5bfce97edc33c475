"""Keep freed memory in the process heap for the next large allocation (glibc; a no-op elsewhere).

glibc's ``malloc`` serves every block above its mmap threshold (at most 32 MiB) with a fresh ``mmap`` and
hands it back to the kernel on ``free``, so each of a frame's many large, short-lived tensors (per-sample
arrays, impulse images, FFT spectra) is page-faulted in again, 4 KiB at a time, and the next frame does it
all over again (docs/focus.md has the figures).

:func:`retain_freed_memory` turns mmap off (``M_MMAP_MAX = 0``) and raises the trim threshold, so freed
blocks stay in the heap and are reused, within a frame and from frame to frame (as PyTorch's CUDA caching
allocator does on the GPU): the process keeps its peak heap. :func:`release_memory` restores glibc's
defaults and hands the free heap back to the kernel (``malloc_trim``). :func:`reuse_freed_memory` does
the first for the duration of a block and the second after it. See mallopt(3).
"""

from __future__ import annotations

import contextlib
import ctypes
import sys
import threading

_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4
_DEFAULT_TRIM_THRESHOLD = 128 * 1024  # mallopt(3) defaults
_DEFAULT_MMAP_MAX = 65536
_KEEP_BYTES = 2**31 - 1  # the largest value mallopt takes (an int)

_lock = threading.Lock()
_depth = 0  # open reuse_freed_memory() blocks
_retained = False  # retain_freed_memory() called and not released


def _libc():
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
        libc.malloc_trim.argtypes = (ctypes.c_size_t,)
        libc.madvise.argtypes = (ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int)
        return libc
    except (OSError, AttributeError):  # not glibc (musl, macOS): nothing to tune
        return None


_LIBC = _libc()


def _keep() -> None:
    _LIBC.mallopt(_M_MMAP_MAX, 0)
    _LIBC.mallopt(_M_TRIM_THRESHOLD, _KEEP_BYTES)


def _restore() -> None:
    _LIBC.mallopt(_M_MMAP_MAX, _DEFAULT_MMAP_MAX)
    _LIBC.mallopt(_M_TRIM_THRESHOLD, _DEFAULT_TRIM_THRESHOLD)
    _LIBC.malloc_trim(0)


def retain_freed_memory() -> None:
    """From now on, freed memory stays in the heap for reuse (until :func:`release_memory`)."""
    global _retained
    if _LIBC is None:
        return
    with _lock:
        if not _retained and _depth == 0:
            _keep()
        _retained = True


def release_memory() -> None:
    """Undo :func:`retain_freed_memory`: glibc's defaults back, the free heap handed to the kernel."""
    global _retained
    if _LIBC is None:
        return
    with _lock:
        if _retained and _depth == 0:
            _restore()
        _retained = False


@contextlib.contextmanager
def reuse_freed_memory():
    """Within the block, freed memory stays in the heap for the next allocation (nestable, thread-safe);
    after it, the defaults are back (unless :func:`retain_freed_memory` is in force)."""
    global _depth
    if _LIBC is None:
        yield
        return
    with _lock:
        _depth += 1
        if _depth == 1 and not _retained:
            _keep()
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0 and not _retained:
                _restore()


# ----------------------------------------------------------------------------------------------
# Pages of memory-mapped files (a PSF bank read from the disk cache)

_MADV_PAGEOUT = 21  # madvise(2), Linux 5.4+: reclaim the pages; a file's clean pages are re-read if used
_PAGE = 4096
_mapped: list[tuple[int, int]] = []  # address ranges of tensors read from mapped files


def note_mapped(tensors) -> None:
    """Remember that these CPU tensors are views of a memory-mapped file (:func:`page_out_mapped`)."""
    spans = [(t.data_ptr(), t.data_ptr() + t.numel() * t.element_size()) for t in tensors if t.numel()]
    if spans:
        with _lock:
            _mapped.append((min(a for a, _ in spans), max(b for _, b in spans)))
            del _mapped[:-16]  # (the last few files)


def page_out_mapped(t) -> None:
    """Hand back to the kernel the resident pages of a tensor read from a memory-mapped file, once it has
    been read: they stay part of the file and are read again if the tensor is used again; nothing is lost
    (for anything else, and where madvise cannot, a no-op). A 4K frame reads a few dozen of its bank's
    ~4 MB tables once each, to floor and phase them: 0.4 GB that would otherwise stay resident."""
    if _LIBC is None or t.device.type != "cpu" or not t.numel():
        return
    a = t.data_ptr()
    b = a + t.numel() * t.element_size()
    if not any(lo <= a and b <= hi for lo, hi in _mapped):
        return
    start, stop = -(-a // _PAGE) * _PAGE, (b // _PAGE) * _PAGE  # whole pages inside the tensor only
    if stop > start:
        _LIBC.madvise(ctypes.c_void_p(start), ctypes.c_size_t(stop - start), ctypes.c_int(_MADV_PAGEOUT))
