"""Column gathers of the per-impulse value tables ``(C, n)``, done row by row.

``values.index_select(1, idx)`` on a ``(C, n)`` float32 tensor takes a strided path on the CPU that costs
about five times ``C`` contiguous one-dimensional gathers (which vectorise), so the hot passes gather
their base values (``C = 5``) one row at a time into one output.
"""

from __future__ import annotations

import torch


def take_columns(values: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``values[:, idx]``: columns ``idx`` (m,) int64 of ``values`` (C, n), as a new (C, m) tensor."""
    if values.device.type != "cpu" or not values.is_contiguous():
        return values.index_select(1, idx)
    out = torch.empty(values.shape[0], idx.shape[0], dtype=values.dtype, device=values.device)
    for c in range(values.shape[0]):
        torch.index_select(values[c], 0, idx, out=out[c])
    return out
