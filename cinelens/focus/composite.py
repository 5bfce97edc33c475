"""Resolving an accumulation into an image: eq. (20)'s ratio, or layers composited front to back.

Images leave here premultiplied: ``(3, H, W)`` colour premultiplied by the ``(H, W)`` alpha.

The compositing modes are registered in :data:`COMPOSITES` (:func:`register_composite`), each a function
``(points, banks, height, width, options, z_ref_mm, layers) -> [Resolved, ...]`` (one per bank);
:func:`resolve` runs the one the options name:

``"paper"`` is eq. (20) over all samples: colour and alpha are the ratios of their sums to eq. (20)'s
denominator over every sample, transparent ones (rays that hit nothing) included; so alpha is exactly 1
wherever only opaque samples reach, and a blurred object over empty film has a fractional fringe.

``"layered"`` groups the samples into depth layers (:mod:`.layers`), resolves each with eq. (20) and
composites them front to back with their coverage (:func:`over`). Behind a nearer layer a farther one was
never sampled (first hits only): each layer is continued under the pin-hole coverage of the nearer layers,
within reach of both layers' blur, with extra samples whose colour and depth are pushed and pulled in from
the layer's own (:mod:`.layer_film`, :mod:`.fill`); they are blurred with the layer. So a blurred
foreground's fringe shows (a guess of) what is behind it, and a blurred background keeps its full coverage
up to a sharp foreground's silhouette. A layer's alpha is eq. (20) for the opacities, with transparent
samples standing for the film around the layer that nothing of it covers (its complement): exactly 1 inside
the layer whatever the sum of its unequal CoCs, falling across its silhouette over the width of its blur.
All of this works on the frame grown by the largest blur radius, so the overscan margin counts, each layer
on its own window of it (:mod:`.window`).

``"sectors"`` is ``"layered"`` through each of a lens's sector banks (stacked as the channels of one:
:func:`cinelens.focus.aperture_sectors.stacked_sectors`), averaged: occlusion follows where a ray crosses
the lens. ``"layered"`` with ``aperture_sectors="auto"`` adds the sectors only where a blurred layer lies
over another blurred one (:class:`_Sectors`, :mod:`.sector_region`).

:func:`average_squares` is the paper's sub-pixel evaluation: eq. (20) on ``s x s`` squares per pixel,
averaged.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, replace

import torch
import torch.nn.functional as F

from cinelens.budget import BudgetError, check_memory
from cinelens.errors import OptionError
from cinelens.focus.aperture_sectors import (
    SECTOR_BYTES_PER_PX,
    SECTORS_BYTES_PER_PX,
    sectors_mean,
    stacked_sectors,
    unstack,
)
from cinelens.focus.convolution import coarse_factor
from cinelens.focus.execution import policy_for
from cinelens.focus.fill import push_pull, ratio, window_fill
from cinelens.focus.layer_film import add_cells, complement, continuation
from cinelens.focus.layers import behind_nearer_layers, layer_ranges, layer_rows, seen_behind
from cinelens.focus.options import FocusOptions
from cinelens.focus.pinhole import pinhole
from cinelens.focus.points import Points
from cinelens.focus.sector_region import (
    AUTO_SECTORS,
    BLUR_PX,
    SectorRegion,
    layer_cells,
    overlap_cells,
    region_of,
)
from cinelens.focus.splat import FifthChannel, SplatOptions, splat
from cinelens.focus.tables import phase_tables
from cinelens.focus.window import Window, WorkingGrid

#: Layer alphas below this are taken for rounding noise (where only transparent samples reach, the FFTs give
#: exact zeros: :func:`~.convolution.fft_tile`'s light occupancy).
ALPHA_NOISE = 1e-7


class SectorWarning(UserWarning):
    """The automatic aperture sectors were left out of a frame (their memory is over the budget)."""


#: A resolved image: premultiplied rgb (3, H, W), alpha (H, W), and which pixels a sample reaches (H, W).
Resolved = tuple[torch.Tensor, torch.Tensor, torch.Tensor]

#: The compositing modes: name -> ``(points, banks, height, width, options, z_ref_mm, layers) ->
#: [Resolved, ...]``, one per bank.
COMPOSITES: dict[str, Callable] = {}


def register_composite(name: str, composite: Callable) -> None:
    """Add (or replace) a compositing mode in :data:`COMPOSITES` under ``name``."""
    if not callable(composite):
        raise OptionError("composite", composite, "a function (points, banks, height, width, ...) -> images")
    COMPOSITES[name] = composite


def splat_options(opts: FocusOptions, z_ref: float, fifth=FifthChannel.DENOMINATOR) -> SplatOptions:
    """The splat's options from the focus options (the composite divides by eq. (20)'s denominator)."""
    return SplatOptions(
        fifth=fifth,
        attenuation=opts.depth_attenuation,
        z_ref_mm=z_ref,
        method=opts.method,
        tile_px=int(opts.tile_px),
        floor=float(opts.psf_floor),
        coarse=bool(opts.coarse),
    )


def composite_input(pts: Points, banks: list, height: int, width: int, opts: FocusOptions):
    """What :func:`resolve` takes for ``pts`` with these options: the layered composites' plan of them
    (:func:`plan_layers`, through ``banks[0]``; its own table of the points, so that a caller who rebinds
    its points to it lets the first table go), else the points themselves."""
    if COMPOSITES.get(_mode(opts)) not in (layered, sectors):  # (a registered composite takes points)
        return pts
    plan = plan_layers(pts, banks[0], height, width, opts)
    return pts if plan is None else plan


def _mode(opts: FocusOptions) -> str:
    return "sectors" if opts.sector_count > 1 else opts.mode


def resolve(
    pts: Points | LayerPlan,
    banks: list,
    height: int,
    width: int,
    opts: FocusOptions,
    z_ref: float,
    layers=None,
) -> Resolved:
    """Accumulate and resolve through the options' mode (``"sectors"`` with several aperture sectors:
    ``banks`` are then the lens's sector banks, else one bank): ``(rgb (3, H, W), alpha (H, W), reached
    (H, W) bool)``.

    ``layers``: a list that ``"layered"`` appends each layer's own image to, front to back (see
    :func:`layered`); None (the default) keeps none."""
    images = COMPOSITES[_mode(opts)](pts, banks, height, width, opts, z_ref, layers)
    if len(images) == 1:
        return images[0]
    rgb = torch.stack([c for c, _, _ in images]).mean(dim=0)
    alpha = torch.stack([a for _, a, _ in images]).mean(dim=0)
    reached = torch.stack([v for _, _, v in images]).any(dim=0)
    return rgb, alpha, reached


def paper(pts: Points, banks: list, height: int, width: int, opts: FocusOptions, z_ref: float, layers=None):
    """Eq. (20) over all samples through the one bank: ``[(rgb, alpha, reached)]``."""
    acc = splat(pts, banks[0], height, width, splat_options(opts, z_ref))
    num, opaque, den = _channels(acc)
    if opts.normalise:  # P&C 1981, eq. (20), colour and alpha alike
        rgb = ratio(num, den)
        # (a chromatic bank's channels reach different pixels: alpha is their mean where they reach)
        reached = (den > 0).sum(dim=0).clamp_(min=1)
        alpha = (ratio(opaque, den).sum(dim=0) / reached).clamp_(0.0, 1.0)
    else:  # the plain energy splat
        rgb = num
        alpha = opaque.mean(dim=0).clamp(0.0, 1.0)
    return [(rgb, alpha, den[0] > 0)]


def sectors(pts: Points, banks: list, height: int, width: int, opts: FocusOptions, z_ref: float, layers=None):
    """:func:`layered` through ``banks[0]``, the lens's sector banks stacked as channels
    (:func:`cinelens.focus.aperture_sectors.stacked_sectors`: the same depths, tables split by where their
    light crosses the lens): one image per sector, which :func:`resolve` averages. The layers, their
    windows, fills, continuations and complements depend on the depths only and are made once; each layer
    is splatted once for every sector, and each sector composites its own."""
    if layers is not None:
        raise OptionError("--deep-out", "a deep output", "one aperture sector (its layers are per sector)")
    return layered(pts, banks, height, width, opts, z_ref)


def _channels(acc: torch.Tensor):
    """Each colour's numerator through its own PSF channel, (3, H, W), and the (3, H, W) planes of base
    channels 3 and 4 through the same PSF channels (a mono bank has one PSF channel)."""
    C = acc.shape[1]
    if C == 1:
        return acc[0:3, 0], acc[3, 0].expand(3, *acc.shape[-2:]), acc[4, 0].expand(3, *acc.shape[-2:])
    k = torch.arange(3, device=acc.device)
    return acc[k, k], acc[3, 0:3], acc[4, 0:3]


@dataclass
class Canvas:
    """The front-to-back composite of one bank: premultiplied colour (3, H, W), alpha (H, W) summed as
    ``sum(trans x a)`` (equal to ``1 - trans`` in exact arithmetic, but ``1 - trans`` cancels in float32
    where the coverage is tiny: a = 8e-8 gives 6e-8), and the transmittance ``trans`` (H, W) left."""

    rgb: torch.Tensor
    alpha: torch.Tensor
    trans: torch.Tensor

    @staticmethod
    def empty(height: int, width: int, device) -> Canvas:
        f32 = torch.float32
        return Canvas(
            torch.zeros(3, height, width, dtype=f32, device=device),
            torch.zeros(height, width, dtype=f32, device=device),
            torch.ones(height, width, dtype=f32, device=device),
        )

    def resolved(self) -> Resolved:
        return self.rgb, self.alpha.clamp_(0.0, 1.0), self.alpha > 0


def over(canvas: Canvas, win: Window, colour: torch.Tensor, a: torch.Tensor) -> None:
    """Composite a layer's straight ``colour`` (3, h, w) and alpha ``a`` (h, w), on the part of the frame
    the window's light reaches, under what ``canvas`` holds (front-to-back "over"), in place."""
    t_win = win.on_frame(canvas.trans)
    t_a = t_win * a
    win.on_frame(canvas.rgb).addcmul_(t_a, colour)
    win.on_frame(canvas.alpha).add_(t_a)
    t_win.mul_(1.0 - a)


