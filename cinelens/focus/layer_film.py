"""The film around a layer that its own samples leave: continued under nearer layers, or empty.

The layered composite splats each layer with two kinds of extra samples, both placed cell by cell on the
splat's lattice so that the layer and they tile every cell: :func:`continuation`, opaque samples that
continue the layer under the nearer layers' pin-hole coverage (its colour and depth pushed and pulled in,
:mod:`.fill`), and :func:`complement`, transparent samples for the film around the layer that nothing of it
covers (with them eq. (20) over the layer gives its alpha).
"""

from __future__ import annotations

import torch

from cinelens.focus.fill import dilate, layer_fill
from cinelens.focus.points import Points

#: Continuation samples below this film area (px^2) are left out.
MIN_CONTINUATION = 1e-4


def continuation(
    layer: Points,
    own: torch.Tensor,
    cells: torch.Tensor,
    front: torch.Tensor,
    reach_px: int,
    pad: int,
    fill=None,
    seen: torch.Tensor | None = None,
):
    """Samples that continue ``layer`` under the nearer layers' pin-hole coverage ``front``.

    Opaque samples within ``reach_px`` of the layer's own samples where the nearer layers cover any of a
    pixel, for the film area the layer's own samples leave there, with the colour and depth of its pin-hole
    image ``own`` (:func:`pinhole`, (5, H', W') on the working grid, ``pad`` px around the frame) pushed and
    pulled in. The area is placed cell by cell as the cells are empty (``cells`` (G H', G W'): the layer's
    coverage on the sub-pixel cells, :func:`cell_shares`), so the layer, its continuation and its complement
    tile every cell. ``seen`` (H', W'): the part of each pixel where hidden samples behind this layer show a
    farther surface behind the nearer layers (:func:`cinelens.focus.layers.seen_behind`): the layer is not
    continued there (it is known to be absent: no guess). Returns ``(points, area (H', W'), the area placed on
    the cells (:func:`cell_shares`; :func:`add_cells` adds it to ``cells``))``, or None.
    """
    cov = own[3]
    near = dilate(cov > 0, reach_px)
    # Wherever a nearer layer covers any of a pixel, the layer is taken to continue under all of it that
    # its own samples leave (with motion, its own and the nearer layers' smeared coverages need not add up
    # to 1: what a moving occluder uncovers over the shutter was hidden at every traced instant).
    where = (near & (front > 0)).to(cov.dtype)
    left = 1.0 - cov if seen is None else 1.0 - cov - seen  # what the layer's own and farther samples leave
    area = left.clamp_(min=0.0) * where
    fill = layer_fill(own) if fill is None else fill
    placed = cell_shares(cells, area)
    pts = _virtual(layer, fill, placed, pad, 1.0)
    return None if pts is None else (pts, area, placed)


def complement(
    layer: Points,
    own: torch.Tensor,
    covered: torch.Tensor,
    cells: torch.Tensor,
    reach_px: int,
    pad: int,
    fill=None,
):
    """Transparent samples for the film around ``layer`` that nothing of it covers: within ``reach_px`` of
    its own and continued samples, the film area ``1 - covered`` (their pin-hole coverage), opacity 0, at
    the layer's own depth pushed out (so they blur like the layer). With them eq. (20) over the layer gives
    its alpha: 1 inside, falling across a silhouette over the width of its blur.

    ``cells`` (G H', G W') is the same coverage on the splat's sub-pixel cells (:func:`pinhole`): the
    empty film is placed cell by cell, each cell's share of what its pixel leaves (:func:`cell_shares`),
    so the layer and its complement tile each cell as they tile the film (a pixel half covered by the
    tracer's corner footprints is not complemented by a box over the whole pixel, which would put the
    empty film's share in the wrong half).
    """
    near = dilate(covered > 0, reach_px)  # around the continued samples too, as far as the layer blurs
    fill = layer_fill(own) if fill is None else fill
    area = (1.0 - covered).clamp_(min=0.0) * near
    return _virtual(layer, fill, cell_shares(cells, area), pad, 0.0)


def cell_shares(cells: torch.Tensor, area: torch.Tensor):
    """A per-pixel film area ``area`` (H', W') to be added, spread over each pixel's cells as they are
    empty: cell ``c`` of a pixel gets ``area x e_c / sum e``, ``e_c = max(0, 1/G^2 - cells_c)`` (evenly
    where no cell is empty). Where the footprints tile the film (``cells`` at most ``1/G^2``) that is
    exactly each cell's empty part, so layer and added samples tile every cell; where they overlap (a
    moving layer's smeared path points) the pixel still gets just ``area``.

    Returns ``(pi, pj, area_c)``: the pixels (n,) whose area is over ``MIN_CONTINUATION / G^2`` (no cell
    of any other one can be over :func:`_virtual`'s threshold) and their cells' areas (n, G, G)."""
    G = cells.shape[-1] // area.shape[-1]
    pi, pj = torch.nonzero(area > MIN_CONTINUATION / (G * G), as_tuple=True)
    held = cells.unflatten(0, (area.shape[0], G)).unflatten(2, (area.shape[1], G))[pi, :, pj, :]  # (n, G, G)
    empty = (1.0 / (G * G) - held).clamp_(min=0.0)
    total = empty.sum(dim=(1, 2), keepdim=True)
    share = torch.where(
        total > 0,
        empty / torch.where(total > 0, total, torch.ones_like(total)),
        torch.full_like(empty, 1.0 / (G * G)),
    )
    return pi, pj, share * area[pi, pj][:, None, None]


