"""Where occlusion depends on the lens point: the part of the frame where a blurred layer lies over another.

The layered composite's "over" weights a farther layer's light by the fraction of the lens that the nearer
layers leave open. That is the thin-lens ray integral wherever either of the two is sharp: if the nearer
layer is sharp, a film point sees it through the whole lens or not at all; if the farther one is, every
ray to the film point meets it at one point, whose light the open part of the lens passes. Only where
both are blurred do the rays that pass a nearer layer's rim see a part of the farther one that depends on
where they cross the lens (docs/focus.md, "Occlusion per lens sector"). A film point ``p`` is then
affected only if its cone of rays meets the nearer layer's silhouette, i.e. ``p`` lies within that
layer's CoC radius ``r_F`` of its pin-hole silhouette, and the farther layer's blurred light (its own
samples, and its continuation under the nearer layer, which reaches ``r_F + r_B`` from them) arrives at
``p``.

:func:`overlap_cells` finds those film points on a grid of :data:`CELL_PX`-px cells, from each layer's
coverage (its samples' film areas summed per cell) and its largest CoC per cell (:func:`layer_cells`):
the silhouettes are the cells whose 3 x 3 neighbourhood is partly covered (inside the samples' extent,
not where they end), the bands and reaches are square dilations (at least the discs they stand for).
Both layers count as blurred where their CoC radius exceeds :data:`BLUR_PX` (chosen from measurements:
docs/focus.md, "Automatic sectors"). The composite through :data:`AUTO_SECTORS` lens sectors is
then made only for the points whose light reaches the region (:class:`SectorRegion`), and blended into
the one-sector composite over a feather of one cell; elsewhere the two are the same image.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F

from cinelens.focus.points import Points

#: Side of the region's cells, px.
CELL_PX = 4
#: A layer counts as blurred where its CoC radius exceeds this, px.
BLUR_PX = 1.0
#: Lens sectors of the automatic composite (8: 0.1 dB below 16 on the spheres at 350 mm, docs/validation.md;
#: 4: 1.3 dB below).
AUTO_SECTORS = 8
#: A cell is part of a silhouette where its neighbourhood's coverage spans more than this (of a cell).
_EDGE = 0.02


@dataclass
class SectorRegion:
    """The part of the frame composited per lens sector.

    Attributes
    ----------
    cells : (Rc, Cc) bool
        The region on the working grid's cells (cell ``(i, j)`` holds grid px ``c i .. c (i + 1) - 1``),
        grown by the feather.
    weight : (h, w) float32
        The sector composite's weight in the box, 1 in the region, falling to 0 across one cell outside it.
    box : (y0, y1, x0, x1)
        The frame rows and columns (half-open) that ``weight`` covers.
    pad : int
        The working grid's margin, px (grid px = frame px + pad).
    """

    cells: torch.Tensor
    weight: torch.Tensor
    box: tuple[int, int, int, int]
    pad: int
    _near: dict = field(default_factory=dict, repr=False)  # the cells grown by k, per k

    @property
    def area_px(self) -> float:
        """The pixels the sector composite contributes to (its weight summed)."""
        return float(self.weight.sum())

    def reaching(self, points: Points, to_frame: tuple[float, float], radius_px: float):
        """Which of ``points`` (a view) have light, spread by at most ``radius_px``, that can reach the
        region: ``(mask (n,) bool, box)``, ``box`` ``(y0, y1, x0, x1)`` frame px holding those points'
        footprints (None where there are none); ``to_frame`` ``(dx, dy)`` moves the view's positions onto
        the frame."""
        n = len(points)
        if n == 0:
            return torch.zeros(0, dtype=torch.bool, device=points.device), None
        x, y, fp = points.positions(points.span, 0, n)
        x, y = x + float(to_frame[0]), y + float(to_frame[1])
        k = int(math.ceil((float(radius_px) + 2.0) / CELL_PX)) + 1
        near = self._near.get(k)
        if near is None:
            near = self._near[k] = dilate(self.cells, k)
        ext = fp.amax(dim=1)
        Rc, Cc = near.shape
        keep = torch.zeros(n, dtype=torch.bool, device=points.device)
        # a footprint's corners each looked up (at most a cell across in practice): wide ones are not missed
        for sy in (-1.0, 1.0):
            for sx in (-1.0, 1.0):
                cy = ((y + sy * ext + self.pad) / CELL_PX).floor().long().clamp_(0, Rc - 1)
                cx = ((x + sx * ext + self.pad) / CELL_PX).floor().long().clamp_(0, Cc - 1)
                keep |= near[cy, cx]
        if not bool(keep.any()):
            return keep, None
        xk, yk, ek = x[keep], y[keep], ext[keep]
        box = (
            int(math.floor(float((yk - ek).min()))),
            int(math.floor(float((yk + ek).max()))) + 1,
            int(math.floor(float((xk - ek).min()))),
            int(math.floor(float((xk + ek).max()))) + 1,
        )
        return keep, box

    def reach_of(self, oy0: int, oy1: int, ox0: int, ox1: int):
        """The part ``(y0, y1, x0, x1)`` of the frame rows and columns given (half-open) inside the box, or
        None."""
        y0, y1, x0, x1 = self.box
        r = (max(oy0, y0), min(oy1, y1), max(ox0, x0), min(ox1, x1))
        return r if r[0] < r[1] and r[2] < r[3] else None


def dilate(mask: torch.Tensor, k: int) -> torch.Tensor:
    """A (R, C) bool ``mask`` grown by ``k`` cells each way (a square), by box sums of cumulative sums
    (the same cost for any ``k``)."""
    if k <= 0 or not bool(mask.any()):
        return mask
    return _box_sum(_box_sum(mask.to(torch.int32), k, 0), k, 1) > 0


def _box_sum(v: torch.Tensor, k: int, dim: int) -> torch.Tensor:
    """The sum of ``v`` (int) over the ``2 k + 1`` cells about each cell along ``dim`` (zeros beyond)."""
    n = v.shape[dim]
    c = torch.cumsum(v, dim=dim)
    c = torch.cat([torch.zeros_like(c.narrow(dim, 0, 1)), c], dim=dim)  # c[i] = sum of v[:i]
    hi = torch.arange(n, device=v.device).add_(k + 1).clamp_(max=n)
    lo = torch.arange(n, device=v.device).sub_(k).clamp_(min=0)
    return c.index_select(dim, hi) - c.index_select(dim, lo)


def _silhouette(cov: torch.Tensor) -> torch.Tensor:
    """The cells (R, C) of a coverage map (fractions of a cell) whose 3 x 3 neighbourhood is partly
    covered."""
    c = cov[None, None]
    hi = F.max_pool2d(c, 3, stride=1, padding=1)[0, 0]
    lo = -F.max_pool2d(-c, 3, stride=1, padding=1)[0, 0]
    return (hi > _EDGE) & (lo < 1.0 - _EDGE)


def layer_cells(x, y, area, radius, rows: int, cols: int, pad: int, layer=None, n_layers: int = 1):
    """Each layer's coverage per cell (its points' film areas, px², over the cell's, clamped to 1) and its
    points' largest CoC radius per cell (px; 0 where none): two (L, Rc, Cc) tensors on a working grid of
    ``rows x cols`` px and margin ``pad``. Inputs (N,): frame positions, areas, CoC radii and (None: all
    0) layer indices ``0 .. n_layers - 1``."""
    Rc, Cc = -(-rows // CELL_PX), -(-cols // CELL_PX)
    cy = ((y + pad) / CELL_PX).floor_().clamp_(0, Rc - 1).long()
    cx = ((x + pad) / CELL_PX).floor_().clamp_(0, Cc - 1).long()
    flat = cy.mul_(Cc).add_(cx)
    if layer is not None:
        flat.add_(layer.long() * (Rc * Cc))
    n = int(n_layers) * Rc * Cc
    cov = torch.zeros(n, dtype=torch.float32, device=x.device)
    cov.index_add_(0, flat, area.to(torch.float32))
    rad = torch.zeros(n, dtype=torch.float32, device=x.device)
    rad.scatter_reduce_(0, flat, radius.to(torch.float32), reduce="amax", include_self=True)
    cov = (cov / float(CELL_PX * CELL_PX)).clamp_(max=1.0)
    return cov.view(n_layers, Rc, Cc), rad.view(n_layers, Rc, Cc)


def overlap_cells(cov: list, rad: list, blur_px: float = BLUR_PX) -> torch.Tensor:
    """The cells (Rc, Cc) bool where a blurred layer's band lies over a farther blurred layer's light
    (module docstring), from each layer's :func:`layer_cells` maps, front to back."""
    L = len(cov)
    region = torch.zeros(cov[0].shape, dtype=torch.bool, device=cov[0].device)
    # A silhouette counts inside the samples' extent: where they end (the overscan's edge) every layer
    # does, and nothing there could be seen past a rim.
    inside = _inner_cells(torch.stack(cov).amax(dim=0) > 0)
    band = None  # the nearer blurred layers' silhouette bands
    r_front = 0.0  # their largest CoC radius at a silhouette, px
    for n in range(L):
        blurred = rad[n] > blur_px
        if not bool(blurred.any()):
            continue
        present = (cov[n] > 0) & blurred
        if band is not None:
            r_b = float(rad[n][present].max())
            reach = dilate(present, int(math.ceil((r_front + 2.0 * r_b) / CELL_PX)) + 1)
            region |= band & reach
        edge = _silhouette(cov[n]) & dilate(blurred, 1) & inside
        if bool(edge.any()):
            r_f = float(dilate_max(rad[n], 1)[edge].max())
            grown = dilate(edge, int(math.ceil(r_f / CELL_PX)) + 1)
            band = grown if band is None else band | grown
            r_front = max(r_front, r_f)
    return region


