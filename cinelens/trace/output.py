"""Files the tracer writes: the pin-hole image with AOVs (EXR + PNG preview) and the deep samples file."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from cinelens.image import write_exr, write_png
from cinelens.image.layers import frame_layers
from cinelens.samples.deepexr import write_deep_exr
from cinelens.trace.tracer import TraceResult


def pinhole_layers(result: TraceResult) -> dict[str, np.ndarray]:
    """The pin-hole image and its AOVs as frame EXR layers (:mod:`cinelens.image.layers`), alpha 1."""
    rgb = result.rgb.detach().cpu().numpy()
    return frame_layers(
        beauty=rgb,
        alpha=np.ones(rgb.shape[:2], np.float32),
        depth=result.depth.detach().cpu().numpy(),
        surface_id=result.surface_id.detach().cpu().numpy(),
        motion=result.motion.detach().cpu().numpy(),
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
) -> dict[str, Path]:
    """Write ``<stem>.exr`` (pin-hole image + AOVs), ``<stem>.png`` (sRGB preview) and, with
    ``samples``, ``<stem>.samples.exr`` (deep samples) into ``directory``; returns their paths."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    paths = {
        "image": write_exr(d / f"{stem}.exr", pinhole_layers(result), pinhole_metadata(result)),
        "preview": write_png(d / f"{stem}.png", result.rgb.detach().cpu().numpy(), exposure=exposure),
    }
    if samples:
        paths["samples"] = write_deep_exr(d / f"{stem}.samples.exr", result.samples)
    return paths
