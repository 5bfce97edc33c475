"""The layered composite's per-layer windows give what the whole working grid gives."""

from __future__ import annotations

import pytest
import torch

from cinelens.focus.composite import _window_fill, layer_fill


@pytest.mark.parametrize("reach", [3, 9, 40])
@pytest.mark.parametrize("where", [(30, 41, 50, 58), (0, 12, 0, 20), (150, 180, 230, 260)])
def test_window_fill_is_the_whole_grids_fill_on_the_window(reach, where):
    """A layer's samples in a corner, the middle or at the edge of a 180 x 260 grid: its fill computed on
    a window around them (the whole grid's pyramid blocks, over a part of it) equals the whole grid's."""
    g = torch.Generator().manual_seed(reach)
    rows, cols = 180, 260
    own = torch.zeros(5, rows, cols)
    y0, y1, x0, x1 = where
    patch = torch.rand(5, y1 - y0, x1 - x0, generator=g)
    patch[3] = (patch[3] > 0.3).float() * patch[3]  # holes in the layer's coverage
    own[:, y0:y1, x0:x1] = patch
    whole = layer_fill(own, reach)
    m = reach + 5
    wy0, wy1, wx0, wx1 = max(y0 - m, 0), min(y1 + m, rows), max(x0 - m, 0), min(x1 + m, cols)
    part = _window_fill(own[:, wy0:wy1, wx0:wx1], reach, rows, cols, wy0, wx0)
    assert part.shape == (4, wy1 - wy0, wx1 - wx0)
    torch.testing.assert_close(part, whole[:, wy0:wy1, wx0:wx1], rtol=1e-5, atol=1e-6)
    assert float(whole[:, wy0:wy1, wx0:wx1].abs().max()) > 0


def test_window_fill_of_an_empty_layer_is_zero():
    assert float(_window_fill(torch.zeros(5, 10, 12), 4, 50, 60, 5, 5).abs().max()) == 0.0
