"""A renderer's EXR as samples for ``cinelens focus``: the kind of file, its colour and depth, the depth unit.

The input is a samples deep EXR (``cinelens trace``: :func:`cinelens.samples.deepexr.read_deep_exr`), a
deep EXR of any renderer (:mod:`cinelens.samples.deep_input`), or a flat EXR of any renderer, single- or
multi-part. The depth walks one way: the file's parts are read (:func:`cinelens.image.io.read_exr_parts`),
the colour, alpha, depth and motion channels are chosen across them and the depth unit is found
(:mod:`cinelens.image.exr_channels`: the file's, else ``--depth-units``' or the camera's stage's, else mm),
the depth becomes mm (:func:`read_flat`), and the planes become samples
(:func:`cinelens.focus.image_input.samples_from_image`, once the lens is known: :func:`flat_samples`).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from cinelens.camera import Camera, Filmback, Lens
from cinelens.errors import LensError, SampleError
from cinelens.focus.image_input import border_px, far_depth_mm, samples_from_image
from cinelens.image.exr_channels import DEPTH_UNITS_MM, ChannelChoice, depth_unit, detect_channels
from cinelens.image.io import ExrPart, open_image, read_exr_parts, reading
from cinelens.render.focus_job import FocusJob
from cinelens.samples.deep_input import DeepPixels, deep_samples, is_samples_file, point_depth

#: What the channel line and depth errors say when neither the file nor a camera gives the depth unit.
ASSUMED_UNIT = "assumed: neither the file nor a camera says"


@dataclass
class FlatImage:
    """A flat image's planes, as read: colour (H, W, 3), depth in mm (H, W), motion px (H, W, 2) and
    the colour layer's own alpha (H, W) where it has one (``choice.alpha``: RGB is premultiplied by it)."""

    rgb: np.ndarray
    depth_mm: np.ndarray
    motion_px: np.ndarray | None
    metadata: dict
    choice: ChannelChoice
    unit_text: str
    alpha: np.ndarray | None = None


def deep_kind(path: str) -> str | None:
    """``"samples"`` (cinelens's samples deep EXR), ``"standard"`` (a renderer's deep EXR) or None (flat)."""
    _, inp, p = open_image(path)
    try:
        with reading(p):
            spec = inp.spec()
            if not spec.deep:
                return None
            return "samples" if is_samples_file(spec) else "standard"
    finally:
        inp.close()


def depth_unit_of(job: FocusJob, parts: list[ExrPart], choice: ChannelChoice, shot) -> tuple[float, str]:
    """(mm per depth unit, how it reads in the line): --depth-units, the file, the camera's stage, else mm."""
    if job.depth_units is not None:
        return DEPTH_UNITS_MM[job.depth_units], job.depth_units
    said = depth_unit(parts, choice.depth)
    if said is not None:
        return said[0], f"{said[1]} ({said[2]})"
    if shot is not None:
        k = float(shot.mm_per_unit)
        names = [n for n, v in DEPTH_UNITS_MM.items() if abs(v / k - 1) < 1e-9]
        return k, f"{names[0] if names else f'{k:g} mm units'} (the camera's scene units)"
    return 1.0, f"mm ({ASSUMED_UNIT}; --depth-units to set it)"


def read_flat(path: str, job: FocusJob, shot) -> FlatImage:
    """Every part of a flat file; the colour, depth (to mm) and motion planes the job asks for."""
    parts = read_exr_parts(path)
    choice = detect_channels(
        parts,
        rgb=job.rgb_channels,
        depth=job.depth_channel,
        motion=job.motion_channels,
        source=path,
        names=("--rgb-channels", "--depth-channel", "--motion-channels"),
    )
    k_mm, unit_text = depth_unit_of(job, parts, choice, shot)

    def plane(ref):
        img = parts[ref.part].image
        return img.pixels[..., img.channels.index(ref.name)]

    rgb = np.stack([plane(r) for r in choice.rgb], axis=-1)
    z_mm = plane(choice.depth).astype(np.float64) * k_mm
    mv = None
    if choice.motion is not None:
        mv = np.stack([plane(r) for r in choice.motion], axis=-1) * np.float32(job.motion_scale)
    alpha = plane(choice.alpha) if choice.alpha is not None else None
    return FlatImage(rgb, z_mm, mv, dict(parts[0].image.metadata), choice, unit_text, alpha)


@contextmanager
def unit_named_in_depth_errors(unit_text: str) -> Iterator[None]:
    """Depths out of range (a SampleError or LensError inside): when their unit was assumed, say so."""
    try:
        yield
    except (SampleError, LensError) as err:
        if ASSUMED_UNIT not in unit_text:
            raise
        raise type(err)(f"{err} (depth read as mm: {ASSUMED_UNIT}; --depth-units to set it)") from None


def flat_samples(flat: FlatImage, path: str, job: FocusJob, lens: Lens, filmback: Filmback):
    """The flat image as samples: one per pixel, two for a mixed silhouette pixel, extended beyond the
    border by the largest CoC of the lens and gate (:func:`samples_from_image`, called only here)."""
    return samples_from_image(
        flat.rgb,
        flat.depth_mm,
        alpha=flat.alpha,
        motion_px=flat.motion_px,
        camera=Camera(lens, filmback),
        film=job.film,
        source=path,
        depth_channel=flat.choice.depth.name,
        alpha_channel=flat.choice.alpha.name if flat.choice.alpha is not None else "A",
        focal_length_mm=lens.focal_length_mm,
        device=job.device,
    )


def standard_deep_samples(
    deep: DeepPixels, k_mm: float, unit_text: str, path: str, job: FocusJob, camera: Camera
):
    """A standard deep image as samples, depths to mm (``k_mm`` per unit), the far background as the flat
    path puts it, extended beyond its border by the largest CoC as a flat image is."""
    z_far = far_depth_mm(camera, job.film)
    z_mm = np.minimum(point_depth(deep.z, deep.zback, deep.alpha) * k_mm, z_far)
    with unit_named_in_depth_errors(unit_text):
        pad = border_px(z_mm, camera, job.film) if len(z_mm) else 0
        buf = deep_samples(
            deep, mm_per_unit=k_mm, far_mm=z_far, border_px=pad, device=job.device, source=path
        )
        buf.validate(path)
    buf.metadata["far_depth_mm"] = z_far
    return buf
