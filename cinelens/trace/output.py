"""Files the tracer writes: the pin-hole image with AOVs (EXR + PNG preview) and the deep samples file."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from cinelens.image import write_exr, write_png
from cinelens.image.layers import conventions, frame_layers
from cinelens.samples.deepexr import write_deep_exr
from cinelens.trace.tracer import TraceResult


def pinhole_alpha(result: TraceResult) -> np.ndarray:
    """The pin-hole image's coverage, (H, W) float32 in [0, 1].

    1 where the pin-hole rays hit something (or the shot's background colour, which is opaque), 0
    where the tracer marks a miss transparent (samples of alpha 0). The tracer's own pin-hole alpha
    when it gives one; else the samples' alpha, area-weighted over each pixel (``weight`` px^2); else 1.
    """
    h, w = result.rgb.shape[:2]
    own = getattr(result, "alpha", None)
    if own is not None:
        return np.asarray(own.detach().cpu().numpy(), np.float32).reshape(h, w)
    samples = result.samples
    a = getattr(samples, "alpha", None)
    if a is None or len(samples) == 0 or bool((a == 1).all()):
        return np.ones((h, w), np.float32)
    xy = samples.film_xy.detach().double().cpu()
    px, py = np.floor(xy[:, 0].numpy()).astype(np.int64), np.floor(xy[:, 1].numpy()).astype(np.int64)
    inside = (px >= 0) & (px < w) & (py >= 0) & (py < h)
    k = (py * w + px)[inside]
    wt = samples.weight.detach().double().cpu().numpy()[inside]
    cover = np.bincount(k, wt * a.detach().double().cpu().numpy()[inside], h * w)
    area = np.bincount(k, wt, h * w)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(area > 0, cover / area, 1.0)
    return np.clip(out, 0.0, 1.0).astype(np.float32).reshape(h, w)


def pinhole_layers(result: TraceResult, **options) -> dict[str, np.ndarray]:
    """The pin-hole image and its AOVs as frame EXR layers (:mod:`cinelens.image.layers`); R, G, B
    premultiplied by A (:func:`pinhole_alpha`).

    ``options``: :func:`~cinelens.image.layers.frame_layers`'s ``mm_per_unit``, ``shutter``, ``crypto``.
    """
    rgb = result.rgb.detach().cpu().numpy()
    return frame_layers(
        beauty=rgb,
        alpha=pinhole_alpha(result),
        depth=result.depth.detach().cpu().numpy(),
        surface_id=result.surface_id.detach().cpu().numpy(),
        motion=result.motion.detach().cpu().numpy(),
        **options,
    )


def pinhole_metadata(result: TraceResult) -> dict:
    """EXR metadata: camera, lens, frame, trace settings, sample counts and the id <-> prim table."""
    meta = dict(result.samples.metadata)
    meta["id_to_path"] = {str(k): v for k, v in sorted(result.samples.id_to_path.items())}
    meta["samples"] = len(result.samples)
    meta["alpha_premultiplied"] = True
    return meta


def write_trace_outputs(
    result: TraceResult,
    directory: str | os.PathLike,
    stem: str,
    *,
    samples: bool = True,
    exposure: float = 0.0,
    camera=None,
    mm_per_unit: float = 1.0,
    fps: float | None = None,
) -> dict[str, Path]:
    """Write ``<stem>.exr`` (pin-hole image + AOVs), ``<stem>.png`` (sRGB preview) and, with
    ``samples``, ``<stem>.samples.exr`` (deep samples) into ``directory``; returns their paths.

    ``camera`` (the frame's), ``mm_per_unit`` and ``fps`` (the shot's) give ``Z`` in scene units
    and the standard EXR attributes (:func:`cinelens.image.layers.conventions`)."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    options, header = conventions(result.samples, camera, mm_per_unit=mm_per_unit, fps=fps)
    paths = {
        "image": write_exr(
            d / f"{stem}.exr", pinhole_layers(result, **options), {**pinhole_metadata(result), **header}
        ),
        "preview": write_png(d / f"{stem}.png", result.rgb.detach().cpu().numpy(), exposure=exposure),
    }
    if samples:
        paths["samples"] = write_deep_exr(d / f"{stem}.samples.exr", result.samples)
    return paths
