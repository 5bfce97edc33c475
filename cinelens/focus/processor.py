"""The focus processor (P&C 1981, §3.2): samples + camera -> a focused image with depth of field.

:class:`FocusProcessor` composes the parts:

1. samples are mapped onto the output raster (and, with ``film="paper"``, magnified by ``V_U / F`` about
   the optical axis: the film sits at the focused image distance, so the frame breathes with focus;
   :mod:`.raster`; or, for a flat image, focused on pixels ``V_U / F`` times larger and the image
   magnified at the end, :mod:`.breathing`);
2. moving samples are stretched along their paths over the camera's shutter (:mod:`.motion`);
3. the PSF tables (:mod:`.psf_bank`, :mod:`.psf_models`, eqs. (13), (21)) are built for the lens, film
   convention and depth range;
4. the tables are accumulated with eq. (20) (:mod:`.splat`), at ``subpixel`` x the output resolution when
   asked (the paper's 2 x 2 evaluation of eq. (20) per pixel, averaged);
5. the accumulation is resolved (:mod:`.composite`): ``mode="paper"`` divides eq. (20)'s numerators (and
   the opacities) by its denominator over all samples; ``mode="layered"`` resolves depth layers separately
   and composites them front to back with their coverage.

Every sample's light is spread over its film footprint (:mod:`.splat`), so the coverage of samples that
tile the film is exactly 1. Outputs: premultiplied scene-linear RGB and a true alpha (1 wherever opaque
surfaces cover the film, 0 where the film sees nothing); pixels no sample reaches are exact zeros.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch

from cinelens._heap import retain_freed_memory, reuse_freed_memory
from cinelens.budget import check_memory, format_number
from cinelens.camera import Camera, Lens
from cinelens.errors import LensError, SampleError
from cinelens.focus.aperture_sectors import SECTOR_BYTES_PER_PX, SECTORS_BYTES_PER_PX
from cinelens.focus.breathing import axis_on_raster, magnify_about_axis, prefers_image, working_filmback
from cinelens.focus.composite import average_squares, composite_input, resolve
from cinelens.focus.motion import expand_paths
from cinelens.focus.options import FocusOptions
from cinelens.focus.points import Points
from cinelens.focus.psf_bank import build_psf_bank
from cinelens.focus.raster import raster_positions, subpixel_filmback
from cinelens.samples.coverage import alpha_as_coverage
from cinelens.threads import torch_threads

#: Working memory per pixel of the (sub-pixel) raster: the five accumulation planes per channel, the
#: impulse images of the offsets, the composite's planes, and their temporaries, bytes. An upper estimate
#: from the composite's own growth measured on flat RGB + Z frames (bank on disk, depth ramp 500-5000 mm,
#: 55 mm f/2.8 at 1 m): 164 B/px at 1920x1080, 161 at 3840x2160; paper mode 114.
RASTER_BYTES_PER_PX: int = 200
#: Working memory per sample in the accumulation (its lattice position, table, weights, sort keys), bytes.
SAMPLE_BYTES: int = 64


@dataclass
class FocusResult:
    """What the focus processor returns.

    Attributes
    ----------
    rgb : torch.Tensor, (1, 3, H, W) float32, scene-linear, premultiplied by ``alpha``
    alpha : torch.Tensor, (1, 1, H, W) float32, coverage in [0, 1]
    metadata : dict
        Lens, film, mode and PSF values (JSON-serialisable), for the EXR header.
    bank : PsfBank
        The tables used (in px of the raster they were used on: with the paper film's breathing made as an
        image, pixels ``V_U / F`` times the output's, :mod:`.breathing`).
    layers : list of (torch.Tensor, torch.Tensor), or None
        Only when asked (``layers=True``, ``mode="layered"``): per layer, front to back, its premultiplied
        RGBA (4, H, W) float32 and its depth (H, W) float32 mm, whose front-to-back "over" is ``image``
        (:mod:`cinelens.focus.deep_layers`); None otherwise.
    """

    rgb: torch.Tensor
    alpha: torch.Tensor
    metadata: dict[str, Any]
    bank: Any = None
    layers: list | None = None

    @property
    def image(self) -> torch.Tensor:
        """RGBA, (1, 4, H, W) float32."""
        return torch.cat([self.rgb, self.alpha], dim=1)


def build_bank(lens, filmback, dmin, dmax, opts: FocusOptions, device, **extra):
    """:func:`build_psf_bank` with the options' model, film, offsets, cache and PSF floor (the tables kept
    floored as the splat uses them; ``extra``: its other keywords, e.g. ``sources``, over the options'
    ``psf_options``)."""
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
        **{"floor": float(opts.psf_floor), **dict(opts.psf_options), **extra},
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
        self.bank_builder = bank_builder or build_bank

    def __call__(
        self, samples, camera: Camera, *, lens: Lens | None = None, layers: bool = False
    ) -> FocusResult:
        """Render ``samples`` (a SampleBuffer) through ``camera``'s lens (or ``lens``) onto its filmback;
        with ``layers`` (``mode="layered"``) keep each layer's own image too (:attr:`FocusResult.layers`)."""
        if samples.device.type != "cpu":
            return self._process(samples, camera, lens, layers)
        with torch_threads(self.options.threads):
            if self.options.keep_memory:  # the next frame reuses this one's memory (see cinelens._heap)
                retain_freed_memory()
            with reuse_freed_memory():  # no page faults for every large temporary
                return self._process(samples, camera, lens, layers)

    def _process(self, samples, camera: Camera, lens: Lens | None, layers: bool = False) -> FocusResult:
        opts = self.options
        samples.validate("samples")
        if opts.mode == "paper" and len(samples) and bool((samples.layer > 0).any()):
            # Eq. (20) has no occlusion: only the first surface along each ray (hidden layers are for
            # the layered composite).
            samples = samples.select(samples.layer == 0)
        if opts.mode == "layered":  # a layer's alpha is its coverage: fractional opacity as coverage
            samples = alpha_as_coverage(samples)
        lens = lens or camera.lens
        fb = camera.filmback
        H, W = int(fb.height_px), int(fb.width_px)
        s = int(opts.subpixel)
        shutter_cam = (camera.shutter.open, camera.shutter.close) if opts.motion_blur else (0.0, 0.0)
        check_memory(
            f"raster {W}x{H} at subpixel {s}",
            f"the accumulation of {format_number(len(samples))} samples on {W * s}x{H * s} px",
            accumulation_bytes(H * s, W * s, len(samples), opts.sector_count),
        )
        depths = [samples.depth, samples.depth_open, samples.depth_close]
        _check_depths(samples, depths, lens.focal_length_mm)
        dmin = float(min(float(d.min()) for d in depths))
        dmax = float(max(float(d.max()) for d in depths))
        m = lens.film_magnification(opts.film) if opts.breathing else 1.0
        # The breathing film as the frame on m-times larger pixels, magnified (:mod:`.breathing`).
        magnify = m != 1.0 and opts.breathing_by != "samples" and self.bank is None and not layers
        magnify = magnify and axis_on_raster(fb)
        if magnify and opts.breathing_by == "auto":  # (eq. (20) over all samples: on the output raster)
            magnify = opts.mode == "layered" and prefers_image(samples, fb)
        fb_work = working_filmback(fb, m) if magnify else fb
        bank = self.bank
        if bank is None:
            fb_s = subpixel_filmback(fb_work, s)
            bank = self.bank_builder(lens, fb_s, dmin, max(dmax, dmin * (1 + 1e-9)), opts, samples.device)
        pts = _points(samples, fb, bank, opts, shutter_cam, 1.0 if magnify else m)
        z_ref = float(lens.focus_distance_mm) if not lens.is_pinhole else dmin
        kept = [] if layers and opts.mode == "layered" else None
        banks = [bank]
        if opts.sector_count > 1:
            from cinelens.focus.aperture_sectors import stacked_sectors

            # The thin-lens image is the sum of the images through the parts of the lens: one layered
            # composite per sector (occlusion then holds within a sector), averaged (equal areas).
            banks = [stacked_sectors(bank, float(lens.focus_distance_mm), opts.sector_count)]
        # (rebound: the layered composites keep a table of their own of the points, and this one goes)
        pts = composite_input(pts, banks, H * s, W * s, opts)
        rgb_out, alpha, _ = resolve(pts, banks, H * s, W * s, opts, z_ref, layers=kept)
        if s > 1:
            rgb_out, alpha = average_squares(rgb_out, alpha, s)
            if kept is not None:  # each layer's part of the squares' average (flattens to the average)
                from cinelens.focus.deep_layers import visible_layers

                kept = visible_layers(kept, s)
        if magnify:
            rgba = magnify_about_axis(torch.cat([rgb_out, alpha[None].to(rgb_out.dtype)]), m, fb)
            rgb_out, alpha = rgba[:3], rgba[3].to(alpha.dtype)
        meta = _metadata(lens, fb, bank, opts, shutter_cam, len(samples))
        if meta["breathing"]:  # how it was made (:mod:`.breathing`)
            meta["breathing_by"] = "image" if magnify else "samples"
        return FocusResult(rgb_out[None].float(), alpha[None, None].float(), meta, bank, kept)


