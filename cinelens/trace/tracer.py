"""The hidden-surface processor: a Whitted ray tracer that emits point samples (P&C 1981, §3.1).

``Tracer(frame).trace()`` traces pin-hole rays through the pixel corners of the frame (plus an
overscan margin), subdivides busy pixels adaptively (:mod:`cinelens.trace.sampler`) and returns a
:class:`~cinelens.samples.SampleBuffer`: film position, scene-linear RGB, axial depth, surface id
and the motion vector of every sample.

Everything is batched: each pass of the sampler traces all its rays as tensors. The stages are
modules of their own: the scene's device tables (:mod:`cinelens.trace.compile`), intersection
(:mod:`cinelens.trace.intersect`), Whitted shading (:mod:`cinelens.trace.shade`) and motion over
the shutter (:mod:`cinelens.trace.motion`); this module traces points with them and assembles
the sample buffer and the pin-hole image.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
import torch

from cinelens.budget import check_extent, check_memory, format_number
from cinelens.errors import OptionError
from cinelens.samples.buffer import SampleBuffer
from cinelens.scene.types import Frame
from cinelens.threads import torch_threads
from cinelens.trace.compile import compile_scene
from cinelens.trace.intersect import Hits, intersect
from cinelens.trace.motion import motion_vectors
from cinelens.trace.sampler import AdaptiveResult, adaptive_sample, pixel_image
from cinelens.trace.settings import TraceSettings
from cinelens.trace.shade import shade

#: Memory per point of the tracer's first pass (the ray, hit, shading and sample tensors of one lattice
#: point), bytes: the estimate :func:`check_trace` holds against the memory budget.
TRACE_BYTES_PER_POINT: int = 256


def check_trace(width_px: int, height_px: int, margin_px: int) -> None:
    """Raise :class:`~cinelens.budget.BudgetError` before tracing a raster (plus its overscan margin) whose
    first pass alone (one point per pixel corner) would be over the extent cap or the memory budget;
    adaptive refinement adds points only where pixels are split."""
    w, h = int(width_px) + 2 * int(margin_px), int(height_px) + 2 * int(margin_px)
    where = f"resolution {width_px}x{height_px}" + (f" with {margin_px} px overscan" if margin_px else "")
    check_extent(where, "the traced raster", max(w, h))
    points = (w + 1) * (h + 1)
    check_memory(
        where, f"the tracer's first pass ({format_number(points)} points)", TRACE_BYTES_PER_POINT * points
    )


@dataclass
class TraceResult:
    """What :meth:`Tracer.run` returns: the samples and the pin-hole image with its AOVs.

    Attributes
    ----------
    samples : SampleBuffer
    rgb : torch.Tensor, (H, W, 3) — the pin-hole image (P&C 1981, Fig. 10), scene-linear.
    depth, surface_id, motion : torch.Tensor, (H, W), (H, W), (H, W, 2) — AOVs from the sample nearest
        each pixel centre (the centre sample where the pixel was split, else its top-left corner).
    counts : list[int] — samples traced per subdivision level.
    seconds : float — wall time of the trace.
    """

    samples: SampleBuffer
    rgb: torch.Tensor
    depth: torch.Tensor
    surface_id: torch.Tensor
    motion: torch.Tensor
    counts: list[int] = field(default_factory=list)
    seconds: float = 0.0


class Tracer:
    """Trace one :class:`~cinelens.scene.types.Frame` into point samples.

    Parameters
    ----------
    frame : Frame
        Camera (and camera at shutter open / close) and scene.
    settings : TraceSettings, optional
    **overrides
        Fields of :class:`TraceSettings` to change, e.g. ``Tracer(frame, overscan_px=12)``.
    """

    def __init__(self, frame: Frame, settings: TraceSettings | None = None, **overrides: Any):
        settings = settings or TraceSettings()
        names = {f.name for f in fields(TraceSettings)}
        for k in overrides:
            if k not in names:
                raise OptionError(k, overrides[k], "a TraceSettings field: " + ", ".join(sorted(names)))
        self.settings = replace(settings, **overrides)
        self.frame = frame
        self.camera = frame.camera
        dev = self.settings.device or ("cuda" if torch.cuda.is_available() else "cpu")
        self.device = torch.device(dev)
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise OptionError("device", dev, "cpu (no CUDA device is available)")
        self.scene = compile_scene(frame, self.settings, self.device)
        fb = self.camera.filmback
        self.pixel_angle = fb.pixel_pitch_mm / self.camera.lens.focal_length_mm
        far = float(self.camera.clipping_range_mm[1])
        self.miss_depth = float(self.settings.miss_depth_mm or min(far, 1e7))

    def intersect(self, o: torch.Tensor, d: torch.Tensor) -> Hits:
        """Nearest hits of world rays ``o + t d`` (``d`` unit), (N, 3) each, against every primitive."""
        return intersect(self.scene, o, d)

    def trace_points(self, x_px: torch.Tensor, y_px: torch.Tensor) -> dict[str, torch.Tensor]:
        """Trace pin-hole rays through raster positions (N,) px; per-sample fields (not yet a buffer)."""
        outs: list[dict[str, torch.Tensor]] = []
        cs = self.settings.chunk_rays
        for s in range(0, x_px.shape[0], cs):
            outs.append(self._trace_chunk(x_px[s : s + cs], y_px[s : s + cs]))
        if not outs:
            return self._trace_chunk(x_px, y_px)
        return {k: torch.cat([o[k] for o in outs]) for k in outs[0]}

    def _trace_chunk(self, x_px: torch.Tensor, y_px: torch.Tensor) -> dict[str, torch.Tensor]:
        cam = self.camera
        x64 = x_px.to(self.device, torch.float64)
        y64 = y_px.to(self.device, torch.float64)
        o, d = cam.pinhole_rays(x64, y64)
        o, d = o.to(torch.float32).contiguous(), d.to(torch.float32).contiguous()
        rgb, hits = shade(self.scene, self.settings, o, d, self.pixel_angle)
        miss = hits.prim < 0
        _, _, depth = cam.project(hits.p.to(torch.float64))
        depth = torch.where(miss, torch.full_like(depth, self.miss_depth), depth).to(torch.float32)
        sid = torch.where(
            miss,
            torch.full_like(hits.prim, -1),
            self.scene.surface_ids[hits.prim.clamp_min(0)].to(torch.int64),
        ).to(torch.int32)
        motion, d_open, d_close = motion_vectors(self.scene, self.frame, hits, o, d, depth, self.miss_depth)
        return {
            "rgb": rgb,
            "alpha": (~miss).to(torch.float32),  # a ray that hits nothing sees transparent film
            "depth": depth,
            "surface_id": sid,
            "motion": motion,
            "depth_open": d_open,
            "depth_close": d_close,
        }

    def run(self) -> TraceResult:
        """Trace the frame: samples plus the pin-hole image and its AOVs."""
        with torch_threads(self.settings.threads, self.device):
            return self._run()

    def _run(self) -> TraceResult:
        t0 = time.perf_counter()
        fb = self.camera.filmback
        W, H = fb.width_px, fb.height_px
        margin = int(math.ceil(self.settings.overscan_px - 1e-9))
        check_trace(W, H, margin)
        res: AdaptiveResult = adaptive_sample(
            W, H, margin, self.settings.aa_levels, self.settings.aa_threshold, self.trace_points, self.device
        )
        v = res.values
        img = pixel_image(res, v["rgb"], W, H)
        S = res.scale
        # AOVs: the centre sample of a split pixel, else the pixel's top-left corner.
        jy, jx = torch.meshgrid(
            torch.arange(H, device=self.device), torch.arange(W, device=self.device), indexing="ij"
        )
        X = (jx.flatten() + margin) * S
        Y = (jy.flatten() + margin) * S
        ic = res.lookup(X + S // 2, Y + S // 2) if S > 1 else torch.full_like(X, -1)
        it = res.lookup(X, Y)
        idx = torch.where(ic >= 0, ic, it)
        depth_img = v["depth"][idx].reshape(H, W)
        sid_img = v["surface_id"][idx].reshape(H, W)
        mot_img = v["motion"][idx].reshape(H, W, 2)
        # Pixel-major order (the deep file's order): pixel of floor(x), floor(y), then lattice order.
        fxy = res.film_xy()
        kx = torch.remainder(res.keys, res.stride)
        ky = torch.div(res.keys, res.stride, rounding_mode="floor")
        Wt = W + 2 * margin + 1
        pix = torch.div(ky, S, rounding_mode="floor") * Wt + torch.div(kx, S, rounding_mode="floor")
        sub = torch.remainder(ky, S) * S + torch.remainder(kx, S)
        order = torch.argsort(pix * S * S + sub)
        weight = res.weights()
        samples = SampleBuffer(
            film_xy=fxy[order],
            rgb=v["rgb"][order],
            depth=v["depth"][order],
            surface_id=v["surface_id"][order],
            width_px=W,
            height_px=H,
            motion=v["motion"][order],
            depth_open=v["depth_open"][order],
            depth_close=v["depth_close"][order],
            weight=weight[order],
            alpha=v["alpha"][order],
            footprint=res.footprints()[order],
            overscan_px=float(margin),
            shutter=(float(self.camera.shutter.open), float(self.camera.shutter.close)),
            id_to_path=dict(self.frame.scene.id_to_path) or {p.surface_id: p.path for p in self.scene.prims},
            metadata=self.metadata(),
        )
        secs = time.perf_counter() - t0
        samples.metadata["trace_seconds"] = round(secs, 3)
        samples.metadata["samples_per_level"] = list(res.counts)
        return TraceResult(samples, img, depth_img, sid_img, mot_img, list(res.counts), secs)

    def trace(self) -> SampleBuffer:
        """Trace the frame into point samples (see :meth:`run` for the image as well)."""
        return self.run().samples

    def metadata(self) -> dict[str, Any]:
        """Camera, lens, frame and settings values (JSON-serialisable)."""
        cam = self.camera
        lens, fb = cam.lens, cam.filmback
        return {
            "frame": float(self.frame.time),
            "camera": {
                "world_from_camera": np.asarray(cam.world_from_camera, np.float64).tolist(),
                "filmback_mm": [fb.width_mm, fb.height_mm],
                "offset_mm": [fb.offset_x_mm, fb.offset_y_mm],
                "resolution_px": [fb.width_px, fb.height_px],
                "shutter": [cam.shutter.open, cam.shutter.close],
                "exposure": cam.exposure,
                "clipping_range_mm": list(cam.clipping_range_mm),
            },
            "lens": {
                "focal_length_mm": lens.focal_length_mm,
                "f_number": lens.f_number,
                "focus_distance_mm": lens.focus_distance_mm,
                "aperture_blades": lens.aperture.blades,
            },
            "trace": {
                "aa_levels": self.settings.aa_levels,
                "aa_threshold": self.settings.aa_threshold,
                "max_depth": self.settings.max_depth,
                "overscan_px": self.settings.overscan_px,
                "light_falloff": self.settings.light_falloff,
            },
        }
