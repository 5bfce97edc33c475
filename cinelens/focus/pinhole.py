"""A layer's pin-hole image: each point's footprint split exactly over the pixels (and sub-pixel cells)
it overlaps, as the splat does it with in-focus tables.

:func:`pinhole` gives per pixel the sums ``w R, w G, w B, w alpha, w alpha z`` and, where asked, the opaque
area on every cell of the splat's lattice: what the layered composite's windows, fills, continuations and
complements are made from.
"""

from __future__ import annotations

import torch

from cinelens.focus.execution import policy_for
from cinelens.focus.footprints import add_shifted, box_folds, footprint_pieces, phase_count, sample_ranges
from cinelens.focus.gather import take_columns
from cinelens.focus.options import DEFAULT_OFFSETS
from cinelens.focus.points import Points
from cinelens.focus.tables import infocus_taps

#: The sub-pixel grid of :func:`pinhole`'s footprint split: the lattice of a bank built with the default
#: ``FocusOptions.offsets`` (a bank of other offsets still gets its coverage on this lattice).
PINHOLE_GRID = DEFAULT_OFFSETS


def pinhole(pts: Points, height: int, width: int, pad: int = 0, cells: bool = False):
    """The points' pin-hole image: per pixel, sums of ``w R, w G, w B, w alpha, w alpha z``,
    (5, H + 2 pad, W + 2 pad) (the frame and ``pad`` px around it); ``pts`` may be a view (some rows of a
    table, moved onto this grid).

    Each point's footprint is split exactly over the pixels it overlaps (the in-focus accumulation, done
    as the splat does it: one impulse per boxed footprint, spread by its phase's in-focus kernel). With
    ``cells``, also the opaque area ``w alpha`` on every sub-pixel cell of the splat's lattice (side
    1/G px): returns ``(image, cells (G (H + 2 pad), G (W + 2 pad)))``.
    """
    G = PINHOLE_GRID
    Hp, Wp = height + 2 * pad + 2, width + 2 * pad + 2  # one more pixel each side for the kernels' reach
    dev = pts.device
    out = torch.zeros(5, Hp * Wp, dtype=torch.float32, device=dev)
    c4 = torch.zeros(Hp * G * Wp * G, dtype=torch.float32, device=dev) if cells else None
    step = policy_for(dev).chunk_samples
    # (a chunk at a time, of samples and of their footprints' pieces: the pieces' temporaries)
    for a, b in sample_ranges(len(pts), step, G, lambda a, b: pts.footprints(pts.span, a, b)):
        _pinhole_add(out, c4, pts.chunk(a, b), Hp, Wp, pad, G)
    # (views of the grids one pixel larger each side, not copies: a 4K window's are ~0.3 GB)
    own = out.view(5, Hp, Wp)[:, 1:-1, 1:-1]
    if not cells:
        return own
    return own, c4.view(Hp * G, Wp * G)[G:-G, G:-G]


def _pinhole_add(out: torch.Tensor, c4, pts: Points, Hp: int, Wp: int, pad: int, G: int) -> None:
    """:func:`pinhole`'s sums of ``pts`` added into ``out`` (5, Hp Wp) and the cells ``c4``
    (Hp G Wp G, or None), the grids one pixel larger each side than the frame and ``pad``."""
    cells = c4 is not None
    src, i, j, ph, frac = footprint_pieces(pts.x, pts.y, pts.footprint, G)
    i, j = i + pad + 1, j + pad + 1
    # (impulses on the grid: their in-focus light reaches at most the one pixel around it)
    ok = (i >= 1) & (i < Hp - 1) & (j >= 1) & (j < Wp - 1)
    if not bool(ok.all()):
        k = torch.nonzero(ok).squeeze(1)  # (once, not once per array)
        src, i, j, ph = (
            src.index_select(0, k),
            i.index_select(0, k),
            j.index_select(0, k),
            ph.index_select(0, k),
        )
        frac = None if frac is None else frac.index_select(0, k)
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
    cell = ph < G * G
    c = torch.nonzero(cell).squeeze(1) if not bool(cell.all()) else None
    ci, cj, cp = (i, j, ph) if c is None else (i[c], j[c], ph[c])
    cv = vals if c is None else take_columns(vals, c)
    out.index_add_(1, ci * Wp + cj, cv)
    if cells:
        cy, cx = torch.div(cp, G, rounding_mode="floor"), torch.remainder(cp, G)
        c4.index_add_(0, (ci * G + cy) * (Wp * G) + cj * G + cx, cv[3])
    if c is not None:  # the box phases, one at a time: each as its few pixel and cell shares
        _add_box_phases(out, c4, i, j, ph, vals, Hp, Wp, G)


def _add_box_phases(out: torch.Tensor, c4, i, j, ph, vals, Hp: int, Wp: int, G: int) -> None:
    """:func:`_pinhole_add`'s impulses of box phases (``ph >= G^2``; ``i, j`` (n,) their pixels on the grid,
    ``vals`` (5, n)), added into ``out`` and the cells ``c4`` with their shares: their in-focus light on the
    pixels each box overlaps, their area on the cells it covers."""
    cells = c4 is not None
    dev = out.device
    f32 = torch.float32
    taps, folds = infocus_taps(G), box_folds(G)
    held = torch.bincount(ph, minlength=phase_count(G))
    for p in torch.nonzero(held[G * G :]).squeeze(1).add(G * G).tolist():
        if int(held[p]) == ph.numel():  # (every impulse: a flat image's pixel boxes)
            bi, bj, bv = i, j, vals
        else:
            sel = torch.nonzero(ph == p).squeeze(1)
            bi, bj, bv = i[sel], j[sel], take_columns(vals, sel)
        lin = bi * Wp + bj
        shares = len(taps[p]) + (len(folds[p]) if cells else 0)
        if shares * Hp * Wp < 2 * int(held[p]) * (shares - 1):
            # Many impulses of few pixels (a moving layer's bilinear path points): scattered once into
            # a plane of their own, which is then added shifted with each share.
            plane = torch.zeros(5, Hp * Wp, dtype=f32, device=dev)
            plane.index_add_(1, lin, bv)
            add_shifted(out.view(5, Hp, Wp), plane.view(5, Hp, Wp), taps[p])
            if cells:
                c4v = c4.view(Hp, G, Wp, G)
                for cp, sy, sx, share in folds[p]:
                    cy, cx = divmod(cp, G)
                    add_shifted(c4v[:, cy, :, cx], plane.view(5, Hp, Wp)[3], [(sy, sx, share)])
            continue
        scaled = {}  # (index_add_'s alpha is ~10x slower over a 2-D tensor's columns: scaled once per share)
        for dy, dx, share in taps[p]:
            if share not in scaled:
                scaled[share] = bv * share
            out.index_add_(1, lin + (dy * Wp + dx), scaled[share])
        del scaled
        if cells:
            lin = bi * (G * G * Wp) + bj * G
            for cp, sy, sx, share in folds[p]:
                c4.index_add_(0, lin + ((sy * G + cp // G) * (Wp * G) + sx * G + cp % G), bv[3], alpha=share)
