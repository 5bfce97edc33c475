"""The one guard for torch's CPU thread count.

Work made of many small tensor operations (kernel builds, PSF tables, the focus processor's
tiles) runs best on one torch thread on a busy machine; a stage that wants another count sets it
for the length of a block and puts the caller's count back afterwards.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch


@contextlib.contextmanager
def torch_threads(threads: int | None, device=None) -> Iterator[None]:
    """Run the block with ``threads`` torch CPU threads, then restore the previous count.

    Parameters
    ----------
    threads : int or None
        Threads to use inside the block; ``None`` leaves torch's setting alone.
    device : str, torch.device or None
        The device the block computes on: off the CPU the thread count does not matter and
        nothing is changed.
    """
    if threads is None or (device is not None and torch.device(device).type != "cpu"):
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(int(threads))
    try:
        yield
    finally:
        torch.set_num_threads(before)
