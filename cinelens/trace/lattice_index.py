"""Where each traced lattice point is among the sorted keys: a bitmap of the lattice with ranks.

The adaptive sampler's samples are lattice points ``k = y * stride + x``, kept sorted; the passes after it
(the leaves' corners: weights, footprints, the pixel image, the tracer's hidden and edge passes) look up
millions of points at a time. A binary search reads ~log2(N) scattered keys per point (2.6 of a 1080p
frame's 12.9 s trace). Here a point costs three reads: its byte of the lattice's bitmap (which of 8
lattice points were traced), the byte's rank (how many traced points come before it) and a 2 KiB table
of how many bits of a byte lie below each position. The index holds 5 bits per lattice point (10 bytes
per pixel at two levels of subdivision).
"""

from __future__ import annotations

import torch

#: Per byte value ``v`` (0..255) and bit position ``b`` (0..7), at ``8 v + b``: the set bits of ``v`` below
#: ``b``, and whether bit ``b`` is set.
_VALUES = torch.arange(256)[:, None]
_BITS = torch.arange(8)[None, :]
_POP8 = torch.tensor([bin(v).count("1") for v in range(256)], dtype=torch.int32)
_BELOW = _POP8[_VALUES & ((1 << _BITS) - 1)].flatten()
_SET = ((_VALUES >> _BITS) & 1).bool().flatten()


class LatticeIndex:
    """The positions of sorted unique lattice keys ``keys`` ((N,) int64, each in ``[0, size)``) by key."""

    def __init__(self, keys: torch.Tensor, size: int):
        self.size = int(size)
        dev = keys.device
        byte = torch.zeros((self.size >> 3) + 1, dtype=torch.int32, device=dev)
        bits = (torch.ones_like(keys) << (keys & 7)).to(torch.int32)
        byte.index_add_(0, keys >> 3, bits)  # (the keys are unique: the sum is an OR)
        counts = _POP8.to(dev).index_select(0, byte)
        self.rank = (torch.cumsum(counts, 0, dtype=torch.int64) - counts).to(torch.int32)
        self.byte = byte.to(torch.uint8)
        self._below = _BELOW.to(device=dev, dtype=torch.int32)
        self._set = _SET.to(dev)

    def lookup(self, k: torch.Tensor) -> torch.Tensor:
        """The index into the keys of each lattice point ``k`` (int64, any shape); -1 where it was not
        traced (or lies outside the lattice)."""
        inside = (k >= 0) & (k < self.size)
        k = torch.where(inside, k, torch.zeros_like(k))
        w = k >> 3
        code = self.byte[w].long().mul_(8).add_(k & 7)
        found = self._set[code] & inside
        at = self.rank[w].add_(self._below[code]).long()
        return torch.where(found, at, torch.full_like(at, -1))
