"""The geometry of eq. (21) for radial PSFs: areas of a disk or an annulus inside pixel squares.

A radial PSF f(r) puts into a pixel ``∫ f(r) dA_pix(r)``, where ``A_pix(r)`` is the area of the pixel
inside the disk of radius r about the sample — a smooth function of r with a closed form
(:func:`disk_pixel_area`). :func:`annulus_weights` turns a set of annulus edges into the matrix of the area
each pixel of a window covers of each annulus, which the radial tables (:mod:`cinelens.focus.psf_models`)
multiply by the energy density of each annulus.

Lengths are in px, relative to the sample; pixel rectangles follow the raster convention (pixel (i, j)
covers [j, j+1) x [i, i+1), +y down).
"""

from __future__ import annotations

import numpy as np


def _quadrant_area(x: np.ndarray, y: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Signed area of the disk |p| <= r inside the box between the origin and (x, y)."""
    sx, sy = np.sign(x), np.sign(y)
    x = np.minimum(np.abs(x), r)
    y = np.minimum(np.abs(y), r)
    r2 = r * r
    inside = x * x + y * y <= r2
    xc = np.sqrt(np.maximum(r2 - y * y, 0.0))
    xc = np.minimum(xc, x)
    rs = np.where(r > 0, r, 1.0)

    def prim(X):  # ∫0^X sqrt(r² - s²) ds
        return 0.5 * (X * np.sqrt(np.maximum(r2 - X * X, 0.0)) + r2 * np.arcsin(np.clip(X / rs, -1.0, 1.0)))

    out = np.where(inside, x * y, y * xc + prim(x) - prim(xc))
    return sx * sy * np.where(r > 0, out, 0.0)


def disk_pixel_area(x0, x1, y0, y1, r) -> np.ndarray:
    """Area of the disk of radius r about the origin inside the rectangle [x0, x1] x [y0, y1], px²."""
    return (
        _quadrant_area(x1, y1, r)
        - _quadrant_area(x0, y1, r)
        - _quadrant_area(x1, y0, r)
        + _quadrant_area(x0, y0, r)
    )


def window_pixels(half: int, ox: float, oy: float):
    """Pixel rectangles ``(x0, x1, y0, y1)`` of a (2 half + 1)^2 window, each (P,) px, row-major,
    relative to a sample at (ox, oy) inside pixel 0."""
    idx = np.arange(-half, half + 1, dtype=np.float64)
    x0 = np.broadcast_to(idx[None, :] - ox, (idx.size, idx.size)).ravel()
    y0 = np.broadcast_to(idx[:, None] - oy, (idx.size, idx.size)).ravel()
    return x0, x0 + 1.0, y0, y0 + 1.0


def pixel_distance_range(x0, x1, y0, y1):
    """Nearest and farthest distance from the origin to each rectangle, px."""
    nx = np.maximum(np.maximum(x0, -x1), 0.0)
    ny = np.maximum(np.maximum(y0, -y1), 0.0)
    fx = np.maximum(np.abs(x0), np.abs(x1))
    fy = np.maximum(np.abs(y0), np.abs(y1))
    return np.hypot(nx, ny), np.hypot(fx, fy)


def annulus_weights(edges: np.ndarray, half: int, ox: float, oy: float):
    """Sparse matrix W (P x M): W[p, m] = area of pixel p inside annulus [edges[m], edges[m+1]], px².

    P = (2 half + 1)^2 pixels in row-major order, sample at (ox, oy) inside the centre pixel.
    """
    x0, x1, y0, y1 = window_pixels(half, ox, oy)
    dmin, dmax = pixel_distance_range(x0, x1, y0, y1)
    m_count = edges.size - 1
    lo = np.clip(np.searchsorted(edges, dmin, side="right") - 1, 0, m_count - 1)
    hi = np.clip(np.searchsorted(edges, dmax, side="left"), 1, m_count)  # exclusive annulus index
    valid = dmin < edges[-1]
    lo, hi = lo[valid], hi[valid]
    pix = np.flatnonzero(valid)
    n = np.maximum(hi - lo, 0)
    # areas at edges lo..hi for every pixel (ragged, flattened)
    n_e = n + 1
    owner = np.repeat(np.arange(pix.size), n_e)
    first = np.repeat(np.cumsum(n_e) - n_e, n_e)
    m = lo[owner] + (np.arange(owner.size) - first)
    p = pix[owner]
    area = disk_pixel_area(x0[p], x1[p], y0[p], y1[p], edges[m])
    # differences between consecutive edges of the same pixel
    keep = np.ones(owner.size, dtype=bool)
    keep[np.cumsum(n_e) - 1] = False  # last edge of each pixel has no successor
    d_area = area[1:] - area[:-1]
    rows = p[:-1][keep[:-1]]
    cols = m[:-1][keep[:-1]]
    vals = d_area[keep[:-1]]
    size = (2 * half + 1) ** 2
    from scipy import sparse  # here: scipy's start-up only where a table is built

    return sparse.csr_matrix((vals, (rows, cols)), shape=(size, m_count))
