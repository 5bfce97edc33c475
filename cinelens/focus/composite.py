"""Resolving an accumulation into an image: eq. (20)'s ratio, or layers composited front to back.

Images leave here premultiplied: ``(3, H, W)`` colour premultiplied by the ``(H, W)`` alpha.

``mode="paper"`` is eq. (20) over all samples: colour and alpha are the ratios of their sums to eq. (20)'s
denominator over every sample, transparent ones (rays that hit nothing) included; so alpha is exactly 1
wherever only opaque samples reach, and a blurred object over empty film has a fractional fringe.

``mode="layered"`` groups the samples into depth layers, resolves each with eq. (20) and composites them
front to back with their coverage ("over"). Layers (:func:`layer_ranges`) are runs of depth tables that
hold samples, joined wherever one surface continues across the run boundary: neighbouring pixels whose
front samples are the same surface put every table between their depths in one layer, so a surface is
never cut where its depths happen to skip a table. Behind a nearer layer a farther
one was never sampled (first hits only): :func:`continuation` continues each layer under the pin-hole
coverage of the nearer layers, within reach of both layers' blur, with extra samples whose colour and depth
are pushed and pulled in from the layer's own (:func:`push_pull`); they are blurred with the layer. So a
blurred foreground's fringe shows (a guess of) what is behind it, and a blurred background keeps its full
coverage up to a sharp foreground's silhouette. A layer's alpha is eq. (20) for the opacities, with
transparent samples standing for the film around the layer that nothing of it covers
(:func:`complement`): exactly 1 inside the layer whatever the sum of its unequal CoCs, falling across its
silhouette over the width of its blur. All of this works on the frame grown by the largest blur radius,
so the overscan margin counts, each layer on its own window of it (:func:`_window`: where its samples,
continuation and complement lie, and the part of the frame their light reaches).
:func:`average_squares` is the paper's sub-pixel evaluation: eq. (20) on ``s x s`` squares per pixel,
averaged.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, fields, replace

import torch
import torch.nn.functional as F

from cinelens.focus import splat as _splat
from cinelens.focus.options import FocusOptions

#: Neighbouring pixels of the same surface whose depths differ by at most this fraction are one layer
#: (a surface seen at a grazing angle skips depth tables from one pixel to the next).
SAME_SURFACE_DEPTH = 0.05
#: Layer alphas below this are FFT rounding noise where only transparent samples reach (exact 0 there).
ALPHA_NOISE = 1e-7
#: Continuation samples below this film area (px^2) are left out.
MIN_CONTINUATION = 1e-4


@dataclass
class Points:
    """The points the accumulation splats (samples, or the points of their motion paths), N first.

    x, y : (N,) raster position, px; rgb : (N, 3) premultiplied; depth : (N,) mm; weight : (N,) px^2;
    alpha : (N,); footprint : (N, 4) px; surface_id : (N,) int; hidden : (N,) bool, a sample behind the
    first hit of its ray or pixel (``SampleBuffer.layer > 0``).
    """

    x: torch.Tensor
    y: torch.Tensor
    rgb: torch.Tensor
    depth: torch.Tensor
    weight: torch.Tensor
    alpha: torch.Tensor
    footprint: torch.Tensor
    surface_id: torch.Tensor
    hidden: torch.Tensor

    def select(self, mask: torch.Tensor) -> Points:
        return Points(*(getattr(self, f.name)[mask] for f in fields(self)))

    def slice(self, start: int, stop: int) -> Points:
        return Points(*(getattr(self, f.name)[start:stop] for f in fields(self)))

    def cat(self, other: Points) -> Points:
        return Points(
            *(
                torch.cat([getattr(self, f.name), getattr(other, f.name).to(getattr(self, f.name).dtype)])
                for f in fields(self)
            )
        )

    def __len__(self) -> int:
        return int(self.depth.shape[0])


def accumulate(
    pts: Points,
    bank,
    height,
    width,
    opts: FocusOptions,
    z_ref: float,
    last: str,
    take=None,
    shift=(0, 0),
    more=(),
) -> torch.Tensor:
    """Eq. (20)'s accumulation (5, C, H, W) of the points (:func:`cinelens.focus.splat.splat`, which works
    through the points a chunk at a time and the tables one at a time, so memory stays bounded): only the
    points ``take`` (indices) if given, moved by ``shift`` (dx, dy) px, and with them the points of each
    ``(Points, shift)`` of ``more``."""
    return _splat.splat(
        pts.x,
        pts.y,
        pts.rgb,
        pts.depth,
        pts.weight,
        bank,
        height,
        width,
        alpha=pts.alpha,
        footprint=pts.footprint,
        last=last,
        attenuation=opts.depth_attenuation,
        z_ref_mm=z_ref,
        method=opts.method,
        tile_px=int(opts.tile_px),
        floor=float(opts.psf_floor),
        rows=take,
        shift=shift,
        more=[
            _splat.PointSet(p.x, p.y, p.rgb, p.depth, p.weight, p.alpha, p.footprint, shift=d)
            for p, d in more
        ],
    )


def _channels(acc: torch.Tensor, c: int):
    """Channel ``c`` of base channel ``c``'s PSF channel: (3, H, W) numerators and the (3, H, W) planes of
    base channels 3 and 4 seen through the same PSF channels (a mono bank has one PSF channel)."""
    C = acc.shape[1]
    if C == 1:
        return acc[0:3, 0], acc[3, 0].expand(3, *acc.shape[-2:]), acc[4, 0].expand(3, *acc.shape[-2:])
    k = torch.arange(3, device=acc.device)
    return acc[k, k], acc[3, 0:3], acc[4, 0:3]


def ratio(num, den):
    """``num / den`` where ``den > 0``, exactly 0 elsewhere (eq. (20) where no sample reaches); ``den``
    broadcasts against ``num``."""
    empty = den <= 0
    out = num / den.masked_fill(empty, 1.0)
    return out.masked_fill_(empty, 0.0)


def resolve(pts: Points, bank, height, width, opts: FocusOptions, z_ref: float, layers: list | None = None):
    """Accumulate and resolve into (premultiplied rgb (3, H, W), alpha (H, W), reached (H, W) bool).

    ``layers``: a list that ``mode="layered"`` appends each layer's own image to, front to back (see
    :func:`_layered`); None (the default) keeps none."""
    if opts.mode == "paper":
        acc = accumulate(pts, bank, height, width, opts, z_ref, "denominator")
        num, opaque, den = _channels(acc, 0)
        if opts.normalise:  # P&C 1981, eq. (20), colour and alpha alike
            rgb = ratio(num, den)
            # (a chromatic bank's channels reach different pixels: alpha is their mean where they reach)
            reached = (den > 0).sum(dim=0).clamp_(min=1)
            alpha = (ratio(opaque, den).sum(dim=0) / reached).clamp_(0.0, 1.0)
        else:  # the plain energy splat
            rgb = num
            alpha = opaque.mean(dim=0).clamp(0.0, 1.0)
        return rgb, alpha, den[0] > 0
    return _layered(pts, [bank], height, width, opts, z_ref, layers)[0]


def resolve_sectors(pts: Points, banks: list, height, width, opts: FocusOptions, z_ref: float):
    """:func:`resolve` in mode ``layered`` through each of ``banks`` (the sector banks of
    :func:`cinelens.focus.aperture_sectors.sector_banks`: the same depths, tables split by where their
    light crosses the lens), averaged: ``(rgb (3, H, W), alpha (H, W), reached (H, W) bool)``. The layers,
    their windows, fills, continuations and complements depend on the depths only and are made once; each
    sector accumulates and composites its own."""
    images = _layered(pts, banks, height, width, opts, z_ref)
    rgb = torch.stack([c for c, _, _ in images]).mean(dim=0)
    alpha = torch.stack([a for _, a, _ in images]).mean(dim=0)
    reached = torch.stack([v for _, _, v in images]).any(dim=0)
    return rgb, alpha, reached


def _layered(
    pts: Points, banks: list, height: int, width: int, opts: FocusOptions, z_ref: float, layers=None
):
    """The layered composite through each of ``banks`` (one, or a lens's sector banks: the same depths and
    radii), a list of ``(rgb, alpha, reached)``, one per bank. The layers and the points each is splatted
    with (its own, its continuation's and complement's) depend on the depths only and are made once.

    With a list ``layers`` (one bank), each layer's own image is appended to it, front to back:
    ``(rgba (4, H, W) float32, premultiplied by its alpha a, depth (H, W) mm)``, the depth the layer's
    pin-hole mean ``sum w a z / sum w a`` pushed and pulled out to every pixel (:func:`push_pull`), so that
    ``sum_k trans_k rgba_k`` with ``trans_k = prod_{j<k} (1 - a_j)`` is the composite."""
    dev = pts.depth.device
    bank = banks[0]
    if not bool((pts.alpha > 0).all()):
        pts = pts.select(pts.alpha > 0)  # transparent samples cover nothing and add no light
    outs = [torch.zeros(3, height, width, dtype=torch.float32, device=dev) for _ in banks]
    alphas = [torch.zeros(height, width, dtype=torch.float32, device=dev) for _ in banks]
    if len(pts) == 0:
        return [(out, alpha, alpha > 0) for out, alpha in zip(outs, alphas, strict=True)]
    k0 = torch.cat(  # each point's nearer table (a chunk at a time: the lookup's temporaries are float64)
        [
            bank.lookup(pts.depth[a : a + _splat.CHUNK_SAMPLES])[0].to(torch.int32)
            for a in range(0, len(pts), _splat.CHUNK_SAMPLES)
        ]
    )
    radii = bank.coc_radius_px.double().cpu()
    # The working grid: the frame and, around it, as far as any light that reaches the frame comes from.
    M = int(math.ceil(float(radii.max()))) + 2
    transes = [torch.ones(height, width, dtype=torch.float32, device=dev) for _ in banks]
    # The composite's alpha, summed as sum(trans x a) rather than taken as 1 - trans: equal in exact
    # arithmetic, but 1 - trans cancels in float32 where the coverage is tiny (a = 8e-8 gives 6e-8).
    Hg, Wg = height + 2 * M, width + 2 * M
    front = None  # nearer layers' pin-hole coverage on the working grid (Hg, Wg)
    r_front = 0.0  # their largest CoC radius, px
    ranges = layer_ranges(pts, k0, radii, height, width, M)
    if bool(pts.hidden.any()):
        keep = _behind_nearer_layers(pts, k0, ranges, height, width, M)
        if not bool(keep.all()):
            pts, k0 = pts.select(keep), k0[keep]
    # Layers are ranges of k0: each layer's points are a run of the points ordered by k0 (the order, not a
    # sorted copy of every point: a layer's points are gathered when it is made, and let go after it).
    order = torch.sort(k0, stable=True).indices.to(torch.int32) if len(ranges) > 1 else None
    k0 = k0 if order is None else k0[order]
    seen = _seen_behind(pts, k0, order, ranges, height, width, M) if opts.hole_fill else None
    tables = [_splat.phase_tables(b, float(opts.psf_floor)) for b in banks]  # (made as layers use them)
    for n_layer, (lo, hi) in enumerate(ranges):  # front to back
        # The layer's points: rows ``take`` of ``pts`` (every point with one layer), gathered as used.
        take = None if order is None else _layer_rows(k0, order, lo, hi)
        if (len(pts) if take is None else take.numel()) == 0:
            continue
        r_layer = float(radii[lo : min(hi + 2, len(radii))].max())
        reach = int(math.ceil(r_front + r_layer)) + 1
        spread = 2 * int(math.ceil(r_layer)) + 1  # (the empty film reaches as far as the layer's own light
        # does, and then its blur again)
        # The layer's window: its samples' pixels grown by as far as its continuation and complement reach
        # (rows ky0..ky1 - 1, columns kx0..kx1 - 1 of the working grid), and the part of the frame the
        # window's light reaches (rows oy0..oy1 - 1, columns ox0..ox1 - 1). Outside it the layer adds nothing.
        (ky0, ky1), (kx0, kx1) = _window(pts, reach + spread + 2, M, Hg, Wg, take)
        r_light = max(int(t.shape[-1]) // 2 for tb in tables for t in tb[lo : min(hi + 2, len(tb))])
        oy0, oy1 = max(ky0 - M - r_light - 1, 0), min(ky1 - M + r_light + 1, height)
        ox0, ox1 = max(kx0 - M - r_light - 1, 0), min(kx1 - M + r_light + 1, width)
        if ky0 >= ky1 or kx0 >= kx1 or oy0 >= oy1 or ox0 >= ox1:
            continue
        kh, kw = ky1 - ky0, kx1 - kx0
        fy, fx = ky0 - M, kx0 - M  # the window's origin, frame px
        # per pixel, and the area per cell, on the window
        own, cells = pinhole(pts, kh, kw, cells=True, take=take, shift=(-fx, -fy))
        covered = own[3].clone()
        fill = _window_fill(own, reach, Hg, Wg, ky0, kx0)
        parts = []  # the continuation's and complement's points, on the window
        if opts.hole_fill and front is not None:
            behind = None if seen is None or seen[n_layer] is None else seen[n_layer][ky0:ky1, kx0:kx1]
            extra = continuation(pts, own, cells, front[ky0:ky1, kx0:kx1], reach, 0, fill, behind)
            if extra is not None:
                parts.append(extra[0])
                covered += extra[1]
                _add_cells(cells, extra[2])
                del extra
        rest = complement(pts, own, covered, cells, spread, 0, fill)
        if rest is not None:
            parts.append(rest)
        del rest, covered, cells, fill  # (the window's maps are done with: free before the splat)
        z = None
        if layers is not None:  # the layer's pin-hole depth pushed out to every pixel of the whole grid,
            grid = torch.zeros(5, Hg, Wg, dtype=own.dtype, device=dev)  # as before the windows
            grid[:, ky0:ky1, kx0:kx1] = own
            z = push_pull(grid[4:5], grid[3])[0, M : M + height, M : M + width]
            del grid
        if front is None:
            front = torch.zeros(Hg, Wg, dtype=own.dtype, device=dev)
        front[ky0:ky1, kx0:kx1] += own[3]
        r_front = max(r_front, r_layer)
        del own
        # The layer's own points and its continuation's and complement's, on the part of the frame they
        # reach (rows oy0.., columns ox0..), splatted together (no copy of the layer's own).
        splats = (take, (-ox0, -oy0), [(q, (fx - ox0, fy - oy0)) for q in parts])
        oh, ow = oy1 - oy0, ox1 - ox0
        for b, out, alpha, trans in zip(banks, outs, alphas, transes, strict=True):
            colour, a = _layer_image(pts, splats, b, oh, ow, opts, z_ref)
            t_win = trans[oy0:oy1, ox0:ox1]
            t_a = t_win * a
            out[:, oy0:oy1, ox0:ox1].addcmul_(t_a, colour)  # front-to-back "over"
            alpha[oy0:oy1, ox0:ox1] += t_a
            t_win.mul_(1.0 - a)
            del t_a
        del parts, splats
        if layers is not None:  # the layer's own image (a deep output), only when asked
            rgba = torch.zeros(4, height, width, dtype=torch.float32, device=dev)
            rgba[:3, oy0:oy1, ox0:ox1] = a * colour
            rgba[3, oy0:oy1, ox0:ox1] = a
            layers.append((rgba, z))
    return [(out, alpha.clamp_(0.0, 1.0), alpha > 0) for out, alpha in zip(outs, alphas, strict=True)]


def _layer_image(pts: Points, splats, bank, height: int, width: int, opts: FocusOptions, z_ref: float):
    """One layer's points (its own, continued and complementing) resolved: its straight colour (3, H, W)
    and its alpha (H, W). ``splats``: ``(take, shift, more)`` of :func:`accumulate` (the layer's own
    points among ``pts``, and the others)."""
    take, shift, more = splats
    acc = accumulate(pts, bank, height, width, opts, z_ref, "denominator", take, shift, more)
    if acc.shape[1] == 1:  # a mono bank: one opacity and denominator plane for the three colours
        num, opaque, den = acc[0:3, 0], acc[3, 0:1], acc[4, 0:1]
    else:
        num, opaque, den = _channels(acc, 0)
    colour = ratio(num, opaque)  # eq. (20) within the layer: its straight colour
    # The layer's alpha is eq. (20) for the opacities: its own (and continued) samples against the
    # empty film around them (the complement), so the layer's interior is covered exactly 1
    # whatever the sum of its unequal CoCs, and its silhouette is as wide as its blur.
    # Where only the complement reaches, the FFT leaves rounding noise (~1e-12) in the opacities (and
    # the colour, their quotient, is noise): 0 there, channel by channel.
    a_c = ratio(opaque, den)
    noise = a_c < ALPHA_NOISE
    a_c = a_c.masked_fill_(noise, 0.0)
    colour = colour.masked_fill_(noise, 0.0)
    reached = (den > 0).sum(dim=0).clamp_(min=1)
    return colour, (a_c.sum(dim=0) / reached).clamp_(0.0, 1.0)


def _window(pts: Points, margin: int, pad: int, rows: int, cols: int, take=None):
    """The rows ``(y0, y1)`` and columns ``(x0, x1)`` (half-open) of a ``rows x cols`` grid that starts
    ``pad`` px before the frame, holding every pixel the points' footprints touch grown by ``margin`` px
    (the points ``take``, indices, if given)."""

    def rows_of(t):
        return t if take is None else t.index_select(0, take)

    ext = float(rows_of(pts.footprint).max()) if len(pts) else 0.0
    y0, y1 = torch.aminmax(rows_of(pts.y))
    x0, x1 = torch.aminmax(rows_of(pts.x))
    g = int(math.ceil(ext)) + 1 + int(margin)
    rows_ = (
        max(int(math.floor(float(y0))) + pad - g, 0),
        min(int(math.floor(float(y1))) + pad + g + 1, rows),
    )
    cols_ = (
        max(int(math.floor(float(x0))) + pad - g, 0),
        min(int(math.floor(float(x1))) + pad + g + 1, cols),
    )
    return rows_, cols_


def _shifted(pts: Points, dx: float, dy: float) -> Points:
    """The points moved by ``(dx, dy)`` px (onto another grid's origin)."""
    if dx == 0 and dy == 0:
        return pts
    return replace(pts, x=pts.x + dx, y=pts.y + dy)


def pinhole(
    pts: Points, height: int, width: int, pad: int = 0, cells: bool = False, take=None, shift=(0.0, 0.0)
):
    """The points' pin-hole image: per pixel, sums of ``w R, w G, w B, w alpha, w alpha z``,
    (5, H + 2 pad, W + 2 pad) (the frame and ``pad`` px around it); of the points ``take`` (indices) if
    given, moved by ``shift`` (dx, dy) px.

    Each point's footprint is split exactly over the pixels it overlaps (the in-focus accumulation, done
    as the splat does it: one impulse per boxed footprint, spread by its phase's in-focus kernel). With
    ``cells``, also the opaque area ``w alpha`` on every sub-pixel cell of the splat's lattice (side
    1/G px): returns ``(image, cells (G (H + 2 pad), G (W + 2 pad)))``.
    """
    G = PINHOLE_GRID
    Hp, Wp = height + 2 * pad + 2, width + 2 * pad + 2  # one more pixel each side for the kernels' reach
    dev = pts.depth.device
    out = torch.zeros(5, Hp * Wp, dtype=torch.float32, device=dev)
    c4 = torch.zeros(Hp * G * Wp * G, dtype=torch.float32, device=dev) if cells else None
    step = _splat.CHUNK_SAMPLES
    n = len(pts) if take is None else int(take.numel())
    for a in range(0, n, step):  # (a chunk at a time: the footprint pieces' temporaries)
        part = pts.slice(a, a + step) if take is None else pts.select(take[a : a + step])
        _pinhole_add(out, c4, _shifted(part, *shift), Hp, Wp, pad, G)
    # (views of the grids one pixel larger each side, not copies: a 4K window's are ~0.3 GB)
    own = out.view(5, Hp, Wp)[:, 1:-1, 1:-1]
    if not cells:
        return own
    return own, c4.view(Hp * G, Wp * G)[G:-G, G:-G]


def _pinhole_add(out: torch.Tensor, c4, pts: Points, Hp: int, Wp: int, pad: int, G: int) -> None:
    """:func:`pinhole`'s sums of ``pts`` added into ``out`` (5, Hp Wp) and the cells ``c4``
    (Hp G Wp G, or None), the grids one pixel larger each side than the frame and ``pad``."""
    cells = c4 is not None
    src, i, j, ph, frac = _splat.footprint_pieces(pts.x, pts.y, pts.footprint, G)
    i, j = i + pad + 1, j + pad + 1
    # (impulses on the grid: their in-focus light reaches at most the one pixel around it)
    ok = (i >= 1) & (i < Hp - 1) & (j >= 1) & (j < Wp - 1)
    if not bool(ok.all()):
        src, i, j, ph = src[ok], i[ok], j[ok], ph[ok]
        frac = None if frac is None else frac[ok]
    every = frac is None and src.shape[0] == len(pts)  # one impulse per point, in order
    f32 = torch.float32

    def take(t):
        return t.to(f32) if every else t.to(f32)[src]

    w = take(pts.weight)
    if frac is not None:
        w = w * frac.to(f32)
    wa = w * take(pts.alpha)
    vals = torch.empty(5, w.shape[0], dtype=f32, device=w.device)
    torch.mul(take(pts.rgb).T, w, out=vals[0:3])
    vals[3] = wa
    torch.mul(wa, take(pts.depth), out=vals[4])
    # Each impulse straight into the pixels and cells its phase's in-focus light falls on: a cell
    # phase's into its own pixel and cell, a box phase's into the pixels its box overlaps and the cells
    # it covers, each with its share.
    dev = pts.depth.device
    cell = ph < G * G
    c = torch.nonzero(cell).squeeze(1) if not bool(cell.all()) else None
    ci, cj, cp = (i, j, ph) if c is None else (i[c], j[c], ph[c])
    cv = vals if c is None else vals.index_select(1, c)
    out.index_add_(1, ci * Wp + cj, cv)
    if cells:
        cy, cx = torch.div(cp, G, rounding_mode="floor"), torch.remainder(cp, G)
        c4.index_add_(0, (ci * G + cy) * (Wp * G) + cj * G + cx, cv[3])
    if c is not None:  # the box phases, one at a time: each as its few pixel and cell shares
        taps, folds = _infocus_taps(G), _splat.box_folds(G)
        held = torch.bincount(ph, minlength=_splat.phase_count(G))
        for p in torch.nonzero(held[G * G :]).squeeze(1).add(G * G).tolist():
            if int(held[p]) == ph.numel():  # (every impulse: a flat image's pixel boxes)
                bi, bj, bv = i, j, vals
            else:
                sel = torch.nonzero(ph == p).squeeze(1)
                bi, bj, bv = i[sel], j[sel], vals.index_select(1, sel)
            lin = bi * Wp + bj
            shares = len(taps[p]) + (len(folds[p]) if cells else 0)
            if shares * Hp * Wp < 2 * int(held[p]) * (shares - 1):
                # Many impulses of few pixels (a moving layer's bilinear path points): scattered once into
                # a plane of their own, which is then added shifted with each share.
                plane = torch.zeros(5, Hp * Wp, dtype=f32, device=dev)
                plane.index_add_(1, lin, bv)
                _splat.add_shifted(out.view(5, Hp, Wp), plane.view(5, Hp, Wp), taps[p])
                if cells:
                    c4v = c4.view(Hp, G, Wp, G)
                    for cp, sy, sx, share in folds[p]:
                        cy, cx = divmod(cp, G)
                        _splat.add_shifted(c4v[:, cy, :, cx], plane.view(5, Hp, Wp)[3], [(sy, sx, share)])
                continue
            for dy, dx, share in taps[p]:
                out.index_add_(1, lin + (dy * Wp + dx), bv, alpha=share)
            if cells:
                lin = bi * (G * G * Wp) + bj * G
                for cp, sy, sx, share in folds[p]:
                    c4.index_add_(
                        0, lin + ((sy * G + cp // G) * (Wp * G) + sx * G + cp % G), bv[3], alpha=share
                    )


@functools.lru_cache(maxsize=4)
def _infocus_taps(grid: int) -> list[list[tuple[int, int, float]]]:
    """Each table phase's in-focus light as ``[(dy, dx, share), ...]``: a point PSF at the phase's
    position puts ``share`` of its light on pixel ``(i + dy, j + dx)`` of its pixel ``(i, j)``."""
    kern = _infocus_kernels(grid, "cpu")  # (P_all, 3, 3)
    return [
        [(a - 1, b - 1, float(kern[p, a, b])) for a, b in torch.nonzero(kern[p]).tolist()]
        for p in range(len(kern))
    ]


#: The sub-pixel grid of :func:`pinhole`'s footprint split (the splat's default lattice).
PINHOLE_GRID = 2


def _infocus_kernels(grid: int, device) -> torch.Tensor:
    """Each table phase's in-focus kernel (phase_count, 3, 3) float64: where a point PSF at the phase's
    position puts the phase's light (a cell's light stays in its pixel; a box spreads over the pixels it
    overlaps)."""
    key = (grid, str(device))
    hit = _INFOCUS.get(key)
    if hit is None:
        delta = torch.ones(1, grid, grid, 1, 1, dtype=torch.float64)

        class _Bank:
            tables = [delta]

        hit = _splat.phase_tables(_Bank(), 0.0)[0][0].double().to(device)
        _INFOCUS[key] = hit
    return hit


_INFOCUS: dict = {}


def layer_fill(own: torch.Tensor, reach_px: int | None = None) -> torch.Tensor:
    """The layer's straight colour and depth (4, H', W') from its pin-hole image ``own``, pushed and
    pulled out to where it has no samples, as far as ``reach_px`` (:func:`push_pull`)."""
    return push_pull(torch.cat([own[0:3], own[4:5]]), own[3], reach_px)


def _virtual(layer: Points, fill: torch.Tensor, placed, pad: int, opacity: float) -> Points | None:
    """Samples for the film areas ``placed`` (:func:`_cell_shares`: pixels and the area of each of their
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
    image ``own`` (:func:`pinhole`, (5, H', W') on the working grid, ``pad`` px around the frame) pushed
    and pulled in. The area is placed cell by cell as the cells are empty (``cells`` (G H', G W'): the
    layer's coverage on the sub-pixel cells, :func:`_cell_shares`), so the layer, its continuation and
    its complement tile every cell. ``seen`` (H', W'): the part of each pixel where hidden samples behind
    this layer show a farther surface behind the nearer layers (:func:`_seen_behind`): the layer is not
    continued there (it is known to be absent: no guess). Returns ``(points, area (H', W'), the area
    placed on the cells (:func:`_cell_shares`; :func:`_add_cells` adds it to ``cells``))``, or None.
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
    placed = _cell_shares(cells, area)
    pts = _virtual(layer, fill, placed, pad, 1.0)
    return None if pts is None else (pts, area, placed)


def _behind_nearer_layers(pts: Points, k0: torch.Tensor, ranges, height: int, width: int, pad: int):
    """Which points to keep (N,) bool: every first hit, and the hidden samples whose pixel's first hits lie
    in a nearer layer. A hidden sample behind a first hit of its own layer is dropped: inside a layer
    eq. (20) has no occlusion (its samples are summed), so the surface behind would show through the
    one in front of it (a cube over the floor behind it, both in the floor's layer, half transparent);
    the layer's own blur is eq. (20)'s, as in the paper."""
    starts = torch.tensor([lo for lo, _ in ranges], dtype=k0.dtype, device=k0.device)
    lay = torch.bucketize(k0, starts, right=True) - 1  # each point's layer (ranges ascend in k0)
    W = width + 2 * pad
    j = torch.floor(pts.x).long() + pad
    i = torch.floor(pts.y).long() + pad
    inside = (i >= 0) & (i < height + 2 * pad) & (j >= 0) & (j < W)
    pix = torch.where(inside, i * W + j, torch.zeros_like(i))
    n_pix = (height + 2 * pad) * W
    first = ~pts.hidden & inside
    front = torch.full((n_pix,), len(ranges), dtype=lay.dtype, device=lay.device)
    front.scatter_reduce_(0, pix[first], lay[first], reduce="amin")
    return ~pts.hidden | ~inside | (front.index_select(0, pix) < lay)


def _layer_rows(k0: torch.Tensor, order: torch.Tensor, lo: int, hi: int) -> torch.Tensor:
    """The indices of the points whose nearer table is in ``lo..hi``, in the order ``order`` (a permutation
    of the points that sorts their tables; ``k0`` the tables in that order)."""
    a0 = int(torch.searchsorted(k0, lo))
    a1 = int(torch.searchsorted(k0, hi, right=True))
    return order[a0:a1]


def _seen_behind(pts: Points, k0: torch.Tensor, order, ranges, height: int, width: int, pad: int):
    """Per layer (of ``ranges``, front to back), the pin-hole coverage (H', W') of the hidden samples
    behind it (None where there are none): where the tracer (or a deep image) looked past the nearer
    surfaces deeper than the layer and found a farther surface, so the layer is known to be absent there,
    not to be guessed. (Its own hidden samples are in its own coverage.) None when the points hold no
    hidden samples (first hits only: the continuation guesses everywhere). ``k0``, ``order``: as
    :func:`_layer_rows`."""
    if not bool(pts.hidden.any()):
        return None
    out = [None] * len(ranges)
    acc = None
    for n in range(len(ranges) - 1, -1, -1):  # back to front: what lies behind each layer
        out[n] = None if acc is None else acc.clamp(max=1.0)
        if n == 0:  # (nothing lies in front of the front layer)
            break
        lo, hi = ranges[n]
        part = pts.select(_layer_rows(k0, order, lo, hi))
        part = part.select(part.hidden)
        if len(part):
            cov = pinhole(part, height, width, pad=pad)[3]
            acc = cov if acc is None else acc + cov
    return out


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
    empty film is placed cell by cell, each cell's share of what its pixel leaves (:func:`_cell_shares`),
    so the layer and its complement tile each cell as they tile the film (a pixel half covered by the
    tracer's corner footprints is not complemented by a box over the whole pixel, which would put the
    empty film's share in the wrong half).
    """
    near = dilate(covered > 0, reach_px)  # around the continued samples too, as far as the layer blurs
    fill = layer_fill(own) if fill is None else fill
    area = (1.0 - covered).clamp_(min=0.0) * near
    return _virtual(layer, fill, _cell_shares(cells, area), pad, 0.0)


def _cell_shares(cells: torch.Tensor, area: torch.Tensor):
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


def _add_cells(cells: torch.Tensor, placed) -> None:
    """Add :func:`_cell_shares`'s placed areas into the cell coverage ``cells`` (G H', G W'), in place."""
    pi, pj, area_c = placed
    G = area_c.shape[-1]
    g = torch.arange(G, device=cells.device)
    rows = (pi[:, None, None] * G + g[None, :, None]).expand_as(area_c)
    cols = (pj[:, None, None] * G + g[None, None, :]).expand_as(area_c)
    cells.index_put_((rows.reshape(-1), cols.reshape(-1)), area_c.reshape(-1), accumulate=True)


def layer_ranges(pts: Points, k0: torch.Tensor, radii: torch.Tensor, height: int, width: int, pad: int = 0):
    """The layers, front to back, as inclusive ranges ``(lo, hi)`` of nearer-table indices ``k0``.

    Tables that hold samples form runs (a sample touches tables k0 and k0 + 1 only, so a run boundary
    with an empty table between shares no table); two runs are one layer where a surface continues from
    one to the other: 4-neighbouring pixels (of the frame and ``pad`` px around it) whose front (nearest)
    samples are the same surface with depths within :data:`SAME_SURFACE_DEPTH` join every table between
    theirs. (Joining by similar blur alone would let two different surfaces pull in the tables of a third
    between them.)
    """
    K = len(radii)
    dev = k0.device
    present = torch.zeros(K + 1, dtype=torch.bool, device=dev)
    present[k0] = True
    link = torch.zeros(K + 1, dtype=torch.int64, device=dev)  # link[k]: tables k and k + 1 in one layer
    link[:-1] = (present[:-1] & present[1:]).long()  # runs of consecutive tables
    height, width = height + 2 * pad, width + 2 * pad  # the frame and ``pad`` px around it
    step = _splat.CHUNK_SAMPLES

    def pixels(a: int):  # a chunk's points on the grid: (which, their pixels, their float32 depths)
        j = torch.floor(pts.x[a : a + step]).to(torch.int32).add_(pad)
        i = torch.floor(pts.y[a : a + step]).to(torch.int32).add_(pad)
        ok = torch.nonzero((i >= 0) & (i < height) & (j >= 0) & (j < width)).squeeze(1)
        lin = i[ok].long().mul_(width).add_(j[ok])
        return ok + a, lin, pts.depth[a : a + step][ok].to(torch.float32)

    zmin = torch.full((height * width,), math.inf, dtype=torch.float32, device=dev)
    for a in range(0, len(pts), step):  # (the points' own float32 depths: the minimum is exact)
        _, lin, z = pixels(a)
        zmin.scatter_reduce_(0, lin, z, reduce="amin")
    if bool(torch.isfinite(zmin).any()):
        sid = torch.full((height * width,), -(2**31), dtype=torch.int32, device=dev)
        kf = torch.full((height * width,), -1, dtype=torch.int32, device=dev)
        for a in range(0, len(pts), step):
            ok, lin, z = pixels(a)
            front = torch.nonzero(z == zmin[lin]).squeeze(1)
            at, lin = ok[front], lin[front]
            sid.scatter_reduce_(0, lin, pts.surface_id[at].to(torch.int32), reduce="amax")
            kf.scatter_reduce_(0, lin, k0[at].to(torch.int32), reduce="amax")
        zmin, sid, kf = (v.view(height, width) for v in (zmin, sid, kf))
        diff = torch.zeros(K + 2, dtype=torch.int64, device=dev)
        for sl_a, sl_b in (
            ((slice(None), slice(0, -1)), (slice(None), slice(1, None))),
            ((slice(0, -1), slice(None)), (slice(1, None), slice(None))),
        ):
            ka, kb = kf[sl_a], kf[sl_b]
            both = (ka >= 0) & (kb >= 0) & (ka != kb)
            za, zb = zmin[sl_a], zmin[sl_b]
            same_surface = (sid[sl_a] == sid[sl_b]) & (
                (za - zb).abs() <= SAME_SURFACE_DEPTH * torch.maximum(za, zb)
            )
            joined = both & same_surface
            lo = torch.minimum(ka, kb)[joined].long()
            hi = torch.maximum(ka, kb)[joined].long()
            diff.index_add_(0, lo, torch.ones_like(lo))
            diff.index_add_(0, hi, -torch.ones_like(hi))
        bridged = torch.cumsum(diff, 0)[: K + 1] > 0  # tables k .. k + 1 inside some joined pair's range
        link = link | bridged.long()
    present_l = present.tolist()
    link_l = link.tolist()
    out, start = [], None
    for k in range(K):
        if start is None:
            if present_l[k]:
                start = k
            else:
                continue
        if not link_l[k]:
            # the layer ends at the last table of the run that holds samples
            end = k
            while not present_l[end]:
                end -= 1
            out.append((start, end))
            start = None
    if start is not None:
        end = K - 1
        while not present_l[end]:
            end -= 1
        out.append((start, end))
    return out


def dilate(mask: torch.Tensor, r: int) -> torch.Tensor:
    """Dilation of a (H, W) bool mask by a (2r+1) square, separably, by running sums (constant time per
    pixel whatever ``r``)."""
    if r <= 0:
        return mask.clone()
    f = mask.to(torch.float32)
    for dim in (0, 1):
        n = f.shape[dim]
        c = torch.cumsum(f, dim=dim)
        zero = torch.zeros_like(c.narrow(dim, 0, 1))
        c = torch.cat([zero, c], dim=dim)  # c[k] = sum of f[:k]
        hi = torch.arange(n, device=f.device).add_(r + 1).clamp_(max=n)
        lo = torch.arange(n, device=f.device).sub_(r).clamp_(min=0)
        f = c.index_select(dim, hi) - c.index_select(dim, lo)
    return f > 0.5


def push_pull(num: torch.Tensor, den: torch.Tensor, reach_px: int | None = None) -> torch.Tensor:
    """``num / den`` (C, H, W), filled where ``den`` is 0 from coarser and coarser averages (push-pull).

    ``den`` is (C, H, W), one denominator per channel (a chromatic bank's differ), or (H, W). With
    ``reach_px`` the pyramid stops at blocks of at least ``2 reach_px`` px (farther than that from every
    sample the fill is 0); without it, it runs to one pixel. The image is padded (with nothing), centred,
    to a multiple of the coarsest block, so the fill of a mirror-symmetric image of even size is
    mirror-symmetric.
    """
    den = den if den.dim() == 3 else den[None]  # (one plane for every channel, broadcast)
    H, W = num.shape[-2:]
    levels_n = _levels(max(H, W), reach_px)
    PH, PW = _pyramid_size(H, levels_n), _pyramid_size(W, levels_n)
    top, left = (PH - H) // 2, (PW - W) // 2
    pad = (left, PW - W - left, top, PH - H - top)
    return _pyramid(F.pad(num, pad), F.pad(den, pad), levels_n)[:, top : top + H, left : left + W]


def _levels(n: int, reach_px: int | None) -> int:
    """:func:`push_pull`'s pyramid levels for an image ``n`` px on its longer side."""
    if reach_px is None:
        return max(1, (n - 1).bit_length())
    return max(1, int(math.ceil(math.log2(2 * max(int(reach_px), 1) + 2))))


def _pyramid_size(n: int, levels_n: int) -> int:
    """:func:`push_pull`'s padded size of a side of ``n`` px: a multiple of the coarsest block, one block
    more where that keeps an even side's centring symmetric."""
    block = 1 << levels_n
    m = -(-n // block) * block
    return m + block if (m - n) % 2 and n % 2 == 0 else m


def _pyramid(num: torch.Tensor, den: torch.Tensor, levels_n: int, part=None) -> torch.Tensor:
    """:func:`push_pull` on an image whose sides are multiples of ``2^levels_n``: (C, H, W), or only its
    rows ``y0..y1 - 1`` and columns ``x0..x1 - 1`` with ``part = (y0, y1, x0, x1)``, the pull computed on
    just the cells of each level that those pixels depend on (the same values)."""
    levels = [(num, den)]
    for _ in range(levels_n):
        n, d = levels[-1]
        if min(n.shape[-2:]) < 2:
            break
        levels.append((F.avg_pool2d(n[None], 2)[0], F.avg_pool2d(d[None], 2)[0]))
    # The part of each level that is needed, finest first: a cell i of a level is interpolated from
    # cells (i - 1) // 2 and (i - 1) // 2 + 1 of the next coarser one (clamped at its edges).
    H, W = num.shape[-2:]
    regions = [part if part is not None else (0, H, 0, W)]
    for n, _ in levels[1:]:
        y0, y1, x0, x1 = regions[-1]
        h, w = n.shape[-2:]
        regions.append(
            (
                max((y0 - 1) // 2, 0),
                min((y1 - 2) // 2 + 2, h),
                max((x0 - 1) // 2, 0),
                min((x1 - 2) // 2 + 2, w),
            )
        )
    # Pull: coarse averages interpolated back up as (numerator, denominator) pairs, so cells without
    # data weigh nothing instead of diluting their neighbours.
    y0, y1, x0, x1 = regions[-1]
    fn, fd = (t[:, y0:y1, x0:x1] for t in levels[-1])
    for (n, d), (y0, y1, x0, x1), (c0, c1, e0, e1) in zip(
        reversed(levels[:-1]), reversed(regions[:-1]), reversed(regions[1:]), strict=True
    ):
        size = (2 * (c1 - c0), 2 * (e1 - e0))  # the coarse part, upsampled: rows 2 c0.., columns 2 e0..
        sl = (slice(None), slice(y0 - 2 * c0, y1 - 2 * c0), slice(x0 - 2 * e0, x1 - 2 * e0))
        un = F.interpolate(fn[None], size=size, mode="bilinear", align_corners=False)[0][sl]
        ud = F.interpolate(fd[None], size=size, mode="bilinear", align_corners=False)[0][sl]
        n, d = n[:, y0:y1, x0:x1], d[:, y0:y1, x0:x1]
        have = (d > 0).to(n.dtype)  # (where, in place: a coarse value only where the level has none)
        fn = un.mul_(1.0 - have).addcmul_(n, have)
        fd = ud.mul_(1.0 - have).addcmul_(d, have)
        del un, ud, have
    return ratio(fn, fd)


def _window_fill(own: torch.Tensor, reach_px: int, rows: int, cols: int, y0: int, x0: int) -> torch.Tensor:
    """:func:`layer_fill` of a layer whose pin-hole image ``own`` (5, h, w) is the window at row ``y0``,
    column ``x0`` of a ``rows x cols`` working grid, exactly as on the whole grid but computed over a part
    of it: the whole grid's pyramid blocks, over the window and one coarsest block beyond the blocks
    that hold the layer's samples. (No level's values reach a block farther than that from the samples,
    so the part's clamped edges see what the whole grid has there: nothing. A window's own pyramid would
    put its blocks elsewhere, and the guess, a little differently.) Returns (4, h, w)."""
    h, w = own.shape[-2:]
    levels_n = _levels(max(rows, cols), reach_px)
    block = 1 << levels_n
    top = (_pyramid_size(rows, levels_n) - rows) // 2
    left = (_pyramid_size(cols, levels_n) - cols) // 2
    held = own[3] > 0
    r_any, c_any = torch.nonzero(held.any(1)).flatten(), torch.nonzero(held.any(0)).flatten()
    if r_any.numel() == 0:
        return torch.zeros(4, h, w, dtype=own.dtype, device=own.device)
    # In the padded grid's coordinates: the samples' rows and columns, and the part's.
    d0, d1 = top + y0 + int(r_any[0]), top + y0 + int(r_any[-1]) + 1
    e0, e1 = left + x0 + int(c_any[0]), left + x0 + int(c_any[-1]) + 1
    Y0 = (min(d0 - block, top + y0) // block) * block
    Y1 = -(-max(d1 + block, top + y0 + h) // block) * block
    X0 = (min(e0 - block, left + x0) // block) * block
    X1 = -(-max(e1 + block, left + x0 + w) // block) * block
    Y0, X0 = max(Y0, 0), max(X0, 0)
    Y1, X1 = min(Y1, _pyramid_size(rows, levels_n)), min(X1, _pyramid_size(cols, levels_n))
    num = torch.zeros(4, Y1 - Y0, X1 - X0, dtype=own.dtype, device=own.device)
    den = torch.zeros(1, Y1 - Y0, X1 - X0, dtype=own.dtype, device=own.device)
    oy, ox = top + y0 - Y0, left + x0 - X0
    num[0:3, oy : oy + h, ox : ox + w] = own[0:3]
    num[3, oy : oy + h, ox : ox + w] = own[4]
    den[0, oy : oy + h, ox : ox + w] = own[3]
    return _pyramid(num, den, levels_n, part=(oy, oy + h, ox, ox + w))


def average_squares(rgb: torch.Tensor, alpha: torch.Tensor, valid: torch.Tensor, s: int):
    """The paper's sub-pixel evaluation of eq. (20): the average of each pixel's ``s x s`` squares.

    ``rgb`` (3, s H, s W) premultiplied, ``alpha`` and ``valid`` (s H, s W): the values on the ``s``-times
    raster and which squares a sample reaches. Premultiplied colour and alpha average as they are (a
    square no sample reaches is empty film: 0). Returns ``(rgb (3, H, W), alpha (H, W))``.
    """
    del valid
    rgb = F.avg_pool2d(rgb[None], s)[0]
    alpha = F.avg_pool2d(alpha[None, None], s)[0, 0]
    return rgb, alpha