@dataclass
class LayerPlan:
    """The layered composite's plan for a frame: its points (opaque ones, hidden samples kept only behind
    nearer layers), each point's nearer table ``k0`` (in the order ``order`` that sorts them, None for one
    layer), the layers (inclusive table ranges, front to back), the tables' CoC radii (px), the working
    grid, and per layer where hidden samples show it absent (:func:`~.layers.seen_behind`, or None)."""

    pts: Points
    k0: torch.Tensor
    order: torch.Tensor | None
    ranges: list
    radii: torch.Tensor
    grid: WorkingGrid
    seen: list | None

    def points(self, n: int) -> Points:
        """Layer ``n``'s points: a view of rows of the frame's, gathered where used."""
        lo, hi = self.ranges[n]
        return self.pts if self.order is None else self.pts.view(layer_rows(self.k0, self.order, lo, hi))

    def radius(self, n: int) -> float:
        """Layer ``n``'s largest CoC radius, px (its tables and the next one, which its samples reach)."""
        lo, hi = self.ranges[n]
        return float(self.radii[lo : min(hi + 2, len(self.radii))].max())

    def point_radii_all(self) -> torch.Tensor:
        """The CoC radius (px, float32) of every point, in ``k0``'s order: the larger of its two tables'."""
        r = self.radii.to(device=self.k0.device, dtype=torch.float32)
        k = self.k0.long()
        return torch.maximum(r[k], r[(k + 1).clamp_(max=len(r) - 1)])


