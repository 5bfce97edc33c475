"""Resolving an accumulation into an image: eq. (20)'s ratio, or layers composited front to back.

Images leave here premultiplied: ``(3, H, W)`` colour premultiplied by the ``(H, W)`` alpha.

``mode="paper"`` is eq. (20) over all samples: colour and alpha are the ratios of their sums to eq. (20)'s
denominator over every sample, transparent ones (rays that hit nothing) included; so alpha is exactly 1
wherever only opaque samples reach, and a blurred object over empty film has a fractional fringe.

``mode="layered"`` groups the samples into depth layers, resolves each with eq. (20) and composites them
front to back with their coverage ("over"). Layers (:func:`layer_ranges`) are runs of depth tables that
hold samples, joined wherever one surface continues across the run boundary: neighbouring pixels whose
front samples are the same surface (or nearly the same blur) put every table between their depths in one
layer, so a surface is never cut where its depths happen to skip a table. Behind a nearer layer a farther
one was never sampled (first hits only): :func:`continuation` continues each layer under the pin-hole
coverage of the nearer layers, within reach of both layers' blur, with extra samples whose colour and depth
are pushed and pulled in from the layer's own (:func:`push_pull`); they are blurred with the layer. So a
blurred foreground's fringe shows (a guess of) what is behind it, a blurred background keeps its full
coverage up to a sharp foreground's silhouette, and the layers' coverages add up to 1 where the film is
covered. :func:`average_squares` is the paper's sub-pixel evaluation: eq. (20) on ``s x s`` squares per
pixel, averaged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import torch
import torch.nn.functional as F

from cinelens.focus import splat as _splat
from cinelens.focus.options import FocusOptions

#: Neighbouring pixels whose front samples' CoC radii differ by at most this (px) belong to one layer.
SAME_BLUR_PX = 1.0
#: Neighbouring pixels of the same surface whose depths differ by at most this fraction are one layer
#: (a surface seen at a grazing angle skips depth tables from one pixel to the next).
SAME_SURFACE_DEPTH = 0.05
#: A pixel whose pin-hole coverage is within this of 1 is covered (for the layer's interior).
COVERED_TOL = 1e-3
#: Continuation samples below this film area (px^2) are left out.
MIN_CONTINUATION = 1e-4


@dataclass
class Points:
    """The points the accumulation splats (samples, or the points of their motion paths), N first.

    x, y : (N,) raster position, px; rgb : (N, 3) premultiplied; depth : (N,) mm; weight : (N,) px^2;
    alpha : (N,); footprint : (N, 4) px; surface_id : (N,) int.
    """

    x: torch.Tensor
    y: torch.Tensor
    rgb: torch.Tensor
    depth: torch.Tensor
    weight: torch.Tensor
    alpha: torch.Tensor
    footprint: torch.Tensor
    surface_id: torch.Tensor

    def select(self, mask: torch.Tensor) -> Points:
        return Points(*(getattr(self, f.name)[mask] for f in fields(self)))

    def cat(self, other: Points) -> Points:
        return Points(
            *(
                torch.cat([getattr(self, f.name), getattr(other, f.name).to(getattr(self, f.name).dtype)])
                for f in fields(self)
            )
        )

    def __len__(self) -> int:
        return int(self.depth.shape[0])


def accumulate(pts: Points, bank, height, width, opts: FocusOptions, z_ref: float, last: str) -> torch.Tensor:
    """Eq. (20)'s accumulation (5, C, H, W) of the points (:func:`cinelens.focus.splat.splat`, which works
    through the points a chunk at a time and the tables one at a time, so memory stays bounded)."""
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
    """``num / den`` where ``den > 0``, exactly 0 elsewhere (eq. (20) where no sample reaches)."""
    safe = torch.where(den > 0, den, torch.ones_like(den))
    return torch.where(den > 0, num / safe, torch.zeros_like(num))


def resolve(pts: Points, bank, height, width, opts: FocusOptions, z_ref: float):
    """Accumulate and resolve into (premultiplied rgb (3, H, W), alpha (H, W), reached (H, W) bool)."""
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
    return _layered(pts, bank, height, width, opts, z_ref)


def _layered(pts: Points, bank, height: int, width: int, opts: FocusOptions, z_ref: float):
    dev = pts.depth.device
    pts = pts.select(pts.alpha > 0)  # transparent samples cover nothing and add no light
    out = torch.zeros(3, height, width, dtype=torch.float32, device=dev)
    alpha = torch.zeros(height, width, dtype=torch.float32, device=dev)
    if len(pts) == 0:
        return out, alpha, alpha > 0
    k0, _, _, _ = _splat.interpolation(bank, pts.depth)
    radii = bank.coc_radius_px.double().cpu()
    trans = torch.ones(height, width, dtype=torch.float32, device=dev)
    # The composite's alpha, summed as sum(trans x a) rather than taken as 1 - trans: equal in exact
    # arithmetic, but 1 - trans cancels in float32 where the coverage is tiny (a = 8e-8 gives 6e-8).
    front = torch.zeros(height, width, dtype=torch.float32, device=dev)  # nearer layers' pin-hole coverage
    r_front = 0.0  # their largest CoC radius, px
    for lo, hi in layer_ranges(pts, k0, radii, height, width):  # front to back
        layer = pts.select((k0 >= lo) & (k0 <= hi))
        r_layer = float(radii[lo : min(hi + 2, len(radii))].max())
        pad = int(math.ceil(r_layer)) + 1
        full = pinhole(layer, height, width, pad=pad)  # on the frame grown by the layer's reach
        own = full[:, pad : pad + height, pad : pad + width]
        covered = full[3].clone()
        if opts.hole_fill and float(front.max()) > 0:
            extra = continuation(layer, own, front, int(math.ceil(r_front + r_layer)) + 1)
            if extra is not None:
                layer = layer.cat(extra[0])
                covered[pad : pad + height, pad : pad + width] += extra[1]
        acc = accumulate(layer, bank, height, width, opts, z_ref, "coverage")
        num, den, cov = _channels(acc, 0)
        a = cov.mean(dim=0).clamp_(0.0, 1.0)
        # Where the layer covers the film all around a pixel, as far as its blur reaches, nothing behind it
        # can show there: eq. (20)'s normalisation holds and the pixel is covered, whatever the sums of
        # unequal CoCs inside the layer add up to.
        inside = erode(covered >= 1.0 - COVERED_TOL, pad)[pad : pad + height, pad : pad + width]
        a = torch.where(inside, torch.ones_like(a), a)
        colour = ratio(num, den)  # eq. (20) within the layer: its straight colour
        out += trans * a * colour  # front-to-back "over"
        alpha += trans * a
        trans = trans * (1.0 - a)
        front += own[3]
        r_front = max(r_front, r_layer)
    return out, alpha.clamp_(0.0, 1.0), alpha > 0


def pinhole(pts: Points, height: int, width: int, pad: int = 0) -> torch.Tensor:
    """The points' pin-hole image: per pixel, sums of ``w R, w G, w B, w alpha, w alpha z``,
    (5, H + 2 pad, W + 2 pad) (the frame and ``pad`` px around it).

    Each point's footprint is split exactly over the pixels it overlaps (the in-focus accumulation).
    """
    src, i, j, _, frac = _splat.footprint_cells(pts.x, pts.y, pts.footprint, 1)
    height, width = height + 2 * pad, width + 2 * pad
    i, j = i + pad, j + pad
    ok = (i >= 0) & (i < height) & (j >= 0) & (j < width)
    src, lin, frac = src[ok], (i[ok] * width + j[ok]), frac[ok]
    w = pts.weight.double()[src] * frac
    wa = w * pts.alpha.double()[src]
    vals = torch.stack(
        [
            w * pts.rgb[src, 0].double(),
            w * pts.rgb[src, 1].double(),
            w * pts.rgb[src, 2].double(),
            wa,
            wa * pts.depth.double()[src],
        ]
    )
    img = torch.zeros(5, height * width, dtype=torch.float64, device=pts.depth.device)
    img.index_add_(1, lin, vals)
    return img.view(5, height, width).to(torch.float32)


def continuation(layer: Points, own: torch.Tensor, front: torch.Tensor, reach_px: int) -> Points | None:
    """Samples that continue ``layer`` under the nearer layers' pin-hole coverage ``front`` (H, W).

    One sample per pixel within ``reach_px`` of the layer's own samples, with the film area the nearer
    layers cover there and the layer's own samples do not, opaque, its colour and depth pushed and pulled
    in from the layer's pin-hole image ``own`` (:func:`pinhole`, (5, H, W)). Returns ``(points, area (H,
    W))``, or None where there is nothing to continue.
    """
    H, W = front.shape
    cov = own[3]
    near = dilate(cov > 0, reach_px)
    area = torch.minimum(front, 1.0 - cov).clamp_(min=0.0) * near
    where = area > MIN_CONTINUATION
    if not bool(where.any()):
        return None
    # Straight colour and depth of the layer's own samples, filled outwards where it has none.
    colour = push_pull(own[0:3], cov)
    depth = push_pull(own[4:5], cov)[0]
    ii, jj = torch.nonzero(where, as_tuple=True)
    n = ii.numel()
    dev = front.device
    ref = layer.depth
    return Points(
        x=(jj.to(ref.dtype) + 0.5),
        y=(ii.to(ref.dtype) + 0.5),
        rgb=colour[:, ii, jj].T.contiguous(),
        depth=depth[ii, jj].to(ref.dtype),
        weight=area[ii, jj].to(layer.weight.dtype),
        alpha=torch.ones(n, dtype=layer.alpha.dtype, device=dev),
        footprint=torch.full((n, 4), 0.5, dtype=layer.footprint.dtype, device=dev),
        surface_id=torch.full((n,), -2, dtype=layer.surface_id.dtype, device=dev),
    ), area


def layer_ranges(pts: Points, k0: torch.Tensor, radii: torch.Tensor, height: int, width: int):
    """The layers, front to back, as inclusive ranges ``(lo, hi)`` of nearer-table indices ``k0``.

    Tables that hold samples form runs (a sample touches tables k0 and k0 + 1 only, so a run boundary
    with an empty table between shares no table); two runs are one layer where a surface continues from
    one to the other: 4-neighbouring pixels whose front (nearest) samples have CoC radii within
    :data:`SAME_BLUR_PX`, or are the same surface with depths within :data:`SAME_SURFACE_DEPTH`, join
    every table between theirs.
    """
    K = len(radii)
    dev = k0.device
    present = torch.zeros(K + 1, dtype=torch.bool, device=dev)
    present[k0] = True
    link = torch.zeros(K + 1, dtype=torch.int64, device=dev)  # link[k]: tables k and k + 1 in one layer
    link[:-1] = (present[:-1] & present[1:]).long()  # runs of consecutive tables
    j = torch.floor(pts.x).long()
    i = torch.floor(pts.y).long()
    ok = (i >= 0) & (i < height) & (j >= 0) & (j < width)
    if bool(ok.any()):
        lin = i[ok] * width + j[ok]
        z = pts.depth[ok].double()
        zmin = torch.full((height * width,), math.inf, dtype=torch.float64, device=dev)
        zmin.scatter_reduce_(0, lin, z, reduce="amin")
        is_front = z == zmin[lin]
        sid = torch.full((height * width,), -(2**31), dtype=torch.int64, device=dev)
        sid.scatter_reduce_(0, lin[is_front], pts.surface_id[ok][is_front].long(), reduce="amax")
        kf = torch.full((height * width,), -1, dtype=torch.int64, device=dev)
        kf.scatter_reduce_(0, lin[is_front], k0[ok][is_front], reduce="amax")
        rf = torch.full((height * width,), math.nan, dtype=torch.float64, device=dev)
        hit = kf >= 0
        rf[hit] = radii.to(dev)[kf[hit]]
        zmin, sid, kf, rf = (v.view(height, width) for v in (zmin, sid, kf, rf))
        diff = torch.zeros(K + 2, dtype=torch.int64, device=dev)
        for sl_a, sl_b in (
            ((slice(None), slice(0, -1)), (slice(None), slice(1, None))),
            ((slice(0, -1), slice(None)), (slice(1, None), slice(None))),
        ):
            ka, kb = kf[sl_a], kf[sl_b]
            both = (ka >= 0) & (kb >= 0) & (ka != kb)
            same_blur = (rf[sl_a] - rf[sl_b]).abs() <= SAME_BLUR_PX
            za, zb = zmin[sl_a], zmin[sl_b]
            same_surface = (sid[sl_a] == sid[sl_b]) & (
                (za - zb).abs() <= SAME_SURFACE_DEPTH * torch.maximum(za, zb)
            )
            joined = both & (same_blur | same_surface)
            lo = torch.minimum(ka, kb)[joined]
            hi = torch.maximum(ka, kb)[joined]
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


def erode(mask: torch.Tensor, r: int) -> torch.Tensor:
    """Erosion of a (H, W) bool mask by a (2r+1) square (outside the mask counts as uncovered)."""
    return ~dilate(~mask, r) if r > 0 else mask.clone()


def dilate(mask: torch.Tensor, r: int) -> torch.Tensor:
    """Dilation of a (H, W) bool mask by a (2r+1) square, separably."""
    f = mask.float()[None, None]
    f = F.max_pool2d(f, (1, 2 * r + 1), stride=1, padding=(0, r))
    f = F.max_pool2d(f, (2 * r + 1, 1), stride=1, padding=(r, 0))
    return f[0, 0] > 0


def push_pull(num: torch.Tensor, den: torch.Tensor) -> torch.Tensor:
    """``num / den`` (C, H, W), filled where ``den`` is 0 from coarser and coarser averages (push-pull).

    ``den`` is (C, H, W), one denominator per channel (a chromatic bank's differ), or (H, W).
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

    ``rgb`` (3, s H, s W) premultiplied, ``alpha`` and ``valid`` (s H, s W): the values on the ``s``-times
    raster and which squares a sample reaches. Premultiplied colour and alpha average as they are (a
    square no sample reaches is empty film: 0). Returns ``(rgb (3, H, W), alpha (H, W))``.
    """
    del valid
    rgb = F.avg_pool2d(rgb[None], s)[0]
    alpha = F.avg_pool2d(alpha[None, None], s)[0, 0]
    return rgb, alpha
