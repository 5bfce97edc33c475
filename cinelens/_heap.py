"""Keep freed memory in the process heap while a frame is processed (glibc; a no-op elsewhere).

glibc's ``malloc`` serves every block above its mmap threshold (at most 32 MiB) with a fresh ``mmap`` and
hands it back to the kernel on ``free``, so each of the many large, short-lived tensors of a frame (impulse
tiles, FFT spectra, per-sample arrays) is page-faulted in again, 4 KiB at a time. Measured on the 2-core
development machine (``python -m bench --only focus``, 1024 x 1024 paper frame): 1.1 M minor faults and
2.2 s of kernel time in a 5.8 s frame; with the heap kept, 15 k faults and 3.1 s in all.

:func:`reuse_freed_memory` turns mmap off (``M_MMAP_MAX = 0``) and raises the trim threshold for the
duration of a block, so freed blocks are reused, then restores glibc's defaults and returns the free heap
to the kernel (``malloc_trim``). See mallopt(3).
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
_depth = 0


def _libc():
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
        libc.malloc_trim.argtypes = (ctypes.c_size_t,)
        return libc
    except (OSError, AttributeError):  # not glibc (musl, macOS): nothing to tune
        return None


_LIBC = _libc()


@contextlib.contextmanager
def reuse_freed_memory():
    """Within the block, freed memory stays in the heap for the next allocation (nestable, thread-safe)."""
    global _depth
    if _LIBC is None:
        yield
        return
    with _lock:
        _depth += 1
        if _depth == 1:
            _LIBC.mallopt(_M_MMAP_MAX, 0)
            _LIBC.mallopt(_M_TRIM_THRESHOLD, _KEEP_BYTES)
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                _LIBC.mallopt(_M_MMAP_MAX, _DEFAULT_MMAP_MAX)
                _LIBC.mallopt(_M_TRIM_THRESHOLD, _DEFAULT_TRIM_THRESHOLD)
                _LIBC.malloc_trim(0)