def plan_layers(pts: Points, bank, height: int, width: int, opts: FocusOptions) -> LayerPlan | None:
    """The layers of ``pts`` (None where no point is opaque): the layered composite's plan, which
    :func:`layered` takes in place of the points. The plan keeps a table of the points it composites (the
    opaque ones, hidden samples only behind nearer layers); a caller that hands it over instead of its own
    points lets the first table go before the layers are splatted (a 1080p frame's ~26 million motion
    path points are ~2 GB)."""
    if not bool((pts.alpha > 0).all()):
        pts = pts.select(pts.alpha > 0)  # transparent samples cover nothing and add no light
    if len(pts) == 0:
        return None
    step = policy_for(pts.device).chunk_samples
    k0 = torch.cat(  # each point's nearer table (a chunk at a time: the lookup's temporaries are float64)
        [bank.lookup(pts.depth[a : a + step])[0].to(torch.int32) for a in range(0, len(pts), step)]
    )
    radii = bank.coc_radius_px.double().cpu()
    # The working grid: the frame and, around it, as far as any light that reaches the frame comes from.
    grid = WorkingGrid(height, width, int(math.ceil(float(radii.max()))) + 2)
    ranges = layer_ranges(pts, k0, radii, height, width, grid.pad)
    if bool(pts.hidden.any()):
        keep = behind_nearer_layers(pts, k0, ranges, height, width, grid.pad)
        if not bool(keep.all()):
            pts, k0 = pts.select(keep), k0[keep]
    # Layers are ranges of k0: each layer's points are a run of the points ordered by k0 (the order, not a
    # sorted copy of every point: a layer's points are gathered when it is made, and let go after it).
    order = torch.sort(k0, stable=True).indices.to(torch.int32) if len(ranges) > 1 else None
    k0 = k0 if order is None else k0[order]
    seen = seen_behind(pts, k0, order, ranges, height, width, grid.pad) if opts.hole_fill else None
    return LayerPlan(pts, k0, order, ranges, radii, grid, seen)


