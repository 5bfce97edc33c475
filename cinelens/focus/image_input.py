"""Any renderer's flat image as focus-processor input: one sample at the centre of each pixel."""

from __future__ import annotations

import numpy as np
import torch

from cinelens.errors import LensError, SampleError
from cinelens.samples.buffer import SampleBuffer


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