def accumulation_bytes(height: int, width: int, samples: int, sectors: int = 1) -> int:
    """The focus stage's working memory for ``samples`` samples on a ``height x width`` px raster through
    ``sectors`` aperture sectors, bytes (what the memory budget holds it to; the bank and motion paths are
    estimated on their own)."""
    per_px = RASTER_BYTES_PER_PX
    if sectors > 1:
        per_px += SECTORS_BYTES_PER_PX + SECTOR_BYTES_PER_PX * (sectors - 1)
    return per_px * height * width + SAMPLE_BYTES * samples


def _reach_box(bank, samples, fb, s: int, area: float) -> tuple[float, float, float, float]:
    """The box (x0, y0, x1, y1) on the ``s``-times raster, px, outside which a path point neither lights nor
    covers a pixel whose light reaches the frame: the raster grown by twice the widest table's half-width
    (a point's light, and the light of the pixels it covers) and its footprint, plus 2 px."""
    reach = max((int(t.shape[-1]) for t in bank.tables), default=1) // 2 + 1
    radii = getattr(bank, "coc_radius_px", None)  # the CoC itself, should a table be stored cropped
    if radii is not None and len(radii):
        reach = max(reach, math.ceil(float(torch.as_tensor(radii).abs().max())) + 2)
    fp = samples.footprint
    foot = float(fp.abs().max()) * s * math.sqrt(area) if fp is not None and fp.numel() else float(s)
    m = 2 * reach + foot + 2.0
    return (-m, -m, fb.width_px * s + m, fb.height_px * s + m)