def _sector_region(plan: LayerPlan, height: int, width: int) -> SectorRegion | None:
    """Where the automatic composite goes through lens sectors: the film points where a blurred layer lies
    over a farther blurred one (:mod:`.sector_region`); None where there are none."""
    L = len(plan.ranges)
    if L < 2 or float(plan.radii.max()) <= BLUR_PX:  # (one layer, or no table blurred: nothing to find)
        return None
    grid, pts = plan.grid, plan.pts
    # Each point's layer and CoC radius, in the points' own order (so their fields are read as they are).
    starts = torch.tensor([lo for lo, _ in plan.ranges], dtype=plan.k0.dtype, device=plan.k0.device)
    lay = torch.bucketize(plan.k0, starts, right=True).sub_(1).to(torch.int32)
    radius = plan.point_radii_all()
    if plan.order is not None:
        lay = torch.empty_like(lay).index_copy_(0, plan.order.long(), lay)
        radius = torch.empty_like(radius).index_copy_(0, plan.order.long(), radius)
    area = pts.weight.to(torch.float32)
    if pts.alpha is not None:
        area = area * pts.alpha
    cov, rad = layer_cells(pts.x, pts.y, area, radius, grid.rows, grid.cols, grid.pad, lay, L)
    return region_of(overlap_cells(list(cov), list(rad)), height, width, grid.pad)


@dataclass(frozen=True)
class _BoxPart:
    """A part of a box's canvas: its rows ``oy0 .. oy1 - 1`` and columns ``ox0 .. ox1 - 1`` (box px)."""

    oy0: int
    oy1: int
    ox0: int
    ox1: int

    def on_frame(self, t: torch.Tensor) -> torch.Tensor:
        return t[..., self.oy0 : self.oy1, self.ox0 : self.ox1]


#: Where a layer's largest CoC radius is ``k`` times this (px, ``k`` > 1), the automatic composite's sector
#: splat convolves its large tables on a grid ``k`` times coarser
#: (:func:`~.convolution.coarse_convolve_table`, ``k`` at most :data:`~.convolution.MAX_COARSE_FACTOR`) and
#: makes only the sectors' correction to the whole lens's composite: both of its terms on that grid (the
#: grid's softening cancels to first order), the frame's light the whole lens's at the frame's resolution. On
#: the paper's scene at 1920 x 1080: 81 dB (f/5.6) and 86 dB (f/2) from the exact sectors' frame, 20-26 % less
#: time (docs/focus.md).
SECTOR_COARSE_PX = 8.0


