"""The focus processor's slow twins.

Each computes what a fast path of :mod:`cinelens.focus` computes, the plain way: :func:`reference_table`
integrates a model's density over pixel squares by brute-force quadrature (eq. (21)).
"""

from __future__ import annotations

import math

import numpy as np

from cinelens.focus.psf_models import PsfModel, PsfSpec


def reference_table(
    model: PsfModel,
    spec: PsfSpec,
    ox: float,
    oy: float,
    half: int,
    *,
    nodes: int = 48,
    r_max_px: float = math.inf,
    normalise: bool = True,
) -> np.ndarray:
    """Eq. (21) by brute force: ``nodes x nodes`` Gauss-Legendre points in every pixel, one pixel
    at a time, the PSF cut at ``r_max_px``. Slow and plainly right; for tests.
    Returns (2 half + 1, 2 half + 1) float64."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    x = 0.5 * (x + 1.0)
    w = 0.5 * w
    size = 2 * half + 1
    cells = np.arange(size, dtype=np.float64) - half
    # every node of every pixel at once: (row a, column b, node i, node j)
    px = (cells[None, :, None, None] - ox) + x[None, None, None, :]
    py = (cells[:, None, None, None] - oy) + x[None, None, :, None]
    px, py = np.broadcast_arrays(px, py)
    f = model.density(spec, px, py) * (np.hypot(px, py) <= r_max_px)
    out = np.einsum("abij,i,j->ab", f, w, w)
    if normalise:
        out /= out.sum()
    return out
