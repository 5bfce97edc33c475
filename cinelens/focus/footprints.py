"""How a sample's film footprint becomes impulses of the PSF tables' phases on the sub-pixel cell lattice.

The sub-pixel lattice divides each pixel into ``G x G`` cells of side ``1/G`` px (``G = len(bank.offsets)``);
table phase ``iy G + ix`` is the PSF of a point at the centre of cell ``(iy, ix)``: ``offsets[g] = (g +
1/2) / G``. :func:`footprint_cells` splits each footprint (:class:`cinelens.samples.SampleBuffer`: one to
four squares about the sample's position) exactly over the cells it overlaps; a centred box on a corner of
the lattice is one impulse of a *box phase* (:data:`BOX_CELLS`), and such a box anywhere else four bilinear
impulses (:func:`bilinear_corners`). :func:`footprint_pieces` says which, sample by sample. Geometry only:
positions in, (pixel, phase, share) out; no tables, no images (but :func:`add_shifted`, the shifted add
that the box folds are applied with).
"""

from __future__ import annotations

import functools
import math

import torch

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


#: Footprint pieces a per-sample pass's chunk of ``step`` samples makes at most, per sample of ``step``
#: (:func:`sample_ranges`): a chunk whose footprints are all at most a cell is never cut (at most 9 pieces
#: each, as before); one of wider footprints (a sub-pixel raster's magnified ones: ~100 cells each) is cut
#: so that it makes no more pieces than it has samples. The pieces' temporaries cost ~200 B each: a
#: million of them ~0.2 GB.
PIECES_PER_SAMPLE = 1


def piece_bound(footprint, grid: int) -> torch.Tensor:
    """At most how many pieces :func:`footprint_pieces` splits each footprint into, (N,) int64.

    A centred box of side ``2 q`` px spans at most ``ceil(2 q G) + 1`` cells per axis; four quadrant
    squares of sides ``q_k`` at most ``(ceil(q_k G) + 1)^2`` each; footprints of at most one cell a
    quadrant lie in the 3 x 3 cells about the sample (:func:`_small_footprint_cells`). ``footprint``:
    (N, 4) px (as :func:`footprint_cells`)."""
    G = int(grid)
    q = torch.as_tensor(footprint).double().abs()
    box = (q == q[:, :1]).all(dim=1)
    whole = (torch.ceil(2.0 * q[:, 0] * G) + 1.0).square_()
    quads = ((torch.ceil(q * G) + 1.0).square_() * (q > 0)).sum(dim=1)
    bound = torch.where(box, whole, quads).clamp_(min=1.0)
    small = (q <= 1.0 / G).all(dim=1)
    bound = torch.where(small, bound.clamp(max=9.0), bound)
    return bound.clamp_(max=float(2**62)).long()


def piece_chunks(bound: torch.Tensor, max_samples: int, max_pieces: int) -> list[tuple[int, int]]:
    """Consecutive ranges ``(a, b)`` covering the samples of ``bound`` (N,) (each one's :func:`piece_bound`),
    each of at most ``max_samples`` samples and, where a sample alone is not over it, ``max_pieces``
    pieces by the bound."""
    n = int(bound.shape[0])
    if n == 0:
        return []
    cum = torch.cumsum(bound.cpu(), 0)
    if int(cum[-1]) <= max_pieces and n <= max_samples:
        return [(0, n)]
    out, a = [], 0
    while a < n:
        before = int(cum[a - 1]) if a else 0
        b = int(torch.searchsorted(cum, before + int(max_pieces), right=True))
        b = min(max(b, a + 1), a + int(max_samples), n)
        out.append((a, b))
        a = b
    return out


def sample_ranges(n: int, step: int, grid: int, footprint_of) -> list[tuple[int, int]]:
    """Ranges ``(a, b)`` of ``n`` samples for a per-sample pass: ``step`` samples at a time, a range cut
    further where its footprints would split into more than :data:`PIECES_PER_SAMPLE` ``* step`` pieces
    (:func:`piece_chunks`). ``footprint_of(a, b)``: the footprints (b - a, 4) px of samples a..b-1, or
    None (boxes of at most a cell)."""
    out = []
    for a in range(0, n, step):
        b = min(a + step, n)
        fp = footprint_of(a, b)
        if fp is None or not fp.numel() or float(fp.abs().max()) <= 1.0 / grid:
            out.append((a, b))
            continue
        bound = piece_bound(fp, grid)
        out.extend((a + c, a + d) for c, d in piece_chunks(bound, step, PIECES_PER_SAMPLE * step))
    return out


#: Box footprints with tables of their own ("box phases"), as sides in lattice cells, each centred on a
#: corner of the cell lattice: a flat image's pixels (2 cells about the pixel's centre, G = 2), the tracer's
#: corner samples (2 cells about a pixel corner), the paper's half-pixel sample grid (1 cell about a cell
#: corner). Such a sample is one impulse of its box table instead of up to 4 pieces of cell tables; the
#: box tables are the exact combinations of the cell tables its pieces would use (the same result).
BOX_CELLS = (1, 2)