class _Sectors:
    """The automatic composite's lens sectors over a :class:`SectorRegion`: a canvas per sector on the
    region's box, each layer's points that reach the region splatted through each sector's bank, and one
    more canvas for the same points through the whole lens on the sectors' grid (the correction's base)."""

    def __init__(self, region: SectorRegion, bank, z_focus: float, device, coarse: bool = False):
        self.region = region
        self.coarse = coarse  # some layer's sectors on a coarser grid: the region is corrected, not replaced
        y0, y1, x0, x1 = region.box
        h, w = y1 - y0, x1 - x0
        g = 2 * region.pad  # (the sectors' splat covers the light of the points that reach the box)
        check_memory(
            "aperture sectors",
            f"the composite through {AUTO_SECTORS} lens sectors on {w}x{h} px",
            (SECTORS_BYTES_PER_PX + SECTOR_BYTES_PER_PX * (AUTO_SECTORS - 1)) * (h + g) * (w + g),
        )
        self.bank = stacked_sectors(bank, float(z_focus), AUTO_SECTORS)
        self.canvases = [Canvas.empty(h, w, device) for _ in range(AUTO_SECTORS)]
        # the reaching points through the whole lens, as the sectors make it (only to correct the frame)
        self.whole = Canvas.empty(h, w, device) if coarse else None

    def layer_image(
        self,
        layer: Points,
        extra: list,
        bank,
        win: Window,
        light_px: int,
        options: SplatOptions,
        radius_px: float = 0.0,
    ):
        """Layer ``layer`` (frame px, a view) with its continuation's and complement's points ``extra``
        (window px) through the whole lens, resolved on the part of the frame the window reaches (as
        :func:`_resolve_layer`), and through each sector where their light (at most ``light_px`` from a
        point's pixel: its tables' reach) reaches the region, composited under each sector's canvas.

        The points whose light reaches the region are splatted once through the stacked sector bank (on
        the part of the frame their light reaches: ``light_px`` beyond them); the sectors' mean is their
        accumulation through the whole lens (the thin-lens image is the sum of the sectors'), composited
        under :attr:`whole`. Where the layer's blur (its largest CoC radius ``radius_px``) is large enough
        for the sectors' coarser grid (:data:`SECTOR_COARSE_PX`), every point is splatted through ``bank``
        at the frame's resolution too and the sectors only correct it; otherwise the mean is the reaching
        points' light in the frame, and only the others are splatted through ``bank``."""
        fy, fx = win.origin
        keep, box = self.region.reaching(layer, (0.0, 0.0), light_px)
        keeps = [keep]
        boxes = [box]
        for q in extra:
            k, b = self.region.reaching(q, (fx, fy), light_px)
            keeps.append(k)
            boxes.append(b)
        boxes = [b for b in boxes if b is not None]
        oh, ow = win.reach_shape
        coarse = self.coarse and coarse_factor(radius_px, SECTOR_COARSE_PX) > 1
        rest = [None if coarse else (~k).nonzero().squeeze(1) for k in keeps]
        acc = splat(
            layer.view(rest[0], shift=win.frame_to_reach()),
            bank,
            oh,
            ow,
            options,
            more=[q.view(r, shift=win.window_to_reach()) for q, r in zip(extra, rest[1:], strict=True)],
        )
        if boxes:
            # the part of the window's reach that the reaching points light
            g = int(light_px) + 1
            sy0 = max(min(b[0] for b in boxes) - g, win.oy0)
            sy1 = min(max(b[1] for b in boxes) + g, win.oy1)
            sx0 = max(min(b[2] for b in boxes) - g, win.ox0)
            sx1 = min(max(b[3] for b in boxes) + g, win.ox1)
            if sy0 < sy1 and sx0 < sx1:
                part = (sy0, sy1, sx0, sx1)
                self._sectors(layer, extra, keeps, part, win, None if coarse else acc, options, coarse)
        return _resolve_layer(acc)

    def _sectors(
        self, layer, extra, keeps, part, win: Window, acc, options: SplatOptions, coarse: bool
    ) -> None:
        """The reaching points (``keeps``) splatted through every sector on ``part`` (frame px) of the
        window's reach (large blurs on the coarser grid with ``coarse``), each sector composited under its
        canvas over the region's box, and their mean (the whole lens) under :attr:`whole` and, with an
        ``acc``, added into that whole lens's accumulation."""
        sy0, sy1, sx0, sx1 = part
        fy, fx = win.origin
        own = layer.view(keeps[0].nonzero().squeeze(1), shift=(-sx0, -sy0))
        more = [
            q.view(k.nonzero().squeeze(1), shift=(fx - sx0, fy - sy0))
            for q, k in zip(extra, keeps[1:], strict=True)
        ]
        if coarse:
            options = replace(
                options, coarse_px_per_factor=min(options.coarse_px_per_factor, SECTOR_COARSE_PX)
            )
        sec = splat(own, self.bank, sy1 - sy0, sx1 - sx0, options, more=more)  # (5, n C, h, w)
        mean = sectors_mean(sec, AUTO_SECTORS) if acc is not None else None  # the whole lens's light
        if mean is not None:
            acc[:, :, sy0 - win.oy0 : sy1 - win.oy0, sx0 - win.ox0 : sx1 - win.ox0] += mean
        inside = self.region.reach_of(sy0, sy1, sx0, sx1)
        if inside is None:
            return
        iy0, iy1, ix0, ix1 = inside
        by0, _, bx0, _ = self.region.box
        place = _BoxPart(iy0 - by0, iy1 - by0, ix0 - bx0, ix1 - bx0)
        crop = (slice(None), slice(None), slice(iy0 - sy0, iy1 - sy0), slice(ix0 - sx0, ix1 - sx0))
        sec = sec[crop]  # (a view: splitting its channels still is)
        if self.whole is not None:
            colour, a = _resolve_layer(mean[crop] if mean is not None else sectors_mean(sec, AUTO_SECTORS))
            over(self.whole, place, colour, a)
        del mean
        for p, canvas in zip(unstack(sec, AUTO_SECTORS), self.canvases, strict=True):
            colour, a = _resolve_layer(p)
            over(canvas, place, colour, a)

    def blend(self, image: Resolved) -> Resolved:
        """The one-sector ``image`` with the sectors' correction over the region, feathered, in place: the
        sectors' mean composite less the whole lens's, both as the sectors make it (where no layer's sectors
        are on a coarser grid, the latter is the image itself there and the region takes the sectors'
        mean)."""
        rgb, alpha, reached = image
        y0, y1, x0, x1 = self.region.box
        w = self.region.weight
        mean_rgb, mean_a = self.canvases[0].rgb, self.canvases[0].alpha  # (summed in place: a canvas each)
        for c in self.canvases[1:]:
            mean_rgb += c.rgb
            mean_a += c.alpha
        mean_rgb /= len(self.canvases)
        mean_a /= len(self.canvases)
        part = rgb[:, y0:y1, x0:x1]
        part_a = alpha[y0:y1, x0:x1]
        base_rgb, base_a = (part, part_a) if self.whole is None else (self.whole.rgb, self.whole.alpha)
        part.add_(w * (mean_rgb - base_rgb)).clamp_(min=0.0)
        part_a.add_(w * (mean_a - base_a)).clamp_(0.0, 1.0)
        return rgb, alpha, reached