def add_cells(cells: torch.Tensor, placed) -> None:
    """Add :func:`cell_shares`'s placed areas into the cell coverage ``cells`` (G H', G W'), in place."""
    pi, pj, area_c = placed
    G = area_c.shape[-1]
    g = torch.arange(G, device=cells.device)
    rows = (pi[:, None, None] * G + g[None, :, None]).expand_as(area_c)
    cols = (pj[:, None, None] * G + g[None, None, :]).expand_as(area_c)
    cells.index_put_((rows.reshape(-1), cols.reshape(-1)), area_c.reshape(-1), accumulate=True)


def _virtual(layer: Points, fill: torch.Tensor, placed, pad: int, opacity: float) -> Points | None:
    """Samples for the film areas ``placed`` (:func:`cell_shares`: pixels and the area of each of their
    cells) where they are over :data:`MIN_CONTINUATION`, the given opacity, and the colour and depth of
    the layer's pin-hole image pushed and pulled out to them (``fill`` (4, H', W')). Positions in frame px
    (the grid starts ``pad`` px before the frame).

    A pixel whose cells all get the same area is one sample over the pixel (the common case: film that
    nothing of the layer touches), any other one sample per cell (a silhouette's pixels)."""
    pi, pj, area_c = placed
    G = area_c.shape[-1]
    if pi.numel() == 0:
        return None
    flat = area_c.reshape(-1, G * G)
    hi, lo = flat.amax(1), flat.amin(1)
    per_px = flat.sum(1)
    even = (hi - lo) <= 1e-6 * hi
    parts = []
    one = torch.nonzero(even & (per_px > MIN_CONTINUATION)).squeeze(1)
    if one.numel():
        parts.append(
            _virtual_at(layer, fill, pi[one], pj[one], pi[one], pj[one], per_px[one], pad, opacity, 1)
        )
    uneven = torch.nonzero(~even).squeeze(1)
    if uneven.numel():
        sub = area_c.index_select(0, uneven)  # (m, G, G)
        n, cy, cx = torch.nonzero(sub > MIN_CONTINUATION / (G * G), as_tuple=True)
        if n.numel():
            qi, qj = pi[uneven][n], pj[uneven][n]
            ii, jj = qi * G + cy, qj * G + cx
            order = torch.argsort(ii * (G * (int(pj.max()) + 1)) + jj)  # row-major on the cells, as a scan
            n, qi, qj, ii, jj = n[order], qi[order], qj[order], ii[order], jj[order]
            area = sub[n, cy[order], cx[order]]
            parts.append(_virtual_at(layer, fill, qi, qj, ii, jj, area, pad, opacity, G))
    if not parts:
        return None
    return parts[0] if len(parts) == 1 else parts[0].cat(parts[1])


def _virtual_at(layer: Points, fill, pi, pj, ii, jj, area, pad: int, opacity: float, G: int) -> Points:
    """:func:`_virtual`'s samples at one resolution: one per pixel (``G`` 1) or per cell, at cells
    ``(ii, jj)`` of pixels ``(pi, pj)`` (n,), each with its film ``area`` (n,)."""
    n = ii.numel()
    dev = area.device
    ref = layer.depth
    if opacity > 0:
        rgb = fill[0:3, pi, pj].T.contiguous() * opacity
    else:
        rgb = torch.zeros(n, 3, dtype=layer.rgb.dtype, device=dev)
    return Points(
        x=((jj.to(ref.dtype) + 0.5) / G - pad),
        y=((ii.to(ref.dtype) + 0.5) / G - pad),
        rgb=rgb.to(layer.rgb.dtype),
        depth=fill[3, pi, pj].to(ref.dtype),
        weight=area.to(layer.weight.dtype),
        alpha=torch.full((n,), float(opacity), dtype=layer.alpha.dtype, device=dev),
        footprint=torch.full((n, 4), 0.5 / G, dtype=layer.footprint.dtype, device=dev),
        surface_id=torch.full((n,), -2, dtype=layer.surface_id.dtype, device=dev),
        hidden=torch.zeros(n, dtype=torch.bool, device=dev),
    )
