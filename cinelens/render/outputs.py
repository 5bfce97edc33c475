"""A render's files: frame names and paths, the render key that ``--resume`` checks, contact-sheet labels.

A frame's EXR is renamed into place last; its metadata carries a *render key* (a digest of
cinelens's version, the shot's layers and every option that changes pixels), so ``--resume``
can tell a finished frame of *this* render from a stale one.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

from PIL import Image

from cinelens import __version__
from cinelens.errors import CinelensError
from cinelens.image import read_exr
from cinelens.image.layers import conventions
from cinelens.render.resume import finished_exr, key_digest
from cinelens.render.types import FrameResult, RenderOptions
from cinelens.shot.digest import shot_digest


def frame_label(frame: float) -> str:
    """``12`` -> ``0012``; sub-frames keep their fraction (``12.5`` -> ``0012.5``)."""
    return (
        f"{int(frame):04d}"
        if float(frame).is_integer()
        else f"{int(math.floor(frame)):04d}{str(frame % 1)[1:]}"
    )


def frame_paths(output_dir: str | os.PathLike, shot_name: str, frame: float) -> dict[str, Path]:
    """The files of one frame: ``DIR/<shot>.<frame:04d>.exr|png`` (and the samples file)."""
    base = f"{Path(output_dir) / shot_name}.{frame_label(frame)}"
    return {"exr": Path(base + ".exr"), "png": Path(base + ".png"), "samples": Path(base + ".samples.exr")}


def shot_name(shot_path: str | os.PathLike) -> str:
    """The name a shot's files carry: its file name without the extension."""
    return Path(shot_path).stem


def render_key(shot_path: str | os.PathLike, options: RenderOptions) -> str:
    """A digest of cinelens's version, the shot's layers (and textures) and the pixel-changing options."""
    options_text = json.dumps(options.pixel_key(), sort_keys=True, default=str)
    return key_digest(__version__, shot_digest(shot_path), options_text)


def frame_is_complete(paths: dict[str, Path], key: str) -> bool:
    """True when the frame's EXR and PNG exist, read back whole, and the EXR is of this render."""
    if not paths["png"].is_file():
        return False
    img = finished_exr(paths["exr"], "render_key", key)
    if img is None:
        return False
    try:
        with Image.open(paths["png"]) as im:
            im.load()
            return im.size == (img.width, img.height)
    except OSError:
        return False


def contact_label(r: FrameResult) -> str:
    """A frame's caption on the contact sheet: ``0012  f/5.6  290 mm``.

    The lens values come from the result's summary, or, for a frame skipped by ``--resume``,
    from its EXR's metadata.
    """
    s = r.summary
    if not s:
        try:
            meta = read_exr(_exr_path(r)).metadata
            s = {k: meta.get(k) for k in ("f_number", "focus_distance_mm")}
        except (CinelensError, KeyError):
            s = {}
    text = frame_label(r.frame)
    if s.get("f_number"):
        text += f"  f/{float(s['f_number']):.3g}"
    if s.get("focus_distance_mm"):
        text += f"  {float(s['focus_distance_mm']):.0f} mm"
    return text


def _exr_path(r: FrameResult) -> Path:
    if "exr" in r.paths:
        return Path(r.paths["exr"])
    raise KeyError(r.frame)


def exr_conventions(shot, frame, samples) -> tuple[dict, dict]:
    """:func:`cinelens.image.layers.conventions` for a frame of a shot: ``Z`` in the shot's scene
    units, ``forward.u/v``, the samples' Cryptomatte, the standard attributes from the frame's
    camera and the shot's frame rate. Returns ``(frame_layers keyword arguments, metadata)``."""
    return conventions(
        samples, frame.camera, mm_per_unit=float(shot.mm_per_unit), fps=float(shot.fps) or None
    )