def layered(
    pts: Points | LayerPlan,
    banks: list,
    height: int,
    width: int,
    opts: FocusOptions,
    z_ref: float,
    layers=None,
):
    """The layered composite of ``pts`` (or of their :func:`plan_layers` plan, made through ``banks[0]``)
    through ``banks[0]``, a list of ``(rgb, alpha, reached)``: one, or one per
    lens sector where the options ask for ``n > 1`` sectors (the bank then holds the sectors' tables as
    channels: :func:`~cinelens.focus.aperture_sectors.stacked_sectors`; each layer is splatted once for all
    of them). The layers and the points each is splatted with (its own, its continuation's and
    complement's) depend on the depths only and are made once.

    With a list ``layers`` (one bank), each layer's own image is appended to it, front to back:
    ``(rgba (4, H, W) float32, premultiplied by its alpha a, depth (H, W) mm)``, the depth the layer's
    pin-hole mean ``sum w a z / sum w a`` pushed and pulled out to every pixel (:func:`push_pull`), so that
    ``sum_k trans_k rgba_k`` with ``trans_k = prod_{j<k} (1 - a_j)`` is the composite."""
    bank = banks[0]
    stacked = opts.sector_count  # > 1: the bank holds that many sectors as channels
    plan = pts if isinstance(pts, LayerPlan) else plan_layers(pts, bank, height, width, opts)
    if plan is None:
        return [Canvas.empty(height, width, pts.device).resolved() for _ in range(stacked)]
    pts = plan.pts
    canvases = [Canvas.empty(height, width, pts.device) for _ in range(stacked)]
    tables = phase_tables(bank, float(opts.psf_floor))  # (made as layers use them)
    sectors_auto = None  # the lens sectors where a blurred layer lies over a blurred one
    if opts.aperture_sectors == "auto" and layers is None:
        region = _sector_region(plan, height, width)
        if region is not None:
            try:
                coarse = opts.coarse and any(  # (a frame whose blurs all stay under it: as before)
                    coarse_factor(plan.radius(n), SECTOR_COARSE_PX) > 1 for n in range(len(plan.ranges))
                )
                sectors_auto = _Sectors(region, bank, z_ref, pts.device, coarse)
            except BudgetError as err:  # the frame is still made, through the whole lens: said so
                warnings.warn(
                    SectorWarning(
                        f"aperture sectors: {err.detail}; this frame is composited through the whole lens"
                    ),
                    stacklevel=2,
                )
    front = None  # nearer layers' pin-hole coverage on the working grid (rows, cols)
    r_front = 0.0  # their largest CoC radius, px
    for n in range(len(plan.ranges)):  # front to back
        layer = plan.points(n)
        if len(layer) == 0:
            continue
        lo, hi = plan.ranges[n]
        r_layer = plan.radius(n)
        reach = int(math.ceil(r_front + r_layer)) + 1
        spread = 2 * int(math.ceil(r_layer)) + 1  # (the empty film reaches as far as the layer's own light
        # does, and then its blur again)
        r_light = max(int(t.shape[-1]) // 2 for t in tables[lo : min(hi + 2, len(tables))])
        win = Window.around(layer, plan.grid, reach + spread + 2, r_light)
        if win is None:
            continue
        own, extra, z = _layer_film(plan, n, layer, win, front, reach, spread, opts, layers is not None)
        if front is None:
            front = torch.zeros(plan.grid.rows, plan.grid.cols, dtype=own.dtype, device=own.device)
        win.on_grid(front).add_(own[3])
        r_front = max(r_front, r_layer)
        del own
        # The layer's own points and its continuation's and complement's, on the part of the frame they
        # reach, splatted together (no copy of the layer's own).
        own_pts = layer.view(shift=win.frame_to_reach())
        more = [q.view(shift=win.window_to_reach()) for q in extra]
        oh, ow = win.reach_shape
        if sectors_auto is not None:
            colour, a = sectors_auto.layer_image(
                layer, extra, bank, win, r_light, splat_options(opts, z_ref), r_layer
            )
            over(canvases[0], win, colour, a)
        else:  # one splat for every sector (or the whole lens): the impulses and their transforms made once
            acc = splat(own_pts, bank, oh, ow, splat_options(opts, z_ref), more=more)
            for part, canvas in zip(unstack(acc, stacked), canvases, strict=True):
                colour, a = _resolve_layer(part)
                over(canvas, win, colour, a)
            del acc, part
        del extra, more
        if layers is not None:  # the layer's own image (a deep output), only when asked
            rgba = torch.zeros(4, height, width, dtype=torch.float32, device=pts.device)
            win.on_frame(rgba[:3])[...] = a * colour
            win.on_frame(rgba[3])[...] = a
            layers.append((rgba, z))
    images = [c.resolved() for c in canvases]
    return images if sectors_auto is None else [sectors_auto.blend(images[0])]


def _layer_film(plan: LayerPlan, n: int, layer: Points, win: Window, front, reach, spread, opts, deep: bool):
    """Layer ``n``'s pin-hole image on its window ``own`` (5, h, w), the points of its continuation and
    complement (window px), and with ``deep`` its pin-hole depth pushed out to every pixel of the frame
    (None otherwise)."""
    grid = plan.grid
    own, cells = pinhole(layer.view(shift=win.frame_to_window()), *win.shape, cells=True)
    covered = own[3].clone()
    fill = window_fill(own, reach, grid.rows, grid.cols, win.y0, win.x0)
    parts = []  # the continuation's and complement's points, on the window
    if opts.hole_fill and front is not None:
        seen = None if plan.seen is None or plan.seen[n] is None else win.on_grid(plan.seen[n])
        extra = continuation(plan.pts, own, cells, win.on_grid(front), reach, 0, fill, seen)
        if extra is not None:
            parts.append(extra[0])
            covered += extra[1]
            add_cells(cells, extra[2])
            del extra
    rest = complement(plan.pts, own, covered, cells, spread, 0, fill)
    if rest is not None:
        parts.append(rest)
    del rest, covered, cells, fill  # (the window's maps are done with: free before the splat)
    z = None
    if deep:  # the layer's pin-hole depth pushed out to every pixel of the whole grid, as before the windows
        whole = torch.zeros(5, grid.rows, grid.cols, dtype=own.dtype, device=own.device)
        win.on_grid(whole)[...] = own
        z = grid.frame_part(push_pull(whole[4:5], whole[3]))[0]
        del whole
    return own, parts, z


def _resolve_layer(acc: torch.Tensor):
    """A layer's accumulation (5, C, H, W) as its straight colour (3, H, W) and alpha (H, W)."""
    if acc.shape[1] == 1:  # a mono bank: one opacity and denominator plane for the three colours
        num, opaque, den = acc[0:3, 0], acc[3, 0:1], acc[4, 0:1]
    else:
        num, opaque, den = _channels(acc)
    colour = ratio(num, opaque)  # eq. (20) within the layer: its straight colour
    # The layer's alpha is eq. (20) for the opacities: its own (and continued) samples against the
    # empty film around them (the complement), so the layer's interior is covered exactly 1
    # whatever the sum of its unequal CoCs, and its silhouette is as wide as its blur.
    # Where the opacity is rounding noise (the float32 FFTs': ~1e-7 of a tile's values), the colour, its
    # quotient, is noise too: 0 there, channel by channel.
    a_c = ratio(opaque, den)
    noise = a_c < ALPHA_NOISE
    a_c = a_c.masked_fill_(noise, 0.0)
    colour = colour.masked_fill_(noise, 0.0)
    reached = (den > 0).sum(dim=0).clamp_(min=1)
    return colour, (a_c.sum(dim=0) / reached).clamp_(0.0, 1.0)


def average_squares(rgb: torch.Tensor, alpha: torch.Tensor, s: int):
    """The paper's sub-pixel evaluation of eq. (20): the average of each pixel's ``s x s`` squares.

    ``rgb`` (3, s H, s W) premultiplied, ``alpha`` (s H, s W): the values on the ``s``-times raster.
    Premultiplied colour and alpha average as they are (a square no sample reaches is empty film: 0).
    Returns ``(rgb (3, H, W), alpha (H, W))``.
    """
    rgb = F.avg_pool2d(rgb[None], s)[0]
    alpha = F.avg_pool2d(alpha[None, None], s)[0, 0]
    return rgb, alpha


register_composite("paper", paper)
register_composite("layered", layered)
register_composite("sectors", sectors)
