"""Files the tracer writes: the pin-hole image with AOVs (EXR + PNG preview) and the deep samples file."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from cinelens.image import write_exr, write_png
from cinelens.image.layers import conventions, frame_layers
from cinelens.samples.deepexr import write_deep_exr
from cinelens.trace.tracer import TraceResult


def pinhole_layers(result: TraceResult, **options) -> dict[str, np.ndarray]:
    """The pin-hole image and its AOVs as frame EXR layers (:mod:`cinelens.image.layers`), alpha 1.

    ``options``: :func:`~cinelens.image.layers.frame_layers`'s ``mm_per_unit``, ``shutter``, ``crypto``.
    """
    rgb = result.rgb.detach().cpu().numpy()
    return frame_layers(
        beauty=rgb,
        alpha=np.ones(rgb.shape[:2], np.float32),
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