def _points(samples, fb, bank, opts: FocusOptions, shutter_cam, m: float) -> Points:
    """The points the composite splats: the samples on the (sub-pixel) raster, magnified by ``m`` (the
    film's breathing, or 1), each moving one stretched into points along its path over the camera's shutter
    (:func:`~.motion.expand_paths`), with weights and footprints in px of that raster."""
    s = int(opts.subpixel)
    x, y, mv, area = raster_positions(
        samples, fb, subpixel=s, magnification=m, with_motion=shutter_cam[1] > shutter_cam[0]
    )
    px, py, rgb, z, w, src = expand_paths(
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
        radius_px_fn=_radius_fn(bank),
        with_source=False,
        keep_box=_reach_box(bank, samples, fb, s, area),
    )
    # Sample weights are film areas in output px^2; on the s-times raster they cover s^2 as much.
    if s * s * area != 1.0:
        w = w * (s * s * area)

    def per_point(t):  # a sample's field for each of its path's points
        return t if src is None else t.index_select(0, src)

    # Footprints scale with the raster (sub-pixels, breathing); a path point keeps its sample's.
    fp = per_point(samples.footprint)
    if s * math.sqrt(area) != 1.0:
        fp = fp * (s * math.sqrt(area))
    return Points(
        x=px,
        y=py,
        rgb=rgb,
        depth=z,
        weight=w,
        alpha=per_point(samples.alpha),
        footprint=fp,
        surface_id=per_point(samples.surface_id),
        hidden=per_point(samples.layer) > 0,
    )


def _metadata(lens: Lens, fb, bank, opts: FocusOptions, shutter_cam, n_samples: int) -> dict[str, Any]:
    """The lens, film, mode and PSF values of a focused frame (JSON-serialisable, for the EXR header)."""
    return {
        "focal_length_mm": float(lens.focal_length_mm),
        "f_number": float(lens.f_number),
        "focus_distance_mm": float(lens.focus_distance_mm),
        "film": opts.film,
        "mode": opts.mode,
        "aperture_sectors": opts.aperture_sectors
        if opts.aperture_sectors == "auto"
        else int(opts.aperture_sectors),
        "psf": getattr(bank, "model", opts.psf),
        "depth_attenuation": bool(opts.depth_attenuation),
        "normalise": bool(opts.normalise),
        "subpixel": int(opts.subpixel),
        "offsets": len(bank.offsets),
        "psf_tables": len(bank.tables),
        "shutter": list(shutter_cam),
        "motion_blur": bool(opts.motion_blur),
        "breathing": bool(opts.breathing and opts.film == "paper"),
        "gate_mm": [float(fb.width_mm), float(fb.height_mm)],
        "samples": n_samples,
        "alpha_premultiplied": True,
    }


def _check_depths(samples, depths, focal_length_mm: float) -> None:
    """Every depth (at the frame time, shutter open and close) beyond the focal length; a non-empty buffer."""
    F_mm = focal_length_mm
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


def _radius_fn(bank):
    d = bank.depths_mm.double().cpu().numpy()
    r = bank.coc_radius_px.double().cpu().numpy()

    def fn(depth):
        return torch.as_tensor(
            np.interp(depth.double().cpu().numpy(), d, r), dtype=torch.float64, device=depth.device
        )

    return fn