def _inner_cells(covered: torch.Tensor) -> torch.Tensor:
    """The cells (R, C) more than one cell inside the bounding box of the ``covered`` ones."""
    inner = torch.zeros_like(covered)
    rows, cols = covered.any(dim=1).nonzero(), covered.any(dim=0).nonzero()
    if len(rows) and len(cols):
        r0, r1, c0, c1 = int(rows[0]), int(rows[-1]), int(cols[0]), int(cols[-1])
        inner[r0 + 2 : r1 - 1, c0 + 2 : c1 - 1] = True
    return inner


def dilate_max(v: torch.Tensor, k: int) -> torch.Tensor:
    """The largest value of (R, C) ``v`` within ``k`` cells of each cell."""
    return F.max_pool2d(v[None, None], 2 * k + 1, stride=1, padding=k)[0, 0]


def region_of(cells: torch.Tensor, height: int, width: int, pad: int) -> SectorRegion | None:
    """The :class:`SectorRegion` of the overlap ``cells`` on a working grid of margin ``pad`` (None where
    none of it falls on the frame)."""
    if not bool(cells.any()):
        return None
    grown = dilate(cells, 1)  # the feather's cell
    rows, cols = grown.any(dim=1).nonzero(), grown.any(dim=0).nonzero()
    # the frame px of the grown cells' box and two cells around it (all the feather's average reads)
    m = 2 * CELL_PX
    y0 = max(int(rows[0]) * CELL_PX - pad - m, 0)
    y1 = min((int(rows[-1]) + 1) * CELL_PX - pad + m, height)
    x0 = max(int(cols[0]) * CELL_PX - pad - m, 0)
    x1 = min((int(cols[-1]) + 1) * CELL_PX - pad + m, width)
    if y0 >= y1 or x0 >= x1:
        return None
    gy = torch.arange(y0, y1, device=cells.device).add_(pad).div_(CELL_PX, rounding_mode="floor")
    gx = torch.arange(x0, x1, device=cells.device).add_(pad).div_(CELL_PX, rounding_mode="floor")
    inside_y, inside_x = gy < grown.shape[0], gx < grown.shape[1]  # (the cells round the grid up)
    part = grown[gy.clamp(max=grown.shape[0] - 1)][:, gx.clamp(max=grown.shape[1] - 1)]
    part = (part & inside_y[:, None] & inside_x[None, :]).to(torch.float32)
    # 1 over the region itself, falling to 0 across the feather's cell
    k = 2 * CELL_PX + 1
    weight = F.avg_pool2d(part[None, None], k, stride=1, padding=CELL_PX, count_include_pad=False)
    weight = ((weight[0, 0] - 0.5) * 2.0).clamp_(0.0, 1.0)
    r, c = (weight.amax(dim=1) > 0).nonzero(), (weight.amax(dim=0) > 0).nonzero()
    if not len(r):
        return None
    by0, by1, bx0, bx1 = int(r[0]), int(r[-1]) + 1, int(c[0]), int(c[-1]) + 1
    box = (y0 + by0, y0 + by1, x0 + bx0, x0 + bx1)
    return SectorRegion(grown, weight[by0:by1, bx0:bx1].contiguous(), box, pad)
