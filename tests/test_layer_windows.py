"""The layered composite's per-layer windows give what the whole working grid gives."""

from __future__ import annotations

import pytest
import torch

from cinelens.focus.fill import layer_fill, window_fill
from cinelens.focus.pinhole import pinhole
from cinelens.focus.points import Points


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
    part = window_fill(own[:, wy0:wy1, wx0:wx1], reach, rows, cols, wy0, wx0)
    assert part.shape == (4, wy1 - wy0, wx1 - wx0)
    torch.testing.assert_close(part, whole[:, wy0:wy1, wx0:wx1], rtol=1e-5, atol=1e-6)
    assert float(whole[:, wy0:wy1, wx0:wx1].abs().max()) > 0


def test_window_fill_of_an_empty_layer_is_zero():
    assert float(window_fill(torch.zeros(5, 10, 12), 4, 50, 60, 5, 5).abs().max()) == 0.0


def test_pinhole_is_the_same_whichever_way_box_impulses_are_added():
    """Many off-lattice boxes on a small grid (a moving layer's path points) go through one impulse
    plane per phase, a few of them one by one: the pin-hole image is linear in the points, so the whole
    set equals the sum of its parts, image and cells alike."""
    g = torch.Generator().manual_seed(3)
    n = 6000
    pts = Points(
        x=torch.rand(n, generator=g) * 20 + 2,
        y=torch.rand(n, generator=g) * 14 + 2,
        rgb=torch.rand(n, 3, generator=g),
        depth=torch.rand(n, generator=g) * 100 + 300,
        weight=torch.full((n,), 0.3),
        alpha=torch.ones(n),
        footprint=torch.full((n, 4), 0.5),  # pixel-wide boxes off the lattice: bilinear box impulses
        surface_id=torch.zeros(n, dtype=torch.int32),
        hidden=torch.zeros(n, dtype=torch.bool),
    )
    whole, cells = pinhole(pts, 18, 24, pad=2, cells=True)
    parts = [pinhole(pts.chunk(a, a + 20), 18, 24, pad=2, cells=True) for a in range(0, n, 20)]
    torch.testing.assert_close(whole, sum(p[0] for p in parts), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(cells, sum(p[1] for p in parts), rtol=1e-5, atol=1e-5)
    assert float(cells.sum()) == pytest.approx(0.3 * n, rel=1e-4)


def test_halve_is_avg_pool_to_rounding():
    import torch.nn.functional as F

    from cinelens.focus.fill import halve

    g = torch.Generator().manual_seed(2)
    for shape in ((5, 64, 96), (1, 2, 2), (3, 7, 10)):  # (an odd side: pooling's own floor)
        x = torch.rand(shape, generator=g) * 100.0
        ref = F.avg_pool2d(x[None], 2)[0]
        out = halve(x)
        assert out.shape == ref.shape
        assert float((out - ref).abs().max()) <= 2e-7 * 100.0
    t = torch.rand(4, 8, 6, generator=g).transpose(1, 2)  # not contiguous
    assert torch.allclose(halve(t), F.avg_pool2d(t[None], 2)[0])
