"""The tracer's lattice index (cinelens.trace.lattice_index) against its slow twin, a binary search."""

from __future__ import annotations

import pytest
import torch

from cinelens.trace.lattice_index import LatticeIndex


@pytest.mark.parametrize("size", [1, 8, 9, 1000, 123457])
def test_lookup_is_the_binary_search_of_the_sorted_keys(size):
    g = torch.Generator().manual_seed(size)
    keys = torch.unique(torch.randint(0, size, (max(1, size // 3),), generator=g))
    queries = torch.cat([keys, torch.randint(-9, size + 9, (4000,), generator=g)])
    at = torch.searchsorted(keys, queries).clamp_max(keys.numel() - 1)
    expected = torch.where(keys[at] == queries, at, torch.full_like(at, -1))
    got = LatticeIndex(keys, int(keys[-1]) + 1).lookup(queries)
    assert torch.equal(got, expected)
    assert torch.equal(LatticeIndex(keys, int(keys[-1]) + 1).lookup(keys), torch.arange(len(keys)))
