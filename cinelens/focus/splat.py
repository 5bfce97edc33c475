"""The accumulation of P&C 1981 eq. (20): every sample's pixel-integrated PSF, summed per pixel.

The paper's algorithm (§3.2, last paragraph) takes one sample at a time: it picks the two nearest depth
tables, interpolates them linearly into a temporary table, displaces its centre to the sample's pixel and
adds the four values (three numerators and the denominator of eq. (20)) of every pixel it overlaps. That
literal form is the slow twin ``tests.reference.focus.reference_splat`` (float64 numpy, used by tests and
as the benchmark's baseline only).

:func:`splat` is the fast path. Eq. (20) is linear in the tables, so splatting the interpolated table
``(1 - t) T_k + t T_k+1`` is the same as putting weight ``(1 - t)`` into an impulse image of table ``k``
and ``t`` into one of table ``k + 1`` (one impulse image per sub-pixel offset), convolving each impulse
image with its table and summing. Each table's convolution is done directly (``conv2d``, small kernels)
or by FFT (large kernels), whichever the cost model says is cheaper, over tiles of the region the
table's samples reach, so memory stays bounded.

Both return the same accumulation ``acc`` of shape ``(5, C, H, W)``: base channels
``[w a r, w a g, w a b, w a, w]`` (``w`` the sample weight, ``a`` the 1/z^2 attenuation or 1, ``r, g, b``
the intensity) each convolved with PSF channel ``c`` of ``C`` (1 for a mono bank, 3 for a chromatic one).
Eq. (20) is then ``acc[c, c] / acc[3, c]`` (``acc[c, 0] / acc[3, 0]`` for a mono bank) and ``acc[4]`` is
the coverage: the film area the samples cover at each pixel, 1 where the samples tile the film.

Coverage that tiles. Every sample stands for a film area, its ``footprint`` (one to four squares about its
position, :class:`cinelens.samples.SampleBuffer`), and carries its ``weight`` spread uniformly over it. The
sub-pixel lattice divides each pixel into ``G x G`` cells of side ``1/G`` px (``G = len(bank.offsets)``);
table phase ``iy G + ix`` is the PSF of a point at the centre of cell ``(iy, ix)``: ``offsets[g] = (g +
1/2) / G``. :func:`footprint_cells` splits each footprint exactly over the cells it overlaps, and each piece
is splatted with its cell's table. Where the footprints tile the film every cell holds exactly its own area
``1/G^2`` and every table sums to 1, so the coverage ``acc[4]`` is exactly 1 whatever the sample pattern
(the tracer's adaptive corners, a flat image's pixel centres, motion paths, overscan); and as a cell never
straddles a pixel boundary, an in-focus table keeps each cell's light in its own pixel. The paper's four
tables (G = 2) sit at a pixel's corner, centre and edge midpoints; here they sit at the centres of its
quarters, so that the cells tile the pixel (docs/focus.md).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F

from cinelens._heap import page_out_mapped
from cinelens.errors import OptionError, check_choice

#: Interpolation weights closer than this to 0 or 1 are snapped to 0 or 1 (in both implementations), so a
#: sample lying on a table's depth does not reach the next table with a sliver of weight: a plane at one
#: depth (the far background of a flat image, a card) is float32 depths a few ulps either side of its
#: table (t ~ 1e-5), and each sliver would cost the neighbouring table a convolution of the whole plane.
#: The snap moves a sample's CoC radius by at most 1e-3 of a table step (2.5e-4 px at the 0.25 px step).
T_SNAP = 1e-3

#: Number of base channels of the accumulation: three numerators, the denominator, the coverage.
N_BASE = 5

METHODS = ("auto", "direct", "fft")

#: Samples handled at a time by :func:`splat`'s per-sample passes (bounds their temporaries).
CHUNK_SAMPLES = 1 << 20

#: Table entries below this fraction of their table's peak are set to zero (and the table rescaled to its
#: sum), in both implementations: diffraction tails reach ~100 px at 1e-12 of the peak and would otherwise
#: make every table the size of the largest.
PSF_FLOOR = 1e-4

#: Seconds, roughly, that a tile costs beyond its FFTs (Python, slicing, the table's spectra at its size).
TILE_OVERHEAD_S = 1e-3

_PREPARED: dict = {}


class LazyTables(Sequence):
    """The tables of a bank as some function of each, made when first asked for and kept: a frame uses
    the few tables its depths fall between, while a 4K bank holds hundreds (and with its box phases
    each is 12 planes)."""

    def __init__(self, n: int, make):
        self._n, self._make, self._made = int(n), make, {}

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, k):
        if isinstance(k, slice):
            return [self[i] for i in range(*k.indices(self._n))]
        k = int(k)
        if k < 0:
            k += self._n
        if not 0 <= k < self._n:
            raise IndexError(k)
        hit = self._made.get(k)
        if hit is None:
            hit = self._made[k] = self._make(k)
        return hit


def prepare_tables(bank, floor: float = PSF_FLOOR) -> LazyTables:
    """The bank's tables with entries below ``floor x peak`` zeroed, rescaled and cropped to their support.

    Each (channel, offset) slice keeps its sum (1 for the contract's tables); the result is cropped to the
    smallest centred odd square holding every non-zero entry. Made per table when first used; cached per
    bank (the last few).
    """
    key = (id(bank), float(floor))
    hit = _PREPARED.get(key)
    if hit is not None and hit[0] is bank:
        return hit[1]
    out = LazyTables(len(bank.tables), lambda k: _floored_and_released(bank.tables[k], float(floor)))
    if len(_PREPARED) > 8:
        _PREPARED.clear()
    _PREPARED[key] = (bank, out)
    return out


def _floored_and_released(t: torch.Tensor, floor: float) -> torch.Tensor:
    """:func:`_floored`, then the raw table's pages handed back if it was read from a mapped cache entry
    (the prepared table is kept; the raw one is re-read from the file should it be needed again)."""
    out = _floored(t, floor)
    page_out_mapped(t)
    return out


def _floored(t: torch.Tensor, floor: float) -> torch.Tensor:
    """One table of :func:`prepare_tables`."""
    t64 = t.double()
    peak = t64.amax(dim=(-1, -2), keepdim=True)
    kept = torch.where(t64 >= floor * peak, t64, torch.zeros_like(t64))
    total, left = t64.sum(dim=(-1, -2), keepdim=True), kept.sum(dim=(-1, -2), keepdim=True)
    kept = kept * torch.where(left > 0, total / torch.where(left > 0, left, 1), 0)
    S = t.shape[-1]
    nz = torch.nonzero(kept.abs().sum(dim=(0, 1, 2)) > 0)
    r = int((nz - S // 2).abs().max()) if len(nz) else 0
    c = S // 2
    return kept[..., c - r : c + r + 1, c - r : c + r + 1].to(torch.float32).contiguous()


#: Footprint squares smaller than this (px) are treated as points (they fall in one cell).
POINT_SIDE = 1e-9


def _box_cells(u0: torch.Tensor, u1: torch.Tensor):
    """Cells of unit side overlapped by the intervals ``[u0, u1]`` (lattice units), (N,) float64 each.

    Returns ``(first, overlaps)``: the first cell index (N,) int64 and the overlap of each interval with
    cells ``first + t``, (N, T) float64 (``T`` the most cells any interval spans; 0 past an interval's end).
    A zero-length interval (a point) overlaps its own cell by 1.
    """
    first = torch.floor(u0)
    point = (u1 - u0) <= POINT_SIDE
    last = torch.where(point, first, torch.ceil(u1) - 1)
    last = torch.maximum(last, first)
    T = int((last - first).max()) + 1 if u0.numel() else 1
    t = torch.arange(T, dtype=torch.float64, device=u0.device)
    lo = first[:, None] + t
    ov = (torch.minimum(u1[:, None], lo + 1) - torch.maximum(u0[:, None], lo)).clamp_min_(0.0)
    ov = torch.where(point[:, None], (t == 0).to(ov.dtype).expand_as(ov), ov)
    return first.long(), ov


def _small_footprint_cells(x, y, q, grid: int):
    """:func:`footprint_cells` for footprints whose quadrant squares are at most one cell wide (the
    tracer's corners at any refinement): each lies in the 3 x 3 cells around the sample's, and its shares
    of them are sums of the four quadrants' separable overlaps (fixed-size arrays, no per-piece search).
    ``x, y`` (n,) px, ``q`` (n, 4) px; returns ``footprint_cells``'s ``(src, i, j, phase, frac)``."""
    G = int(grid)
    n = x.shape[0]
    u, v = x * G, y * G
    cu, cv = torch.floor(u), torch.floor(v)
    du, dv = u - cu, v - cv  # position within the sample's cell, [0, 1)
    s = q * G  # quadrant sides, cells: (x-, y-), (x+, y-), (x-, y+), (x+, y+)

    def overlaps(d, side, negative):
        """(3, n): a quadrant's overlap with cells -1, 0, +1 of the axis (cell units)."""
        if negative:  # [d - side, d] within cells -1 and 0
            return torch.stack([(side - d).clamp_(min=0.0), torch.minimum(d, side), torch.zeros_like(d)])
        e = 1.0 - d  # [d, d + side] within cells 0 and +1
        return torch.stack([torch.zeros_like(d), torch.minimum(e, side), (side - e).clamp_(min=0.0)])

    area = None
    for k, (sx, sy) in enumerate(((True, True), (False, True), (True, False), (False, False))):
        ox = overlaps(du, s[:, k], sx)
        oy = overlaps(dv, s[:, k], sy)
        part = oy[:, None, :] * ox[None, :, :]  # (3, 3, n): rows dy, columns dx
        area = part if area is None else area.add_(part)
    area = area.reshape(9, n)
    total = area.sum(dim=0)
    frac = area / torch.where(total > 0, total, torch.ones_like(total))
    point = total <= 0  # a footprint of zero area: all in its own cell
    frac[4] = torch.where(point, torch.ones_like(total), frac[4])
    t = torch.arange(-1, 2, device=x.device, dtype=torch.int64)
    lu = cu.long()[None, :] + t[:, None]  # (3, n) lattice columns
    lv = cv.long()[None, :] + t[:, None]
    pj = torch.div(lu, G, rounding_mode="floor")
    pi = torch.div(lv, G, rounding_mode="floor")
    su, sv = lu - pj * G, lv - pi * G
    i = pi[:, None, :].expand(3, 3, n).reshape(9, n)
    j = pj[None, :, :].expand(3, 3, n).reshape(9, n)
    phase = (sv[:, None, :] * G + su[None, :, :]).reshape(9, n)
    nz = torch.nonzero(frac.view(-1) > 0).squeeze(1)
    src = torch.remainder(nz, n)
    return src, i.reshape(-1)[nz], j.reshape(-1)[nz], phase.reshape(-1)[nz], frac.view(-1)[nz]


def footprint_cells(x_px, y_px, footprint, grid: int):
    """Split each sample's footprint exactly over the lattice cells (side ``1/grid`` px) it overlaps.

    Parameters
    ----------
    x_px, y_px : (N,) raster position, px.
    footprint : (N, 4) the sides of the four quadrant squares, px, ordered (x-, y-), (x+, y-), (x-, y+),
        (x+, y+) (:class:`cinelens.samples.SampleBuffer`); a sample whose four sides are equal is one
        centred box.
    grid : int
        ``G``, cells per pixel side.

    Returns
    -------
    src : (M,) int64, the sample each piece belongs to (pieces of a sample are not contiguous).
    i, j : (M,) int64, pixel row and column of the piece's cell.
    phase : (M,) int64, ``iy * G + ix``: the cell within its pixel (the table phase).
    frac : (M,) float64, the share of the sample's footprint area in that cell (a sample's shares sum to
        1; a footprint of zero area is a point, all in its own cell).
    """
    G = int(grid)
    x = torch.as_tensor(x_px).double()
    y = torch.as_tensor(y_px).double()
    q = torch.as_tensor(footprint, device=x.device).double()
    n = x.shape[0]
    dev = x.device
    small = (q <= 1.0 / G).all(dim=1)
    if n and bool(small.all()):
        return _small_footprint_cells(x, y, q, G)
    if bool(small.any()):  # the small ones the fast way, the others below
        a = torch.nonzero(small).squeeze(1)
        b = torch.nonzero(~small).squeeze(1)
        one = _small_footprint_cells(x[a], y[a], q[a], G)
        two = footprint_cells(x[b], y[b], q[b], G)
        rest = tuple(torch.cat([p, r]) for p, r in zip(one[1:], two[1:], strict=True))
        return (torch.cat([a[one[0]], b[two[0]]]),) + rest
    box = (q == q[:, :1]).all(dim=1)  # one centred box (the common case)
    parts = []  # (samples, x0, x1, y0, y1): boxes in px
    b = torch.nonzero(box).squeeze(1)
    if b.numel():
        h = q[b, 0]
        parts.append((b, x[b] - h, x[b] + h, y[b] - h, y[b] + h))
    o = torch.nonzero(~box).squeeze(1)
    if o.numel():
        for k, (sx, sy) in enumerate(((-1, -1), (1, -1), (-1, 1), (1, 1))):
            side = q[o, k]
            keep = side > 0
            ok, side = o[keep], side[keep]
            xs, ys = x[ok], y[ok]
            x0, x1 = (xs - side, xs) if sx < 0 else (xs, xs + side)
            y0, y1 = (ys - side, ys) if sy < 0 else (ys, ys + side)
            parts.append((ok, x0, x1, y0, y1))
    src, cx, cy, area = [], [], [], []
    for s_idx, x0, x1, y0, y1 in parts:
        if s_idx.numel() == 0:
            continue
        fx, ox = _box_cells(x0 * G, x1 * G)
        fy, oy = _box_cells(y0 * G, y1 * G)
        ov = oy[:, :, None] * ox[:, None, :]  # (n, Ty, Tx), lattice units^2
        keep = ov > 0
        nz = keep.nonzero(as_tuple=True)
        src.append(s_idx[nz[0]])
        cy.append(fy[nz[0]] + nz[1])
        cx.append(fx[nz[0]] + nz[2])
        area.append(ov[keep])
    if not src:
        e = torch.zeros(0, dtype=torch.int64, device=dev)
        return e, e, e, e, torch.zeros(0, dtype=torch.float64, device=dev)
    src, cx, cy, area = torch.cat(src), torch.cat(cx), torch.cat(cy), torch.cat(area)
    total = torch.zeros(n, dtype=torch.float64, device=dev).index_add_(0, src, area)
    frac = area / total[src]
    j = torch.div(cx, G, rounding_mode="floor")
    i = torch.div(cy, G, rounding_mode="floor")
    phase = (cy - i * G) * G + (cx - j * G)
    return src, i, j, phase, frac


#: Box footprints with tables of their own ("box phases"), as sides in lattice cells, each centred on a
#: corner of the cell lattice: a flat image's pixels (2 cells about the pixel's centre, G = 2), the tracer's
#: corner samples (2 cells about a pixel corner), the paper's half-pixel sample grid (1 cell about a cell
#: corner). Such a sample is one impulse of its box table instead of up to 4 pieces of cell tables; the
#: box tables are the exact combinations of the cell tables its pieces would use (the same result).
BOX_CELLS = (1, 2)

_PHASED: dict = {}


def phase_count(grid: int) -> int:
    """Table phases for ``grid``: ``G^2`` cell phases, then ``G^2`` box phases per :data:`BOX_CELLS` size."""
    return grid * grid * (1 + len(BOX_CELLS))


def _box_weights(m: int) -> list[tuple[int, float]]:
    """``(t, weight)``: the share of a box of ``m`` cells centred on lattice corner ``c`` in cell
    ``c + t``."""
    h = m / 2.0
    out = []
    for t in range(-math.ceil(h), math.ceil(h)):
        ov = min(h, t + 1.0) - max(-h, float(t))
        if ov > 0:
            out.append((t, ov / m))
    return out


def phase_tables(bank, floor: float = PSF_FLOOR) -> LazyTables:
    """Every table with all its phases, (C, phase_count(G), S + 2, S + 2) float32, centred on the
    impulse's pixel: the cell phases of :func:`prepare_tables` (padded by one pixel), then the box phases
    (:data:`BOX_CELLS`; box ``b``, corner ``(cy, cx)`` is phase ``G^2 (1 + b) + cy G + cx``, the corner at
    ``(j + cx / G, i + cy / G)`` of pixel ``(i, j)``). Cached per bank (the last few)."""
    key = (id(bank), float(floor))
    hit = _PHASED.get(key)
    if hit is not None and hit[0] is bank:
        return hit[1]
    prepared = prepare_tables(bank, floor)
    out = LazyTables(len(prepared), lambda k: _phased(prepared[k]))
    if len(_PHASED) > 8:
        _PHASED.clear()
    _PHASED[key] = (bank, out)
    return out


def _phased(t: torch.Tensor) -> torch.Tensor:
    """One table of :func:`phase_tables` from its :func:`prepare_tables` table."""
    C, G, _, S, _ = t.shape
    P = G * G
    t64 = t.double()
    full = torch.zeros(C, phase_count(G), S + 2, S + 2, dtype=torch.float64, device=t.device)
    full[:, :P, 1 : S + 1, 1 : S + 1] = t64.reshape(C, P, S, S)
    for b, m in enumerate(BOX_CELLS):
        wts = _box_weights(m)
        for cy in range(G):
            for cx in range(G):
                ph = P * (1 + b) + cy * G + cx
                for ty, wy in wts:
                    sy, py = divmod(cy + ty, G)  # pixel shift (-1, 0) and cell row of the piece
                    for tx, wx in wts:
                        sx, px = divmod(cx + tx, G)
                        full[:, ph, 1 + sy : 1 + sy + S, 1 + sx : 1 + sx + S] += wy * wx * t64[:, py, px]
    return full.to(torch.float32)


def _cropped(kern: torch.Tensor) -> torch.Tensor:
    """``kern`` (C, U, S, S) cropped to the smallest centred odd square holding its non-zero entries."""
    S = kern.shape[-1]
    nz = torch.nonzero(kern.abs().sum(dim=(0, 1)) > 0)
    r = int((nz - S // 2).abs().max()) if len(nz) else 0
    c = S // 2
    return kern[..., c - r : c + r + 1, c - r : c + r + 1].contiguous()


#: How a sample becomes table impulses (:func:`footprint_kinds`): split over the cells its footprint
#: overlaps, one impulse of a box phase, or four bilinear impulses of box (or cell) phases.
GENERAL, BOXED, BILINEAR = 0, 1, 2


def footprint_kinds(x_px, y_px, footprint, grid: int):
    """How each sample becomes impulses of the table phases (:func:`phase_tables`), and its boxed impulse.

    * ``BOXED``: a centred box of 1 or 2 cells (:data:`BOX_CELLS`) on a corner of the cell lattice is one
      impulse of its box phase.
    * ``BILINEAR``: such a box anywhere else (a motion path's points, a magnified pixel), or a centred box
      narrower than a cell, is four impulses (:func:`bilinear_corners`).
    * ``GENERAL``: any other footprint is split over the cells it overlaps (:func:`footprint_cells`).

    Returns ``(kind (N,), i (N,), j (N,), phase (N,))`` int64: ``i, j`` the pixel of the sample's position,
    ``phase`` the boxed impulse's (-1 where not boxed).
    """
    G = int(grid)
    x = torch.as_tensor(x_px)
    y = torch.as_tensor(y_px)
    q = torch.as_tensor(footprint, device=x.device)
    xg, yg = x * G, y * G  # exact: G is small and positions are far below 2^24 px
    fx, fy = torch.floor(xg), torch.floor(yg)
    q0 = q[:, 0]
    centred = (q[:, 1] == q0) & (q[:, 2] == q0) & (q[:, 3] == q0)
    on_corner = (xg == fx) & (yg == fy)
    m = q0 * (2 * G)
    size = torch.full(m.shape, -1, dtype=torch.int64, device=x.device)
    for b, cells in enumerate(BOX_CELLS):
        size.masked_fill_(centred & (m == cells), b)
    boxed = (size >= 0) & on_corner
    kind = torch.full(m.shape, GENERAL, dtype=torch.int64, device=x.device)
    small = centred & (m > 0) & (m <= 1)  # within two cells per axis wherever it lies
    kind.masked_fill_((size >= 0) | small, BILINEAR).masked_fill_(boxed, BOXED)
    j = torch.floor(x).long()
    i = torch.floor(y).long()
    phase = (size + 1).mul_(G * G).add_((fy.long() - i * G) * G).add_(fx.long() - j * G)
    return kind, i, j, phase.masked_fill_(~boxed, -1)


def bilinear_corners(x_px, y_px, side_px, grid: int):
    """Centred boxes of 2 cells' side, or of at most 1 cell, anywhere on the film, as the first of their
    four bilinear impulses (:func:`bilinear_impulses` makes all four).

    A box's share of each cell is piecewise linear in its position, with breaks where its edges cross
    cell boundaries: at the lattice's corners for a box of 2 cells. Between two neighbouring corners the
    share is therefore the linear interpolation of the shares at the two, and in 2-D the bilinear one: a
    2-cell box is the bilinear mix of the 2-cell box phases at the four lattice corners around its centre
    (the same light as :func:`footprint_cells`'s split, in 4 impulses instead of up to 9). A box of at most
    one cell lies in at most two cells per axis, ``c`` and ``c + 1``: its shares of them are the weights
    ``1 - f`` and ``f`` of the four cell phases.

    Parameters
    ----------
    x_px, y_px : (n,) box centres, px.
    side_px : (n,) box sides, px: ``2 / G``, or in ``(0, 1 / G]``.
    grid : int, ``G``.

    Returns
    -------
    i, j, phase : (n,) int64, pixel row, column and table phase of the corner (or cell) up and left of the
        box's centre.
    fy, fx : (n,) float32, the centre's position past it towards the next one, in [0, 1).
    """
    G = int(grid)
    x = torch.as_tensor(x_px).double()
    y = torch.as_tensor(y_px).double()
    m = torch.as_tensor(side_px, device=x.device).double() * G  # sides, cells
    odd = m < 1.5  # at most one cell: cell phases
    half = torch.where(odd, m * 0.5, torch.zeros_like(m))
    safe = torch.where(odd, m, torch.ones_like(m))

    def axis(p):
        u = p * G - half  # a 2-cell box: its centre; a narrower one: its left (upper) edge
        c = torch.floor(u)
        f = u - c
        # the narrower box's share of cell c + 1: what lies past it (m - (1 - f), at least 0), over m
        f = torch.where(odd, (m - (1.0 - f)).clamp_(min=0.0) / safe, f)
        lat = c.long()
        pix = torch.div(lat, G, rounding_mode="floor")
        return pix, lat - pix * G, f.to(torch.float32)

    j, sx, fx = axis(x)
    i, sy, fy = axis(y)
    box2 = G * G * (1 + BOX_CELLS.index(2))
    phase = (sy * G + sx).add_(box2 * (~odd).long())
    return i, j, phase, fy, fx


def bilinear_impulses(i, j, phase, fy, fx, grid: int):
    """The four impulses of each box of :func:`bilinear_corners` (its first corner ``i, j, phase`` and
    fractions ``fy, fx``): ``(i, j, phase, weight)``, each (4, n) (weight float32; some may be 0; a box's
    four sum to 1), ordered (0, 0), (0, 1), (1, 0), (1, 1) down and right of the first."""
    G = int(grid)
    sx = torch.remainder(phase, G)
    sy = torch.remainder(torch.div(phase, G, rounding_mode="floor"), G)
    base = phase - sy * G - sx
    sx1 = sx + 1
    cx = (sx1 >= G).long()
    j1, sx1 = j + cx, sx1 - cx * G
    sy1 = sy + 1
    cy = (sy1 >= G).long()
    i1, sy1 = i + cy, sy1 - cy * G
    wx0, wy0 = 1.0 - fx, 1.0 - fy
    ii = torch.stack([i, i, i1, i1])
    jj = torch.stack([j, j1, j, j1])
    ph = torch.stack([base + sy * G + sx, base + sy * G + sx1, base + sy1 * G + sx, base + sy1 * G + sx1])
    w = torch.stack([wy0 * wx0, wy0 * fx, fy * wx0, fy * fx])
    return ii, jj, ph, w


def footprint_pieces(x_px, y_px, footprint, grid: int):
    """Each sample as impulses of the table phases: ``(src, i, j, phase, frac)`` as in
    :func:`footprint_cells` (``frac`` None when every sample is one boxed impulse, ``src`` then 0..N-1):
    boxed samples first, then the bilinear impulses of off-lattice boxes, then the cell pieces of the
    others (:func:`footprint_kinds`)."""
    kind, i, j, phase = footprint_kinds(x_px, y_px, footprint, grid)
    if bool((kind == BOXED).all()):
        return torch.arange(i.shape[0], device=i.device), i, j, phase, None
    x, y = torch.as_tensor(x_px), torch.as_tensor(y_px)
    q = torch.as_tensor(footprint, device=i.device)
    f64 = torch.float64
    sel = torch.nonzero(kind == BOXED).squeeze(1)
    src, ii, jj, ph, fr = [sel], [i[sel]], [j[sel]], [phase[sel]], [torch.ones(sel.shape[0], dtype=f64)]
    bil = torch.nonzero(kind == BILINEAR).squeeze(1)
    if bil.numel():
        bi, bj, bp, bw = bilinear_impulses(*bilinear_corners(x[bil], y[bil], q[bil, 0] * 2, grid), grid)
        nz = bw > 0
        src.append(bil[None, :].expand_as(bw)[nz])
        ii.append(bi[nz])
        jj.append(bj[nz])
        ph.append(bp[nz])
        fr.append(bw[nz])
    rest = torch.nonzero(kind == GENERAL).squeeze(1)
    if rest.numel():
        s2, i2, j2, p2, f2 = footprint_cells(x[rest], y[rest], q[rest], grid)
        src.append(rest[s2])
        ii.append(i2)
        jj.append(j2)
        ph.append(p2)
        fr.append(f2)
    return (
        torch.cat(src),
        torch.cat(ii),
        torch.cat(jj),
        torch.cat(ph),
        torch.cat([f.to(device=i.device) for f in fr]),
    )


@functools.lru_cache(maxsize=8)
def box_folds(grid: int) -> dict[int, list[tuple[int, int, int, float]]]:
    """Each box phase (:func:`phase_tables`) as the cell phases its box covers: ``{phase: [(cell phase,
    pixel row shift, pixel column shift, share), ...]}`` (an impulse of the box phase at pixel ``(i, j)``
    is the same light as impulses ``share`` of those cell phases at ``(i + row shift, j + column
    shift)``). Cached: do not modify the result."""
    G = int(grid)
    P = G * G
    out = {}
    for b, m in enumerate(BOX_CELLS):
        wts = _box_weights(m)
        for cy in range(G):
            for cx in range(G):
                pieces = []
                for ty, wy in wts:
                    sy, py = divmod(cy + ty, G)
                    for tx, wx in wts:
                        sx, px = divmod(cx + tx, G)
                        pieces.append((py * G + px, sy, sx, float(wy * wx)))
                out[P * (1 + b) + cy * G + cx] = pieces
    return out


def interpolation(bank, depth_mm: torch.Tensor):
    """The two nearest tables and their weights ``(k0, k1, 1 - t, t)``; ``t`` snapped (:data:`T_SNAP`)."""
    k0, t = bank.lookup(depth_mm.double())
    k0 = k0.long()
    t = t.double()
    t = t.masked_fill(t < T_SNAP, 0.0).masked_fill_(t > 1.0 - T_SNAP, 1.0)
    k1 = torch.clamp(k0 + 1, max=len(bank.tables) - 1)
    return k0, k1, 1.0 - t, t


#: What the fifth base channel accumulates: ``"coverage"`` the opaque film area ``w alpha`` (the layered
#: composite's coverage), ``"denominator"`` every sample's ``w a`` (eq. (20)'s denominator over all samples,
#: transparent ones included: the paper mode divides colour and alpha by it).
LAST_CHANNELS = ("coverage", "denominator")


def base_values(
    rgb: torch.Tensor,
    depth_mm: torch.Tensor,
    weight: torch.Tensor,
    alpha: torch.Tensor | None = None,
    *,
    attenuation: bool,
    z_ref_mm: float,
    dtype: torch.dtype = torch.float64,
    last: str = "coverage",
) -> torch.Tensor:
    """Per-sample base channels ``[w a R, w a G, w a B, w a alpha, last]``, (5, N) in ``dtype``.

    ``R, G, B`` are premultiplied by the opacity ``alpha`` (1 without one); ``last`` is ``w alpha`` or
    ``w a`` (:data:`LAST_CHANNELS`). ``a = (z_ref / z)^2`` is the paper's 1/z^2 factor (eq. (20)) scaled by
    the constant ``z_ref^2`` so it stays near 1 in float32 (the scale cancels in the normalised eq. (20));
    ``a = 1`` without attenuation. ``a`` is computed in float64 whatever ``dtype`` (the reference uses
    float64, the fast path float32).
    """
    w = weight.to(dtype)
    wa = (
        w * (z_ref_mm / depth_mm.to(torch.float64)).square_().to(dtype) if attenuation else w
    )  # P&C 1981, eq. (20): 1/z^2
    vals = torch.empty(N_BASE, w.shape[0], dtype=dtype, device=w.device)
    torch.mul(rgb.to(dtype).T, wa, out=vals[:3])
    if alpha is None:
        vals[3] = wa
        vals[4] = w if last == "coverage" else wa
    else:
        a = alpha.to(dtype)
        torch.mul(wa, a, out=vals[3])
        if last == "coverage":
            torch.mul(w, a, out=vals[4])
        else:
            vals[4] = wa
    return vals


def check_raster(bank, height: int, width: int) -> tuple[int, int]:
    """``(G, C)`` of ``bank`` (sub-pixel offsets per axis, PSF channels); an empty raster is an error."""
    if int(height) < 1 or int(width) < 1:
        raise OptionError("raster", f"{width}x{height}", "a raster of at least 1x1 px")
    grid = len(bank.offsets)
    C = int(bank.tables[0].shape[0])
    return grid, C


@functools.lru_cache(maxsize=4096)
def _next_fast(n: int) -> int:
    """Smallest 2^a 3^b 5^c >= n (fast FFT sizes)."""
    best = 1 << max(0, (n - 1).bit_length())
    p5 = 1
    while p5 < best:
        p35 = p5
        while p35 < best:
            v = p35
            while v < n:
                v *= 2
            best = min(best, v)
            p35 *= 3
        p5 *= 5
    return best


def _fft_cost(h: int, w: int, P: int, C: int) -> float:
    """Seconds, roughly, for an FFT tile (cost model: ~1e-9 s per channel per n log2 n on one CPU thread)."""
    a = _next_fast(h) * _next_fast(w)
    return 1.0e-9 * (N_BASE * P + P + N_BASE * C + C) * a * math.log2(max(a, 2))


def _direct_cost(h: int, w: int, s: int, P: int, C: int) -> float:
    """Seconds, roughly, for a direct tile (:func:`_direct`): ~7e-11 s per MAC on one CPU thread, with a
    floor for small kernels (the passes over memory)."""
    return 7e-11 * float(h * w * max(s * s, 100)) * N_BASE * P * C


def _direct(x: torch.Tensor, kflip: torch.Tensor) -> torch.Tensor:
    """The correlation of ``x`` (B, P, h + S - 1, w + S - 1) with ``kflip`` (C, P, S, S), summed over the
    P phases: (B, C, h, w) (``F.conv2d(x, kflip)``).

    Laid out channels-last, where CPU convolutions vectorise over channels; a mono table (C = 1) as one
    depthwise convolution per (base channel, phase) and a sum over the phases, ~3x faster than the dense
    convolution on a CPU at these channel counts."""
    B, P, hp, wp = x.shape
    C, _, S, _ = kflip.shape
    if C == 1 and S >= 5:
        xi = x.reshape(1, B * P, hp, wp).contiguous(memory_format=torch.channels_last)
        y = F.conv2d(xi, kflip[0][:, None].repeat(B, 1, 1, 1), groups=B * P)  # (1, B P, h, w)
        return y.view(B, P, hp - S + 1, wp - S + 1).sum(1, keepdim=True)
    return F.conv2d(x.contiguous(memory_format=torch.channels_last), kflip).contiguous()


def _tile_grid(h: int, w: int, r: int, tile_px: int, P: int, C: int) -> tuple[int, int]:
    """Rows and columns of tiles for an ``h`` x ``w`` px output region, each at most ``tile_px**2`` px.

    Tiles bound the memory of one FFT, not its shape: a tall strip (a receding face's depth band) stays
    one tile instead of being cut into ``tile_px`` squares, each of which would be transformed with its
    own ``2 r`` px border. Among tilings into equal tiles within the area, the one with the least FFT cost.
    """
    limit = max(1, int(tile_px) ** 2)
    lowest = -(-h // limit)  # fewest tile rows with tiles of at most ``limit`` rows
    guess = -(-h // int(tile_px))
    best = None
    for ny in sorted({max(lowest, min(h, c)) for c in (1, 2, 3, 4, guess - 1, guess, guess + 1, 2 * guess)}):
        th = -(-h // ny)
        nx = -(-w // (limit // th))
        tw = -(-w // nx)
        cost = ny * nx * (_fft_cost(th + 2 * r, tw + 2 * r, P, C) + TILE_OVERHEAD_S)
        if best is None or cost < best[0]:
            best = (cost, ny, nx)
    return best[1], best[2]


class PointSet:
    """Points for :func:`splat`: positions (N,) px, rgb (N, 3), depth (N,) mm, weight (N,) px^2, alpha (N,)
    or None, footprint (N, 4) px or None (a box of area ``weight``); with ``rows`` (n,) int, only those rows
    of the arrays (gathered when used, never copied whole); ``shift`` (dx, dy) px is added to positions."""

    def __init__(self, x, y, rgb, z, w, a_op=None, fp=None, *, rows=None, shift=(0.0, 0.0)):
        dev = torch.as_tensor(x).device
        self.x = torch.as_tensor(x, device=dev)
        self.y = torch.as_tensor(y, device=dev)
        self.rgb = torch.as_tensor(rgb, device=dev)
        self.z = torch.as_tensor(z, device=dev)
        self.w = torch.as_tensor(w, device=dev)
        self.a_op = None if a_op is None else torch.as_tensor(a_op, device=dev)
        self.fp = None if fp is None else torch.as_tensor(fp, device=dev)
        self.rows = None if rows is None else torch.as_tensor(rows, device=dev)
        self.dx, self.dy = float(shift[0]), float(shift[1])
        self.n = int(self.z.shape[0] if self.rows is None else self.rows.shape[0])

    def take(self, t: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        """Rows ``idx`` (of this set's samples) of one of its arrays."""
        return t.index_select(0, idx if self.rows is None else self.rows.index_select(0, idx))

    def span(self, t: torch.Tensor, a: int, b: int) -> torch.Tensor:
        """This set's samples ``a .. b - 1`` of one of its arrays."""
        return t[a:b] if self.rows is None else t.index_select(0, self.rows[a:b])

    def positions(self, get, *args):
        """``(x, y, footprint)`` of some of the samples, ``get`` being :meth:`take` or :meth:`span`."""
        x, y = get(self.x, *args), get(self.y, *args)
        if self.dx:
            x = x + self.dx
        if self.dy:
            y = y + self.dy
        if self.fp is None:
            fp = get(self.w, *args).to(torch.float32).clamp_min(0).sqrt().mul_(0.5)[:, None].expand(-1, 4)
        else:
            fp = get(self.fp, *args)
        return x, y, fp


class _Indexed:
    """:func:`splat`'s first pass over a :class:`PointSet`, a chunk at a time: each sample's nearer table
    k0, interpolation weight t, and its impulse: pixel and box phase (an off-lattice box: its first bilinear
    corner, the other three made per table), or phase -1 for a footprint split over cells (found again per
    table); then the samples ordered by table."""

    def __init__(self, ps: PointSet, bank, K: int, grid: int, chunk: int):
        n, dev = ps.n, ps.z.device
        self.points = ps
        key_dtype = torch.int16 if K < 2**15 else torch.int32
        self.t_all = torch.empty(n, dtype=torch.float32, device=dev)
        key = torch.empty(n, dtype=key_dtype, device=dev)
        self.i_all = torch.empty(n, dtype=torch.int32, device=dev)
        self.j_all = torch.empty(n, dtype=torch.int32, device=dev)
        self.ph_all = torch.empty(n, dtype=torch.int16, device=dev)
        self.fx_all = self.fy_all = self.bil_all = None  # off-lattice boxes: bilinear fractions, which
        reach = 0.0
        for a in range(0, n, chunk):
            b = min(a + chunk, n)
            k0, _, _, t = interpolation(bank, ps.span(ps.z, a, b))
            self.t_all[a:b], key[a:b] = t, k0
            x, y, fp = ps.positions(ps.span, a, b)
            kind, i, j, ph = footprint_kinds(x, y, fp, grid)
            bil = torch.nonzero(kind == BILINEAR).squeeze(1)
            if bil.numel():  # its first corner, and a mark: the other three are made per table
                if self.fx_all is None:
                    self.fx_all = torch.zeros(n, dtype=torch.float32, device=dev)
                    self.fy_all = torch.zeros(n, dtype=torch.float32, device=dev)
                    self.bil_all = torch.zeros(n, dtype=torch.bool, device=dev)
                bi, bj, bp, fy, fx = bilinear_corners(x[bil], y[bil], fp[bil, 0] * 2, grid)
                i[bil], j[bil], ph[bil] = bi, bj, bp
                self.fx_all[a + bil], self.fy_all[a + bil] = fx, fy
                self.bil_all[a + bil] = True
            general = ph == -1
            if bool(general.any()):
                reach = max(reach, float(fp[general].max()))
            self.i_all[a:b], self.j_all[a:b], self.ph_all[a:b] = i, j, ph
        self.reach = int(math.ceil(reach)) + 1 if reach > 0 else 1
        irregular = self.ph_all == -1
        if self.bil_all is not None:
            irregular |= self.bil_all
        self.irregular = irregular if bool(irregular.any()) else None
        # P&C 1981, §3.2: linear interpolation between the two nearest tables, moved out of the sum by
        # linearity: (1 - t) of a sample goes to table k0, t to table k0 + 1. With the samples sorted by k0
        # (one stable sort of small integer keys), table k's contributions are two runs: k0 == k and
        # k0 == k - 1.
        self.order = torch.sort(key, stable=True).indices.to(torch.int32)  # (int32: 4 bytes a sample)
        counts = torch.bincount(key, minlength=K).tolist()
        # Runs whose weights are all 0 for a table (t == 1 everywhere, or t == 0) give it nothing.
        self.lower = torch.bincount(key, weights=(self.t_all < 1).to(torch.float32), minlength=K).tolist()
        self.upper = torch.bincount(key, weights=(self.t_all > 0).to(torch.float32), minlength=K).tolist()
        self.starts = [0]
        for c in counts:
            self.starts.append(self.starts[-1] + c)

    def plain(self, idx: torch.Tensor) -> bool:
        """Whether each of the samples ``idx`` is one impulse at the phase pass 1 gave it (no off-lattice
        box, no footprint split over cells)."""
        if self.irregular is None:
            return True
        return not bool(self.irregular.index_select(0, idx).any())

    def runs(self, k: int) -> list:
        """Table ``k``'s runs of this set's samples, each ``(self, indices (m,), their pixel rows and
        columns (m,), up)``: the samples whose nearer table is k (weight 1 - t; ``up`` False) and those
        whose nearer table is k - 1 (weight t; ``up`` True), where any weight is non-zero."""
        st, spans = self.starts, []
        if self.lower[k] > 0:
            spans.append((st[k], st[k + 1], False))
        if k and self.upper[k - 1] > 0:
            spans.append((st[k - 1], st[k], True))
        out = []
        for a, b, up in spans:
            idx = self.order[a:b]
            out.append((self, idx, self.i_all.index_select(0, idx), self.j_all.index_select(0, idx), up))
        return out


def splat(
    x_px,
    y_px,
    rgb,
    depth_mm,
    weight,
    bank,
    height: int,
    width: int,
    *,
    alpha=None,
    footprint=None,
    last: str = "coverage",
    attenuation: bool = False,
    z_ref_mm: float = 1.0,
    method: str = "auto",
    tile_px: int = 1024,
    fft_dtype: torch.dtype = torch.float64,
    floor: float = PSF_FLOOR,
    chunk: int = CHUNK_SAMPLES,
    rows=None,
    shift: tuple[float, float] = (0.0, 0.0),
    more: list | tuple = (),
) -> torch.Tensor:
    """Eq. (20)'s accumulation, batched: one impulse image per depth table, convolved with the table.

    Parameters
    ----------
    x_px, y_px : (N,) raster position, px.
    rgb : (N, 3) scene-linear intensity, premultiplied by ``alpha``.
    depth_mm : (N,) depth, mm.
    weight : (N,) film area each sample stands for, px^2.
    bank : PsfBank
    height, width : output raster, px.
    alpha : (N,) opacity in [0, 1], optional (1).
    footprint : (N, 4) the film area's quadrant squares, px (:func:`footprint_cells`), optional: a box of
        area ``weight`` centred on each sample.
    last : {"coverage", "denominator"}
        What the fifth base channel accumulates (:data:`LAST_CHANNELS`).
    attenuation : bool
        Multiply each weight by the 1/z^2 of eq. (20).
    z_ref_mm : float
        Constant scale of the attenuation (see :func:`base_values`).
    method : {"auto", "direct", "fft"}
        How each table is convolved: ``conv2d``, FFT, or whichever the cost model finds cheaper per tile.
    tile_px : int
        Output tiles are at most ``tile_px**2`` px (any shape, :func:`_tile_grid`); bounds the memory of one
        convolution.
    fft_dtype : torch.dtype
        Real dtype of the FFTs (float64 keeps per-pixel relative errors below 1e-4 even where a pixel gets
        a small fraction of a bright neighbour's PSF).
    floor : float
        Table entries below this fraction of the peak are dropped (:func:`prepare_tables`).
    chunk : int
        Samples handled at a time in the per-sample passes (bounds their temporaries).
    rows : (n,) int tensor, optional
        Splat only these samples of the arrays (gathered a chunk at a time: a layer of a frame's points
        without a copy of it). Default: every sample.
    shift : (dx, dy), px
        Added to every position (another grid's origin).
    more : sequence of :class:`PointSet`
        Further points splatted with these (into the same impulse images: one convolution per table for
        all of them).

    Returns
    -------
    torch.Tensor, (5, C, height, width) float32, on the device of ``x_px``

    Memory: 15 bytes per sample (its table, interpolation weight, pixel and phase) and 4 for the sort
    order, the temporaries of ``chunk`` samples and their footprint pieces (about 4 per sample; a table's
    are all held only where its box phases are folded or footprints split), one impulse image of 5 x P
    float32 values per pixel of the largest table's region, and one tile's FFTs. The points of ``rows``
    are never copied whole.
    """
    check_choice("method", method, METHODS)
    check_choice("last", last, LAST_CHANNELS)
    grid, C = check_raster(bank, height, width)
    H, W = int(height), int(width)
    dev = torch.as_tensor(x_px).device
    first = PointSet(x_px, y_px, rgb, depth_mm, weight, alpha, footprint, rows=rows, shift=shift)
    acc = torch.zeros(N_BASE, C, H, W, dtype=torch.float32, device=dev)
    tables = phase_tables(bank, floor)
    K = len(tables)
    P_all = phase_count(grid)
    chunk = max(1, int(chunk))
    sets = [_Indexed(ps, bank, K, grid, chunk) for ps in (first, *more) if ps.n > 0]
    if not sets:
        return acc
    # How far a split footprint reaches beyond its sample's pixel, px.
    reach = max(q.reach for q in sets)
    work = None  # the impulse image, reused from table to table
    for k in range(K):
        # The table's runs, set by set: (set, its samples' indices, their pixels, whether by upper weight).
        runs = [run for q in sets for run in q.runs(k)]
        if not runs:
            continue
        S = int(tables[k].shape[-1])
        r = S // 2  # (the padded table's: an impulse's light reaches at most r px from its pixel)
        imin = min(int(ti.min()) for _, _, ti, _, _ in runs) - reach
        imax = max(int(ti.max()) for _, _, ti, _, _ in runs) + reach
        jmin = min(int(tj.min()) for _, _, _, tj, _ in runs) - reach
        jmax = max(int(tj.max()) for _, _, _, tj, _ in runs) + reach
        R0, R1 = max(imin, -r), min(imax, H - 1 + r)  # the region that can reach the frame
        C0, C1 = max(jmin, -r), min(jmax, W - 1 + r)
        if R0 > R1 or C0 > C1:
            continue
        h, wd = R1 - R0 + 1, C1 - C0 + 1
        clipped = not (R0 <= imin and imax <= R1 and C0 <= jmin and jmax <= C1)
        # The table's impulses, a chunk of samples at a time (:func:`_table_impulses`): one per boxed sample,
        # the cell pieces of the others, each with its share of the sample's base values.
        chunks = _table_impulses(runs, chunk, (R0, R1, C0, C1), clipped, grid, attenuation, z_ref_mm, last)
        # Only the phases that hold impulses are convolved. Where more phases than the G^2 cell phases hold
        # impulses (box phases on top of cell phases: the tracer's corners beside its refined pixels, a
        # moving sample's bilinear boxes), the box phases are folded into the cell phases they cover (the
        # same light: a box table is the sum of those cell tables), so no more than G^2 are. Where every
        # sample is one impulse at the phase it was given (no bilinear or split footprints), the phases are
        # known before the impulses are made, and each chunk is scattered as it is made instead of held
        # until the table's last (folding gathers each box phase's impulses: they are all made first).
        P = grid * grid
        plain = all(q.plain(idx) for q, idx, *_ in runs)
        pieces = None
        if plain:
            hold = sum(
                torch.bincount(q.ph_all.index_select(0, idx).long(), minlength=P_all) for q, idx, *_ in runs
            )
            fold = _worth_folding(hold, grid, h, wd, r)
        if not plain or fold:
            pieces = list(chunks)
            hold = sum(torch.bincount(p[0], minlength=P_all) for p in pieces)
            fold = _worth_folding(hold, grid, h, wd, r)
        del runs
        used = torch.arange(P, device=dev) if fold else torch.nonzero(hold).squeeze(1)
        U = int(used.numel())
        if U == 0:  # every impulse lies outside the region (beyond the table's reach): nothing to add
            continue
        compact = torch.full((P_all,), -1, dtype=torch.int64, device=dev)
        compact[used] = torch.arange(U, device=dev)
        need = N_BASE * U * h * wd + (N_BASE * h * wd if fold else 0)
        if work is None or work.numel() < need:
            work = None
            work = torch.empty(need, dtype=torch.float32, device=dev)
        imp = work[: N_BASE * U * h * wd].view(N_BASE, U * h * wd).zero_()
        if fold:
            _fold_boxes(imp.view(N_BASE, U, h, wd), work[N_BASE * U * h * wd : need], pieces, hold, grid)
        else:
            for ph, ii, jj, pv in pieces if pieces is not None else chunks:
                imp.index_add_(1, compact[ph].mul_(h).add_(ii).mul_(wd).add_(jj), pv)
        del pieces, chunks
        kern = _cropped(tables[k].to(device=dev).index_select(1, used.to(tables[k].device)))
        imp4 = imp.view(N_BASE, U, h, wd)
        occupied = imp4[N_BASE - 1].amax(0) > 0 if h * wd >= CLUSTER_MIN_PX else None
        for a0, a1, b0, b1 in _clusters(occupied, h, wd, kern.shape[-1], U, C):
            _convolve_table(
                acc,
                kern,
                imp4[:, :, a0:a1, b0:b1],
                R0 + a0,
                C0 + b0,
                method=method,
                tile_px=tile_px,
                fft_dtype=fft_dtype,
            )
    return acc


#: FFTs larger than this (px) transform their six channels one at a time (:func:`_fft_tile`).
FFT_SPLIT_PX = 1 << 20
#: Tables whose impulse region is smaller than this (px) are convolved whole (:func:`_clusters`).
CLUSTER_MIN_PX = 128 * 128
#: The side of the blocks :func:`_clusters` looks for empty rows and columns in, px.
CLUSTER_BLOCK_PX = 16


def _clusters(occupied, h: int, w: int, S: int, P: int, C: int) -> list[tuple[int, int, int, int]]:
    """Rectangles ``(row0, row1, col0, col1)`` (half-open, px of a table's ``h x w`` impulse region)
    that hold every impulse, to be convolved one by one: the region cut along empty bands of rows or
    columns wherever the pieces' convolutions cost less than the whole's (cost model: each rectangle
    grown by the table's reach ``S // 2`` on every side). A table's samples are usually one band of
    depth, plus a few strays elsewhere (a fill's in-between depths, a silhouette's edge pixels) that would
    otherwise stretch its region across the frame. ``occupied`` (h, w) bool: where impulses are (None:
    the whole region, one rectangle). Linear convolution is additive, so the result is the same."""
    if occupied is None:
        return [(0, h, 0, w)]
    b = CLUSTER_BLOCK_PX
    r = S // 2
    blocks = F.max_pool2d(occupied[None, None].to(torch.float32), b, ceil_mode=True)[0, 0] > 0
    occ = blocks.cpu().numpy()

    def cost(r0, r1, c0, c1):
        hh, ww = min(r1 * b, h) - r0 * b, min(c1 * b, w) - c0 * b
        return min(_fft_cost(hh + 2 * r, ww + 2 * r, P, C), _direct_cost(hh, ww, S, P, C)) + TILE_OVERHEAD_S

    def shrink(r0, r1, c0, c1):
        sub = occ[r0:r1, c0:c1]
        rows, cols = sub.any(1).nonzero()[0], sub.any(0).nonzero()[0]
        if not len(rows):
            return None
        return r0 + int(rows[0]), r0 + int(rows[-1]) + 1, c0 + int(cols[0]), c0 + int(cols[-1]) + 1

    def split(box, depth=0):
        r0, r1, c0, c1 = box
        whole = cost(*box)
        best = None
        if depth < 12:
            sub = occ[r0:r1, c0:c1]
            for axis, lo in ((0, r0), (1, c0)):
                used = sub.any(1 - axis)
                empty = ~used
                # Cut in the middle of every empty run inside the box.
                k = 0
                while k < len(empty):
                    if not empty[k]:
                        k += 1
                        continue
                    e = k
                    while e < len(empty) and empty[e]:
                        e += 1
                    cut = lo + (k + e) // 2
                    parts = (
                        [shrink(r0, cut, c0, c1), shrink(cut, r1, c0, c1)]
                        if axis == 0
                        else [shrink(r0, r1, c0, cut), shrink(r0, r1, cut, c1)]
                    )
                    parts = [q for q in parts if q is not None]
                    c = sum(cost(*q) for q in parts)
                    if len(parts) == 2 and c < 0.9 * whole and (best is None or c < best[0]):
                        best = (c, parts)
                    k = e
        if best is None:
            return [box]
        return [q for part in best[1] for q in split(part, depth + 1)]

    whole = shrink(0, occ.shape[0], 0, occ.shape[1])
    if whole is None:
        return []
    return [(r0 * b, min(r1 * b, h), c0 * b, min(c1 * b, w)) for r0, r1, c0, c1 in split(whole)]


def _table_impulses(runs, chunk: int, region, clip: bool, grid: int, attenuation: bool, z_ref_mm, last: str):
    """A table's impulses, a chunk of samples at a time: ``(phase, row, column, base values (5, m))``, rows
    and columns counted from the first of the table's region ``(R0, R1, C0, C1)`` (inclusive; with
    ``clip``, impulses outside it are left out). ``runs``: the sets' :meth:`_Indexed.runs`."""
    R0, R1, C0, C1 = region
    for q, idx, ti, tj, up in runs:
        ps = q.points
        for c0 in range(0, idx.shape[0], chunk):
            c1 = min(c0 + chunk, idx.shape[0])
            cidx = idx[c0:c1]
            t = q.t_all.index_select(0, cidx)
            wt = ps.take(ps.w, cidx).to(torch.float32) * (t if up else 1.0 - t)
            vals = base_values(
                ps.take(ps.rgb, cidx),
                ps.take(ps.z, cidx),
                wt,
                None if ps.a_op is None else ps.take(ps.a_op, cidx),
                attenuation=attenuation,
                z_ref_mm=z_ref_mm,
                dtype=torch.float32,
                last=last,
            )
            ph = q.ph_all.index_select(0, cidx).long()
            i = ti[c0:c1].long()
            j = tj[c0:c1].long()
            bil = None if q.bil_all is None else q.bil_all.index_select(0, cidx)
            if bil is not None and bool(bil.any()):
                vals, i, j, ph, cidx = _bilinear_split(vals, i, j, ph, bil, q.fy_all, q.fx_all, cidx, grid)
            if bool((ph < 0).any()):
                vals, i, j, ph = _split_impulses(vals, i, j, ph, ps, cidx, grid)
            if clip:
                inside = torch.nonzero((i >= R0) & (i <= R1) & (j >= C0) & (j <= C1)).squeeze(1)
                vals, i, j, ph = vals.index_select(1, inside), i[inside], j[inside], ph[inside]
            yield ph, i - R0, j - C0, vals


def _bilinear_split(vals, i, j, ph, bil, fy_all, fx_all, cidx, grid):
    """A chunk's impulses with each off-lattice box (``bil`` (n,) bool; ``i, j, ph`` its first corner)
    replaced by its four bilinear impulses (:func:`bilinear_impulses`; zero shares left out). Returns the
    impulses' ``(vals, i, j, ph, cidx)`` (``cidx`` the sample of each)."""
    keep = torch.nonzero(~bil).squeeze(1)
    sel = torch.nonzero(bil).squeeze(1)
    src = cidx.index_select(0, sel)
    bi, bj, bp, bw = bilinear_impulses(
        i[sel], j[sel], ph[sel], fy_all.index_select(0, src), fx_all.index_select(0, src), grid
    )
    nz = torch.nonzero(bw.view(-1) > 0).squeeze(1)
    cols = torch.remainder(nz, sel.shape[0])
    bv = vals.index_select(1, sel.index_select(0, cols)).mul_(bw.view(-1)[nz].to(vals.dtype))
    return (
        torch.cat([vals.index_select(1, keep), bv], 1),
        torch.cat([i[keep], bi.view(-1)[nz]]),
        torch.cat([j[keep], bj.view(-1)[nz]]),
        torch.cat([ph[keep], bp.view(-1)[nz]]),
        torch.cat([cidx.index_select(0, keep), src.index_select(0, cols)]),
    )


def _split_impulses(vals, i, j, ph, ps: PointSet, cidx, grid):
    """A chunk's impulses with every sample of phase -1 replaced by the cell pieces of its footprint.

    ``vals`` (5, n) base values, ``i, j, ph`` (n,) pixel and phase (or mark) of the chunk's samples,
    ``cidx`` (n,) their indices into the point set ``ps``. Returns the impulses' ``(vals, i, j, ph)``."""
    out_v, out_i, out_j, out_p = [], [], [], []
    keep = torch.nonzero(ph >= 0).squeeze(1)
    if keep.numel():
        out_v.append(vals.index_select(1, keep))
        out_i.append(i[keep])
        out_j.append(j[keep])
        out_p.append(ph[keep])
    rest = torch.nonzero(ph == -1).squeeze(1)
    if rest.numel():
        s2, i2, j2, p2, f2 = footprint_cells(*ps.positions(ps.take, cidx[rest]), grid)
        out_v.append(vals.index_select(1, rest[s2]).mul_(f2.to(vals.dtype)))
        out_i.append(i2)
        out_j.append(j2)
        out_p.append(p2)
    return torch.cat(out_v, 1), torch.cat(out_i), torch.cat(out_j), torch.cat(out_p)


def _worth_folding(hold, grid: int, h: int, wd: int, r: int) -> bool:
    """Whether to fold a table's box phases into its cell phases (:func:`_fold_boxes`): when more than the
    ``G^2`` cell phases hold impulses and the convolutions it saves cost more than the folding (cost model:
    a folded box phase is ~45 passes over the ``h x wd`` region, a phase's FFT ~6 transforms of the region
    grown by the table's radius ``r``, ~1e-9 s per element either way)."""
    P = grid * grid
    U = int((hold > 0).sum())
    if U <= P:
        return False
    boxes = int((hold[P:] > 0).sum())
    a = _next_fast(h + 2 * r) * _next_fast(wd + 2 * r)
    return boxes * 45.0 * h * wd < (U - P) * 6.0 * a * math.log2(max(a, 2))


def _fold_boxes(imp, scratch, pieces, hold, grid: int) -> None:
    """Add a table's impulses ``pieces`` into the cell-phase impulse image ``imp`` (5, G^2, h, w) (zeroed),
    each box phase's impulses folded into the cell phases its box covers (:func:`box_folds`): gathered
    into ``scratch`` (5 h w values) one box phase at a time, then added shifted with each cell's share."""
    P = grid * grid
    _, _, h, wd = imp.shape
    folds = box_folds(grid)
    flat = imp.view(imp.shape[0], -1)
    box_phases = torch.nonzero(hold[P:]).squeeze(1).add(P).tolist()
    for ph, ii, jj, pv in pieces:
        cell = ph < P
        if bool(cell.all()):
            flat.index_add_(1, ph.mul(h).add_(ii).mul_(wd).add_(jj), pv)
        elif bool(cell.any()):
            c = torch.nonzero(cell).squeeze(1)
            flat.index_add_(1, ph[c].mul_(h).add_(ii[c]).mul_(wd).add_(jj[c]), pv.index_select(1, c))
    tmp = scratch.view(imp.shape[0], h, wd)
    for bp in box_phases:
        tmp.zero_()
        tflat = tmp.view(imp.shape[0], -1)
        for ph, ii, jj, pv in pieces:
            sel = torch.nonzero(ph == bp).squeeze(1)
            if sel.numel():
                tflat.index_add_(1, ii[sel].mul(wd).add_(jj[sel]), pv.index_select(1, sel))
        for cp, sy, sx, share in folds[bp]:  # the box's light at (i, j) is its cells' at (i + sy, j + sx)
            add_shifted(imp[:, cp], tmp, [(sy, sx, share)])


def add_shifted(dst: torch.Tensor, src: torch.Tensor, shifts) -> None:
    """``dst[..., y + dy, x + dx] += share * src[..., y, x]`` for each ``(dy, dx, share)`` of ``shifts``,
    in place, as far as both images reach (the last two dimensions)."""
    H, W = src.shape[-2:]
    for dy, dx, share in shifts:
        d = dst[..., max(dy, 0) : H + min(dy, 0), max(dx, 0) : W + min(dx, 0)]
        d.add_(src[..., max(-dy, 0) : H + min(-dy, 0), max(-dx, 0) : W + min(-dx, 0)], alpha=share)


def _convolve_table(acc, kern, imp, R0: int, C0: int, *, method, tile_px, fft_dtype):
    """Convolve one table's impulse image with the table and add it into ``acc`` (in place), tile by tile.

    Parameters
    ----------
    acc : (5, C, H, W) float32
    kern : (C, P, S, S) the table.
    imp : (5, P, h, w) float32, the impulses of pixel rows ``R0 .. R0 + h - 1`` and columns
        ``C0 .. C0 + w - 1`` (which may lie up to ``S // 2`` outside the frame).
    """
    C, P, S, _ = kern.shape
    H, W = acc.shape[-2:]
    _, _, h, wd = imp.shape
    r = S // 2
    R1, C1 = R0 + h - 1, C0 + wd - 1
    oy0, oy1 = max(R0 - r, 0), min(R1 + r + 1, H)
    ox0, ox1 = max(C0 - r, 0), min(C1 + r + 1, W)
    if oy0 >= oy1 or ox0 >= ox1:  # nothing of it reaches the frame
        return
    if S == 1:  # an in-focus table: each sample adds to its own pixel only
        part = imp[:, :, oy0 - R0 : oy1 - R0, ox0 - C0 : ox1 - C0]
        acc[:, :, oy0:oy1, ox0:ox1] += torch.einsum("bphw,cp->bchw", part, kern[:, :, 0, 0].float())
        return
    kflip = None
    spectra: dict = {}  # the table's FFTs per FFT size
    ny, nx = _tile_grid(oy1 - oy0, ox1 - ox0, r, tile_px, P, C)
    step_y, step_x = -(-(oy1 - oy0) // ny), -(-(ox1 - ox0) // nx)
    for ty0 in range(oy0, oy1, step_y):
        ty1 = min(ty0 + step_y, oy1)
        for tx0 in range(ox0, ox1, step_x):
            tx1 = min(tx0 + step_x, ox1)
            # The impulses that reach the tile: rows e0..e1, columns f0..f1 of the region.
            e0, e1 = max(ty0 - r, R0), min(ty1 - 1 + r, R1)
            f0, f1 = max(tx0 - r, C0), min(tx1 - 1 + r, C1)
            th, tw = ty1 - ty0, tx1 - tx0
            # Linear convolution: output index o is image row e0 - r + o; the FFT size is large enough that
            # nothing wraps onto the wanted rows o = ty0 - e0 + r ...
            oh, ow = ty0 - e0 + r, tx0 - f0 + r
            Lh = max(e1 - e0 + 1 + 2 * r - oh, oh + th)
            Lw = max(f1 - f0 + 1 + 2 * r - ow, ow + tw)
            use = method
            if use == "auto":
                use = "fft" if _fft_cost(Lh, Lw, P, C) < _direct_cost(th, tw, S, P, C) else "direct"
            part = imp[:, :, e0 - R0 : e1 - R0 + 1, f0 - C0 : f1 - C0 + 1]
            if use == "fft":
                out = _fft_tile(part, kern, (oh, ow), (th, tw), (Lh, Lw), fft_dtype, spectra)
            else:
                if kflip is None:
                    kflip = kern.flip(-1, -2).float()
                # conv2d correlates (kernel flipped); its input is the tile grown by r, zeros outside.
                pad = (f0 - (tx0 - r), (tx1 + r - 1) - f1, e0 - (ty0 - r), (ty1 + r - 1) - e1)
                out = _direct(F.pad(part, pad), kflip)  # (5, C, th, tw)
            acc[:, :, ty0:ty1, tx0:tx1] += out
            del out


def _fft_tile(imp, kern, offset, size, length, fft_dtype, spectra=None):
    """Linear convolution of an impulse tile with a table by FFT, exact zeros where nothing reaches.

    Parameters
    ----------
    imp : (5, P, hi, wi) impulses (any float dtype; channel 4 is the coverage weight, > 0 at every
        sample).
    kern : (C, P, S, S) the table.
    offset, size : the output rows/columns wanted, as (row, column) offsets into the linear convolution
        (index ``o`` is input index ``o - r``) and their count.
    length : (Lh, Lw) >= the input extent; the FFT size is the next fast size, so that no wrapped term
        lands on the wanted outputs.
    spectra : dict, optional
        Per FFT size, the table's spectra, reused by the table's other tiles of that size.

    Which pixels the samples reach, in each PSF channel, is a convolution of the 0/1 occupancy (coverage
    > 0) with the channel's 0/1 support: integers, >= 1 where reached, so a threshold of 1/2 is exact
    despite rounding (per channel: a chromatic table's red support is wider than its blue one, and eq. (20)
    divides channel by channel). The occupancy is a sixth input channel, transformed with the five base
    channels; its product with the support spectra is a sixth output channel, inverted with them.

    Returns
    -------
    (5, C, th, tw) float64
    """
    _, P, hi, wi = imp.shape
    C = kern.shape[0]
    nh, nw = _next_fast(length[0]), _next_fast(length[1])
    (oh, ow), (th, tw) = offset, size
    spectra = {} if spectra is None else spectra
    if (nh, nw) not in spectra:
        both = torch.cat([kern, (kern > 0).to(kern.dtype)]).to(fft_dtype)  # (2C, P, S, S): table, support
        spectra[(nh, nw)] = torch.fft.rfft2(both, s=(nh, nw))
    spec_ks = spectra[(nh, nw)]
    # The six channels together, or, for a large FFT, one at a time (the same transforms; a 4K frame's
    # largest tiles hold ~0.1 GB per six-channel spectrum, and a tile needs several at once).
    groups = [[c] for c in range(N_BASE + 1)] if nh * nw > FFT_SPLIT_PX else [list(range(N_BASE + 1))]
    out = torch.empty(N_BASE, C, th, tw, dtype=fft_dtype, device=imp.device)
    unreached = None
    for group in groups:
        nb = sum(1 for c in group if c < N_BASE)  # the group's base channels (a range), then the reach's
        c0, reach = group[0], group[-1] == N_BASE
        buf = torch.empty(len(group), hi, wi, dtype=fft_dtype, device=imp.device)
        total = None  # (channels, C, nh, nw//2+1): the base channels' spectra, then the reach's
        for p in range(P):
            if nb:
                buf[:nb].copy_(imp[c0 : c0 + nb, p])
            if reach:
                buf[nb].copy_(imp[N_BASE - 1, p] > 0)
            spec = torch.fft.rfft2(buf, s=(nh, nw))  # (channels, nh, nw//2+1): zero-padded to nh x nw
            if total is None:
                total = torch.empty((len(group), C) + spec.shape[-2:], dtype=spec.dtype, device=spec.device)
                if nb:
                    torch.mul(spec[:nb, None], spec_ks[None, :C, p], out=total[:nb])
                if reach:
                    torch.mul(spec[nb, None], spec_ks[C:, p], out=total[nb])
            else:
                if nb:
                    total[:nb].addcmul_(spec[:nb, None], spec_ks[None, :C, p])
                if reach:
                    total[nb].addcmul_(spec[nb, None], spec_ks[C:, p])
            del spec
        del buf
        # The inverse likewise: along columns, then along rows for the wanted rows only.
        rows = torch.fft.ifft(total, dim=-2)[..., oh : oh + th, :]
        del total
        full = torch.fft.irfft(rows, n=nw, dim=-1)[..., ow : ow + tw]  # (channels, C, th, tw)
        del rows
        if nb:
            out[c0 : c0 + nb] = full[:nb]
        if reach:
            unreached = full[nb] < 0.5  # (C, th, tw)
        del full
    return out.masked_fill_(unreached[None], 0.0)