def phase_count(grid: int) -> int:
    """Table phases for ``grid``: ``G^2`` cell phases, then ``G^2`` box phases per :data:`BOX_CELLS` size."""
    return grid * grid * (1 + len(BOX_CELLS))


def phase_point(phase: int, grid: int) -> tuple[float, float]:
    """Where a table phase's point lies in its pixel, ``(y, x)`` px from the pixel's top-left corner: a
    cell phase at its cell's centre, a box phase on its lattice corner (:func:`~.tables.phase_tables`)."""
    G = int(grid)
    P = G * G
    if phase < P:
        iy, ix = divmod(phase, G)
        return (iy + 0.5) / G, (ix + 0.5) / G
    cy, cx = divmod((phase - P) % P, G)
    return cy / G, cx / G


def box_weights(m: int) -> list[tuple[int, float]]:
    """``(t, weight)``: the share of a box of ``m`` cells centred on lattice corner ``c`` in cell
    ``c + t``."""
    h = m / 2.0
    out = []
    for t in range(-math.ceil(h), math.ceil(h)):
        ov = min(h, t + 1.0) - max(-h, float(t))
        if ov > 0:
            out.append((t, ov / m))
    return out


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


def box_cell_impulses(i, j, phase, fy, fx, grid: int):
    """:func:`bilinear_impulses`'s boxes as the impulses of the cells they overlap: ``(i, j, phase,
    weight)``, each (9, n), of cell phases (some weights may be 0; a box's nine sum to 1).

    A box of 2 cells centred ``f`` past lattice corner ``c`` (per axis) overlaps cells ``c - 1, c, c + 1``
    by ``1 - f, 1, f`` (cell units, of its 2): the same light as its bilinear mix of the box phases at
    corners ``c`` and ``c + 1`` folded into their cells (:func:`box_folds`). A box of at most one cell
    (its first corner a cell phase) is its four bilinear impulses, padded with five of weight 0."""
    G = int(grid)
    P = G * G
    narrow = phase < P
    r = torch.remainder(phase, P)
    sy, sx = torch.div(r, G, rounding_mode="floor"), torch.remainder(r, G)
    t = torch.arange(-1, 2, device=phase.device)

    def axis(pix, sub, f):
        lat = (pix * G + sub)[None, :] + t[:, None]  # (3, n) cells c - 1, c, c + 1
        p = torch.div(lat, G, rounding_mode="floor")
        w = torch.stack([(1.0 - f) * 0.5, torch.full_like(f, 0.5), f * 0.5])
        return p, lat - p * G, w

    pi, ci, wy = axis(i, sy, fy)
    pj, cj, wx = axis(j, sx, fx)
    n = phase.shape[0]
    ii = pi[:, None, :].expand(3, 3, n).reshape(9, n)
    jj = pj[None, :, :].expand(3, 3, n).reshape(9, n)
    ph = (ci[:, None, :] * G + cj[None, :, :]).reshape(9, n)
    w = (wy[:, None, :] * wx[None, :, :]).reshape(9, n)
    if bool(narrow.any()):
        bi, bj, bp, bw = bilinear_impulses(i, j, phase, fy, fx, G)
        pad = torch.zeros(5, n, dtype=torch.int64, device=phase.device)
        nw = narrow[None, :]
        ii = torch.where(nw, torch.cat([bi, pad]), ii)
        jj = torch.where(nw, torch.cat([bj, pad]), jj)
        ph = torch.where(nw, torch.cat([bp, pad]), ph)
        w = torch.where(nw, torch.cat([bw, pad.to(bw.dtype)]), w)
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
        nz = torch.nonzero(bw.view(-1) > 0).squeeze(1)  # (once, not once per array)
        src.append(bil[None, :].expand_as(bw).reshape(-1).index_select(0, nz))
        ii.append(bi.view(-1).index_select(0, nz))
        jj.append(bj.view(-1).index_select(0, nz))
        ph.append(bp.view(-1).index_select(0, nz))
        fr.append(bw.view(-1).index_select(0, nz))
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
        wts = box_weights(m)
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


def add_shifted(dst: torch.Tensor, src: torch.Tensor, shifts) -> None:
    """``dst[..., y + dy, x + dx] += share * src[..., y, x]`` for each ``(dy, dx, share)`` of ``shifts``,
    in place, as far as both images reach (the last two dimensions)."""
    H, W = src.shape[-2:]
    for dy, dx, share in shifts:
        d = dst[..., max(dy, 0) : H + min(dy, 0), max(dx, 0) : W + min(dx, 0)]
        d.add_(src[..., max(-dy, 0) : H + min(-dy, 0), max(-dx, 0) : W + min(-dx, 0)], alpha=share)
