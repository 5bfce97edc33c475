"""The focus processor (P&C 1981, §3.2): samples + camera -> a focused image with depth of field.

:class:`FocusProcessor` composes the parts and holds no maths of its own:

1. samples are mapped onto the output raster (and, with ``film="paper"``, magnified by ``V_U / F`` about
   the optical axis: the film sits at the focused image distance, so the frame breathes with focus);
2. moving samples are stretched along their paths over the camera's shutter (:mod:`.motion`);
3. the PSF tables (:mod:`.psf_bank`, eqs. (13), (21)) are built for the lens, film convention and depth range;
4. the tables are accumulated with eq. (20) (:mod:`.splat`), at ``subpixel`` x the output resolution when
   asked (the paper's 2 x 2 evaluation of eq. (20) per pixel, averaged);
5. the accumulation is resolved: ``mode="paper"`` divides eq. (20)'s numerators by its denominator over
   all samples; ``mode="layered"`` resolves depth slabs separately and composites them front to back with
   their coverage.

Outputs: scene-linear RGB and an alpha (coverage) channel; pixels no sample reaches are exact zeros.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from cinelens._heap import retain_freed_memory, reuse_freed_memory
from cinelens.camera import Camera, Filmback, Lens
from cinelens.errors import LensError, OptionError, SampleError
from cinelens.focus import motion as _motion
from cinelens.focus import splat as _splat
from cinelens.optics.thin_lens import DEFAULT_FILM, FILMS, Film

#: Compositing modes: eq. (20) over all samples, or depth slabs composited front to back.
MODES = ("paper", "layered")
#: The default compositing mode of shots and ``cinelens focus`` (see docs/validation.md for the scores).
DEFAULT_MODE = "layered"


@dataclass(frozen=True)
class FocusOptions:
    """How the focus processor renders.

    Attributes
    ----------
    mode : {"layered", "paper"}
        ``"paper"``: eq. (20)'s normalised sum over all samples. ``"layered"``: samples grouped into depth
        slabs (runs of depth tables separated by depths no sample has); each slab resolved with eq. (20),
        the slabs composited front to back with their coverage.
    film : {"fixed-fov", "paper"}
        ``"fixed-fov"``: film at the focal length, CoC ``(F/n) F |1/U - 1/z|`` (USD, pbrt, Mitsuba,
        Cycles). ``"paper"``: film at the focused image distance, eq. (8), ``U/(U-F)`` times larger.
    depth_attenuation : bool
        Multiply each weight by the 1/z^2 of eq. (20) (``--no-depth-attenuation`` turns it off).
    normalise : bool
        Divide by eq. (20)'s denominator. Off: the plain sum of ``weight x PSF x intensity`` (scaled by
        ``(U/z)^2`` when attenuating), i.e. an energy-conserving splat, premultiplied by coverage.
    subpixel : int
        Evaluate eq. (20) on ``subpixel x subpixel`` squares per pixel and average them (the paper: 2).
    psf : str
        PSF model of the tables ("lommel", "disk", "gaussian", ...).
    offsets : int
        Sub-pixel offsets per axis of the tables (2: the paper's corner, centre and edge midpoints).
    motion_blur : bool
        Stretch moving samples along their paths over the shutter.
    motion_step_px : float
        Largest spacing of the points along a path, px of the output raster.
    breathing : bool
        With ``film="paper"``, magnify the image by ``V_U / F`` about the optical axis (what a film at the
        image distance records). Off: keep the samples where the tracer put them (the paper's figures).
    method : {"auto", "direct", "fft"}
        Convolution method of the accumulation.
    tile_px : int
        Tiles of the convolutions are at most ``tile_px**2`` output px, of any shape (memory bound).
    psf_floor : float
        Table entries below this fraction of their peak are dropped and the table rescaled to keep its sum
        (the paper keeps only the CoC itself: "the table entries outside of the circle of confusion are
        filled with zeros"; the Lommel tails beyond reach ~100 px at 1e-12 of the peak).
    psf_options : dict
        Passed on to ``build_psf_bank`` (``wavelength_nm``, ``chromatic``, ``spacing``, ``max_step_px``,
        ``uniform_step_mm``).
    cache_dir : str or None
        Where ``build_psf_bank`` caches tables.
    hole_fill : bool
        ``mode="layered"``: behind a nearer slab, where a farther slab's own samples come within the nearer
        slabs' CoC radius, treat the farther slab as continuing (opaque, its colour filled from its nearest
        samples), so a blurred foreground's fringe shows what is behind it instead of its own colour.
    keep_memory : bool
        On CPU, keep freed memory in the process heap for the next frame instead of handing it back to the
        kernel and page-faulting it in again (:mod:`cinelens._heap`; the process keeps its peak heap, which
        ``cinelens._heap.release_memory()`` returns). Off: kept only while a frame is processed.
    threads : int or None
        torch CPU threads while processing (restored afterwards); None leaves torch's setting. The default
        is 1: on a busy machine torch's intra-op threads wait on each other (measured on the shared 2-core
        machine, 512^2 paper frame: 1.3-3.8 s with 1 thread, 3.4-17.7 s with 2); farms run one frame per
        worker anyway.
    """

    mode: str = DEFAULT_MODE
    film: Film = DEFAULT_FILM
    depth_attenuation: bool = True
    normalise: bool = True
    subpixel: int = 1
    psf: str = "lommel"
    offsets: int = 2
    motion_blur: bool = True
    motion_step_px: float = 1.0
    breathing: bool = True
    method: str = "auto"
    tile_px: int = 1024
    psf_floor: float = _splat.PSF_FLOOR
    psf_options: dict = field(default_factory=dict)
    cache_dir: str | None = None
    threads: int | None = 1
    hole_fill: bool = True
    keep_memory: bool = True

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise OptionError("--mode", self.mode, "one of " + ", ".join(MODES))
        if self.film not in FILMS:
            raise OptionError("--film", self.film, "one of " + ", ".join(FILMS))
        if int(self.subpixel) != self.subpixel or not 1 <= int(self.subpixel) <= 8:
            raise OptionError("--subpixel", self.subpixel, "an integer 1..8")
        if int(self.offsets) != self.offsets or not 1 <= int(self.offsets) <= 16:
            raise OptionError("--offsets", self.offsets, "an integer 1..16")
        if not (math.isfinite(self.motion_step_px) and self.motion_step_px > 0):
            raise OptionError("--motion-step", self.motion_step_px, "a step > 0 px")
        if self.method not in _splat.METHODS:
            raise OptionError("--method", self.method, "one of " + ", ".join(_splat.METHODS))
        if self.threads is not None and int(self.threads) < 1:
            raise OptionError("--threads", self.threads, "a thread count >= 1")
        if not 0 <= self.psf_floor < 1:
            raise OptionError("--psf-floor", self.psf_floor, "a fraction in [0, 1)")
        if int(self.tile_px) < 16:
            raise OptionError("--tile", self.tile_px, "a tile of at least 16 px")


@dataclass
class FocusResult:
    """What the focus processor returns.

    Attributes
    ----------
    rgb : torch.Tensor, (1, 3, H, W) float32, scene-linear (not premultiplied when normalised)
    alpha : torch.Tensor, (1, 1, H, W) float32, coverage in [0, 1]
    metadata : dict
        Lens, film, mode and PSF values (JSON-serialisable), for the EXR header.
    bank : PsfBank
        The tables used.
    """

    rgb: torch.Tensor
    alpha: torch.Tensor
    metadata: dict[str, Any]
    bank: Any = None

    @property
    def image(self) -> torch.Tensor:
        """RGBA, (1, 4, H, W) float32."""
        return torch.cat([self.rgb, self.alpha], dim=1)


def _build_bank(lens, filmback, dmin, dmax, opts: FocusOptions, device):
    from cinelens.focus.psf_bank import build_psf_bank

    return build_psf_bank(
        lens,
        filmback,
        dmin,
        dmax,
        model=opts.psf,
        film=opts.film,
        offsets=int(opts.offsets),
        device=device,
        cache_dir=opts.cache_dir,
        **dict(opts.psf_options),
    )


class FocusProcessor:
    """The focus processor: ``FocusProcessor(options)(samples, camera) -> FocusResult``.

    Parameters
    ----------
    options : FocusOptions, optional
    bank : PsfBank, optional
        Use these tables instead of building them (they must match the lens, film and raster).
    bank_builder : callable, optional
        ``(lens, filmback, depth_min_mm, depth_max_mm, options, device) -> PsfBank``; defaults to
        :func:`cinelens.focus.psf_bank.build_psf_bank`.
    **overrides
        Fields of :class:`FocusOptions`, e.g. ``FocusProcessor(mode="paper", subpixel=2)``.
    """

    def __init__(self, options: FocusOptions | None = None, *, bank=None, bank_builder=None, **overrides):
        self.options = replace(options or FocusOptions(), **overrides)
        self.bank = bank
        self.bank_builder = bank_builder or _build_bank

    def __call__(self, samples, camera: Camera, *, lens: Lens | None = None) -> FocusResult:
        """Render ``samples`` (a SampleBuffer) through ``camera``'s lens (or ``lens``) onto its filmback."""
        threads = self.options.threads
        if samples.device.type != "cpu":
            return self._process(samples, camera, lens)
        before = torch.get_num_threads()
        if threads is not None:
            torch.set_num_threads(int(threads))
        try:
            if self.options.keep_memory:  # the next frame reuses this one's memory (see cinelens._heap)
                retain_freed_memory()
            with reuse_freed_memory():  # no page faults for every large temporary
                return self._process(samples, camera, lens)
        finally:
            torch.set_num_threads(before)

    def _process(self, samples, camera: Camera, lens: Lens | None) -> FocusResult:
        opts = self.options
        samples.validate("samples")
        lens = lens or camera.lens
        fb = camera.filmback
        H, W = int(fb.height_px), int(fb.width_px)
        s = int(opts.subpixel)
        dev = samples.device
        sx, sy = W / samples.width_px, H / samples.height_px
        m = lens.film_magnification(opts.film) if opts.breathing else 1.0
        breathe = m != 1.0
        if sx == 1 and sy == 1 and s == 1 and not breathe:
            x, y = samples.film_xy[:, 0], samples.film_xy[:, 1]  # as they are (the lattice snaps in float64)
        else:
            x = samples.film_xy[:, 0].double().mul_(sx)
            y = samples.film_xy[:, 1].double().mul_(sy)
        shutter_cam = (camera.shutter.open, camera.shutter.close) if opts.motion_blur else (0.0, 0.0)
        if shutter_cam[1] > shutter_cam[0]:
            mv = samples.motion.double() * torch.tensor([sx, sy], dtype=torch.float64, device=dev)
        else:  # no exposure interval: the paths are not used
            mv = samples.motion
        if breathe:
            # Film at V_U instead of F: the image is V_U / F larger about the optical axis.
            cx, cy = fb.film_to_raster(0.0, 0.0)
            x, y, mv = x.sub_(cx).mul_(m).add_(cx), y.sub_(cy).mul_(m).add_(cy), mv * m
            area = m * m  # each sample now stands for m^2 times the film area
        else:
            area = 1.0
        if s > 1:
            x, y, mv = x.mul_(s), y.mul_(s), mv * s
        fb_s = Filmback(fb.width_mm, fb.height_mm, W * s, H * s, fb.offset_x_mm, fb.offset_y_mm)
        F_mm = lens.focal_length_mm
        depths = [samples.depth, samples.depth_open, samples.depth_close]
        for name, d in zip(("depth", "depth_open", "depth_close"), depths, strict=True):
            if len(d) == 0 or float(d.min()) > F_mm:
                continue
            bad = d <= F_mm
            if bool(bad.any()):
                k = int(torch.nonzero(bad)[0])
                raise LensError(
                    f"samples: {int(bad.sum())} of {len(samples)} samples have {name!r} inside the "
                    f"focal length {F_mm} mm (first: sample {k} at x={float(samples.film_xy[k, 0]):.1f}, "
                    f"y={float(samples.film_xy[k, 1]):.1f} px, {float(d[k]):.4g} mm)"
                )
        if len(samples) == 0:
            raise SampleError("samples: the buffer is empty")
        dmin = float(min(float(d.min()) for d in depths))
        dmax = float(max(float(d.max()) for d in depths))
        bank = self.bank
        if bank is None:
            bank = self.bank_builder(lens, fb_s, dmin, max(dmax, dmin * (1 + 1e-9)), opts, dev)
        radius_fn = _radius_fn(bank)
        px, py, rgb, z, w, _ = _motion.expand_paths(
            x,
            y,
            samples.rgb,
            samples.depth,
            samples.weight,
            mv,
            samples.depth_open,
            samples.depth_close,
            shutter_buffer=samples.shutter,
            shutter_camera=shutter_cam,
            step_px=opts.motion_step_px * s,
            radius_px_fn=radius_fn,
            with_source=False,
        )
        # Sample weights are film areas in output px^2; on the s-times raster they cover s^2 as much.
        if s * s * area != 1.0:
            w = w * (s * s * area)
        z_ref = float(lens.focus_distance_mm) if not lens.is_pinhole else dmin
        rgb_out, alpha, valid = resolve(px, py, rgb, z, w, bank, H * s, W * s, opts, z_ref)
        if s > 1:
            # The paper's sub-pixel evaluation of eq. (20): the average of the s x s squares' values. A square
            # that no sample reaches has no value (eq. (20) is 0/0 there) and is left out of the average.
            v = valid.to(rgb_out.dtype)[None, None]
            n_valid = F.avg_pool2d(v, s)[0]
            total = F.avg_pool2d(rgb_out[None] * v, s)[0]
            rgb_out = _ratio(total, n_valid.expand_as(total))
            alpha = F.avg_pool2d(alpha[None, None], s)[0, 0]
        meta = {
            "focal_length_mm": float(lens.focal_length_mm),
            "f_number": float(lens.f_number),
            "focus_distance_mm": float(lens.focus_distance_mm),
            "film": opts.film,
            "mode": opts.mode,
            "psf": getattr(bank, "model", opts.psf),
            "depth_attenuation": bool(opts.depth_attenuation),
            "normalise": bool(opts.normalise),
            "subpixel": s,
            "offsets": len(bank.offsets),
            "psf_tables": len(bank.tables),
            "shutter": list(shutter_cam),
            "motion_blur": bool(opts.motion_blur),
            "breathing": bool(opts.breathing and opts.film == "paper"),
            "gate_mm": [float(fb.width_mm), float(fb.height_mm)],
            "samples": len(samples),
            "alpha_premultiplied": not opts.normalise,
        }
        return FocusResult(rgb_out[None].float(), alpha[None, None].float(), meta, bank)

    def options_dict(self) -> dict:
        return asdict(self.options)


def _radius_fn(bank):
    d = bank.depths_mm.double().cpu().numpy()
    r = bank.coc_radius_px.double().cpu().numpy()

    def fn(depth):
        return torch.as_tensor(
            np.interp(depth.double().cpu().numpy(), d, r), dtype=torch.float64, device=depth.device
        )

    return fn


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


def _ratio(num, den):
    safe = torch.where(den > 0, den, torch.ones_like(den))
    return torch.where(den > 0, num / safe, torch.zeros_like(num))


def resolve(x, y, rgb, z, w, bank, height, width, opts: FocusOptions, z_ref: float):
    """Accumulate and resolve into (rgb (3, H, W), alpha (H, W), reached (H, W) bool) with the chosen mode."""
    if opts.mode == "paper":
        num, den, cov = split(accumulate(x, y, rgb, z, w, bank, height, width, opts, z_ref))
        rgb_out = _ratio(num, den) if opts.normalise else num  # P&C 1981, eq. (20)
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
        colour = _ratio(num, den)  # eq. (20) within the slab
        own = _footprint(x[m], y[m], height, width)
        if opts.hole_fill and bool(front.any()):
            # Behind a nearer slab's blurred fringe this slab was never sampled (first hits only): where its
            # own samples come within the nearer slabs' CoC radius, assume it continues, opaque, with the
            # colour of its nearest samples (a push-pull fill).
            hidden = front & _dilate(own, int(math.ceil(r_front)) + 1) & (a < 1)
            if bool(hidden.any()):
                colour = torch.where(den > 0, colour, _push_pull(num, den))
                a = torch.where(hidden, torch.ones_like(a), a)
        out += trans * a * colour  # front-to-back "over"
        alpha += trans * a
        trans = trans * (1.0 - a)
        front |= own
        r_front = max(r_front, float(radii[lo : min(hi + 2, len(radii))].max()))
    alpha = alpha.clamp_(0.0, 1.0)
    if opts.normalise:
        out = _ratio(out, alpha.expand(3, -1, -1))
    return out, alpha, alpha > 0


def _footprint(x, y, height: int, width: int) -> torch.Tensor:
    """Pixels holding at least one of the points (their pin-hole footprint), (H, W) bool."""
    j, i = torch.floor(x).long(), torch.floor(y).long()
    ok = (i >= 0) & (i < height) & (j >= 0) & (j < width)
    m = torch.zeros(height * width, dtype=torch.bool, device=x.device)
    m[i[ok] * width + j[ok]] = True
    return m.view(height, width)


def _dilate(mask: torch.Tensor, r: int) -> torch.Tensor:
    """Dilation of a (H, W) bool mask by a (2r+1) square, separably."""
    f = mask.float()[None, None]
    f = F.max_pool2d(f, (1, 2 * r + 1), stride=1, padding=(0, r))
    f = F.max_pool2d(f, (2 * r + 1, 1), stride=1, padding=(r, 0))
    return f[0, 0] > 0


def _push_pull(num: torch.Tensor, den: torch.Tensor) -> torch.Tensor:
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
    fill = _ratio(n, d)
    for n, d in reversed(levels[:-1]):
        up = F.interpolate(fill[None], size=d.shape[-2:], mode="bilinear", align_corners=False)[0]
        fill = torch.where(d > 0, _ratio(n, d), up)
    return fill


def samples_from_image(
    rgb,
    depth_mm,
    *,
    motion_px=None,
    source: str = "image",
    depth_channel: str = "Z",
    focal_length_mm: float | None = None,
    device="cpu",
):
    """A SampleBuffer from a flat image: one sample at the centre of each pixel (any renderer's beauty + Z).

    Parameters
    ----------
    rgb : array, (H, W, 3) scene-linear
    depth_mm : array, (H, W), mm (already converted from the file's units)
    motion_px : array, (H, W, 2), optional
        Film displacement over the shutter interval, px, +y down; the path is centred on the pixel
        (buffer shutter (-0.5, 0.5) frames), as renderers' vector passes are.
    source, depth_channel : str
        Named in error messages (file name, channel).
    focal_length_mm : float, optional
        Depths inside it are an error.

    Raises
    ------
    SampleError
        NaN/inf or non-positive depths, NaN/inf colours or motion: how many pixels and the first one.
    LensError
        Depths inside the focal length.
    """
    from cinelens.samples.buffer import SampleBuffer

    rgb = np.asarray(rgb, dtype=np.float32)
    z = np.asarray(depth_mm, dtype=np.float64)
    h, w = z.shape

    def where(mask, what, cls=SampleError):
        ys, xs = np.nonzero(mask)
        raise cls(
            f"{source}: {int(mask.sum())} of {h * w} pixels have {what} (first at x={int(xs[0])}, "
            f"y={int(ys[0])})"
        )

    bad = ~np.isfinite(z)
    if bad.any():
        where(bad, f"NaN or infinite depth in channel {depth_channel!r}")
    if (z <= 0).any():
        where(z <= 0, f"negative or zero depth in channel {depth_channel!r}")
    if focal_length_mm is not None and (z <= focal_length_mm).any():
        where(
            z <= focal_length_mm,
            f"a depth inside the focal length {focal_length_mm:g} mm in channel {depth_channel!r}",
            LensError,
        )
    if not np.isfinite(rgb).all():
        where(~np.isfinite(rgb).all(axis=-1), "NaN or infinite colour values")
    ys, xs = np.meshgrid(np.arange(h) + 0.5, np.arange(w) + 0.5, indexing="ij")
    xy = torch.tensor(np.stack([xs.ravel(), ys.ravel()], 1), dtype=torch.float32, device=device)
    mv = None
    if motion_px is not None:
        m = np.asarray(motion_px, dtype=np.float32).reshape(-1, 2)
        if not np.isfinite(m).all():
            where(~np.isfinite(m).all(axis=-1).reshape(h, w), "NaN or infinite motion vectors")
        mv = torch.tensor(m, device=device)
    n = h * w
    return SampleBuffer(
        film_xy=xy,
        rgb=torch.tensor(rgb.reshape(-1, 3), device=device),
        depth=torch.tensor(z.ravel(), dtype=torch.float32, device=device),
        surface_id=torch.zeros(n, dtype=torch.int32, device=device),
        width_px=w,
        height_px=h,
        motion=mv,
        shutter=(-0.5, 0.5) if mv is not None else (0.0, 0.0),
        metadata={"source": source},
    )
