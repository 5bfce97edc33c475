"""Resolving an accumulation into an image: eq. (20)'s ratio, depth layers composited front to back.

``mode="paper"`` divides eq. (20)'s numerators by its denominator over all samples. ``mode="layered"``
groups the samples into depth slabs (runs of depth tables separated by tables no sample uses), resolves each
slab with eq. (20) and composites the slabs front to back with their coverage ("over"). Behind a nearer
slab's blurred fringe a farther slab was never sampled (first hits only); the hole fill treats it as
continuing there, its colour pushed and pulled in from its nearest samples (:func:`push_pull`).
:func:`average_squares` is the paper's sub-pixel evaluation: eq. (20) on ``s x s`` squares per pixel,
averaged.

Images here are ``(3, H, W)`` colour and ``(H, W)`` coverage tensors of one frame.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from cinelens.focus import splat as _splat
from cinelens.focus.options import FocusOptions


def accumulate(x, y, rgb, z, w, bank, height, width, opts: FocusOptions, z_ref: float) -> torch.Tensor:
    """Eq. (20)'s accumulation (5, C, H, W) of all points (:func:`cinelens.focus.splat.splat`, which works
    through the points a chunk at a time and the tables one at a time, so memory stays bounded)."""
    return _splat.splat(
        x,
        y,
        rgb,
        z,
        w,
        bank,
        height,
        width,
        attenuation=opts.depth_attenuation,
        z_ref_mm=z_ref,
        method=opts.method,
        tile_px=int(opts.tile_px),
        floor=float(opts.psf_floor),
    )


def split(acc: torch.Tensor):
    """(numerators (3, H, W), denominators (3, H, W), coverage (H, W)) of an accumulation."""
    C = acc.shape[1]
    if C == 1:
        return acc[0:3, 0], acc[3, 0].expand(3, *acc.shape[-2:]), acc[4, 0]
    c = torch.arange(3, device=acc.device)
    return acc[c, c], acc[3, 0:3], acc[4].mean(dim=0)


def ratio(num, den):
    """``num / den`` where ``den > 0``, exactly 0 elsewhere (eq. (20) where no sample reaches)."""
    safe = torch.where(den > 0, den, torch.ones_like(den))
    return torch.where(den > 0, num / safe, torch.zeros_like(num))


def resolve(x, y, rgb, z, w, bank, height, width, opts: FocusOptions, z_ref: float):
    """Accumulate and resolve into (rgb (3, H, W), alpha (H, W), reached (H, W) bool) with the chosen mode."""
    if opts.mode == "paper":
        num, den, cov = split(accumulate(x, y, rgb, z, w, bank, height, width, opts, z_ref))
        rgb_out = ratio(num, den) if opts.normalise else num  # P&C 1981, eq. (20)
        return rgb_out, cov.clamp(0.0, 1.0), den[0] > 0
    # Layered: slabs are runs of consecutive tables k0 that hold samples; a gap of one empty table between
    # runs means no table is shared (a sample touches k0 and k0 + 1 only).
    k0, _, _, _ = _splat.interpolation(bank, z)
    present = torch.unique(k0).tolist()
    slabs, cur = [], [present[0]]
    for k in present[1:]:
        if k == cur[-1] + 1:
            cur.append(k)
        else:
            slabs.append((cur[0], cur[-1]))
            cur = [k]
    slabs.append((cur[0], cur[-1]))
    out = torch.zeros(3, height, width, dtype=torch.float32, device=z.device)
    trans = torch.ones(height, width, dtype=torch.float32, device=z.device)
    # The composite's alpha, summed as sum(trans x a) rather than taken as 1 - trans: equal in exact
    # arithmetic, but 1 - trans cancels in float32 where the coverage is tiny (a = 8e-8 gives 6e-8), and
    # out / alpha would no longer be a weighted mean of the slabs' colours.
    alpha = torch.zeros(height, width, dtype=torch.float32, device=z.device)
    front = torch.zeros(
        height, width, dtype=torch.bool, device=z.device
    )  # pin-hole footprint of nearer slabs
    r_front = 0.0  # their largest CoC radius, px
    radii = bank.coc_radius_px.double().cpu()
    for lo, hi in slabs:  # tables are in ascending depth: front to back
        m = (k0 >= lo) & (k0 <= hi)
        num, den, cov = split(accumulate(x[m], y[m], rgb[m], z[m], w[m], bank, height, width, opts, z_ref))
        a = cov.clamp(0.0, 1.0)
        colour = ratio(num, den)  # eq. (20) within the slab
        own = footprint(x[m], y[m], height, width)
        if opts.hole_fill and bool(front.any()):
            # Behind a nearer slab's blurred fringe this slab was never sampled (first hits only): where its
            # own samples come within the nearer slabs' CoC radius, assume it continues, opaque, with the
            # colour of its nearest samples (a push-pull fill).
            hidden = front & dilate(own, int(math.ceil(r_front)) + 1) & (a < 1)
            if bool(hidden.any()):
                colour = torch.where(den > 0, colour, push_pull(num, den))
                a = torch.where(hidden, torch.ones_like(a), a)
        out += trans * a * colour  # front-to-back "over"
        alpha += trans * a
        trans = trans * (1.0 - a)
        front |= own
        r_front = max(r_front, float(radii[lo : min(hi + 2, len(radii))].max()))
    alpha = alpha.clamp_(0.0, 1.0)
    if opts.normalise:
        out = ratio(out, alpha.expand(3, -1, -1))
    return out, alpha, alpha > 0


def footprint(x, y, height: int, width: int) -> torch.Tensor:
    """Pixels holding at least one of the points (their pin-hole footprint), (H, W) bool."""
    j, i = torch.floor(x).long(), torch.floor(y).long()
    ok = (i >= 0) & (i < height) & (j >= 0) & (j < width)
    m = torch.zeros(height * width, dtype=torch.bool, device=x.device)
    m[i[ok] * width + j[ok]] = True
    return m.view(height, width)


def dilate(mask: torch.Tensor, r: int) -> torch.Tensor:
    """Dilation of a (H, W) bool mask by a (2r+1) square, separably."""
    f = mask.float()[None, None]
    f = F.max_pool2d(f, (1, 2 * r + 1), stride=1, padding=(0, r))
    f = F.max_pool2d(f, (2 * r + 1, 1), stride=1, padding=(r, 0))
    return f[0, 0] > 0


def push_pull(num: torch.Tensor, den: torch.Tensor) -> torch.Tensor:
    """Colour (3, H, W) filled where ``den`` is 0 from coarser and coarser averages (a push-pull pyramid).

    ``den`` is (3, H, W), one denominator per channel (a chromatic bank's differ), or (H, W).
    """
    levels = [(num, den if den.dim() == 3 else den.expand_as(num))]
    while min(levels[-1][1].shape[-2:]) > 1:
        n, d = levels[-1]
        levels.append(
            (
                F.avg_pool2d(n[None], 2, ceil_mode=True)[0],
                F.avg_pool2d(d[None], 2, ceil_mode=True)[0],
            )
        )
    n, d = levels[-1]
    fill = ratio(n, d)
    for n, d in reversed(levels[:-1]):
        up = F.interpolate(fill[None], size=d.shape[-2:], mode="bilinear", align_corners=False)[0]
        fill = torch.where(d > 0, ratio(n, d), up)
    return fill


def average_squares(rgb: torch.Tensor, alpha: torch.Tensor, valid: torch.Tensor, s: int):
    """The paper's sub-pixel evaluation of eq. (20): the average of each pixel's ``s x s`` squares.

    ``rgb`` (3, s H, s W), ``alpha`` and ``valid`` (s H, s W): the values on the ``s``-times raster and
    which squares a sample reaches. A square that no sample reaches has no value (eq. (20) is 0/0 there)
    and is left out of the colour's average. Returns ``(rgb (3, H, W), alpha (H, W))``.
    """
    v = valid.to(rgb.dtype)[None, None]
    n_valid = F.avg_pool2d(v, s)[0]
    total = F.avg_pool2d(rgb[None] * v, s)[0]
    rgb = ratio(total, n_valid.expand_as(total))
    alpha = F.avg_pool2d(alpha[None, None], s)[0, 0]
    return rgb, alpha
