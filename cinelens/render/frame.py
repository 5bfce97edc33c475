"""The pipeline for one frame: trace -> focus -> filters -> write.

:func:`render_frame` is a module-level, picklable function that reads the shot, renders one frame
and writes its files atomically, so it runs the same in this process or on a dask worker
(:mod:`cinelens.farm`). Before tracing, a coarse pin-hole pass (:func:`overscan_px`) sizes the
margin that light from outside the frame blurs in from.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from functools import lru_cache
from typing import Any

import numpy as np
import torch

from cinelens import image
from cinelens.budget import memory_limit
from cinelens.filters.frame import apply_frame_filters
from cinelens.focus.processor import FocusOptions, FocusProcessor
from cinelens.image.layers import frame_layers
from cinelens.render.failure import frame_error
from cinelens.render.outputs import exr_conventions, frame_paths, shot_name
from cinelens.render.stopwatch import Stopwatch
from cinelens.render.types import FrameResult, RenderOptions
from cinelens.samples.deepexr import write_deep_exr
from cinelens.shot import read_shot
from cinelens.trace import Tracer, resize_frame, scale_frame

#: Overscan is capped at this fraction of the larger frame side (a very near, very blurred
#: object would otherwise ask for an enormous margin).
MAX_OVERSCAN_FRACTION = 0.5


@lru_cache(maxsize=4)
def _cached_shot(path: str, mtime: float, camera: str | None):
    return read_shot(path, camera=camera)


def load_shot(shot_path: str | os.PathLike, camera: str | None = None):
    """Read a shot, reusing it within a process while the file is unchanged."""
    p = os.path.realpath(os.fspath(shot_path))  # never raises (a link loop is reported by read_shot)
    try:
        mtime = os.stat(p).st_mtime
    except OSError:
        mtime = -1.0
    return _cached_shot(p, mtime, camera)


def _resized(frame, options: RenderOptions):
    """The frame with its cameras' rasters set to the requested resolution (or scale)."""
    if options.resolution:
        return resize_frame(frame, *options.resolution)
    if options.scale:
        return scale_frame(frame, options.scale)
    return frame


def overscan_px(frame, film: str, device: str) -> float:
    """The largest CoC radius in px over the frame's visible depths (from a coarse pin-hole pass).

    Light from outside the frame blurs into it: the tracer traces this margin around the frame.
    Capped at :data:`MAX_OVERSCAN_FRACTION` of the larger side.
    """
    cam = frame.camera
    lens, fb = cam.lens, cam.filmback
    if lens.is_pinhole:
        return 0.0
    # A coarse pass of at most 48 x 48 px: a few KB whatever the frame, so it is not held to the work
    # budget (the frame's own pass is, and a refusal then names the frame, not this estimate).
    aspect = fb.height_px / fb.width_px
    w, h = (48, max(1, round(48 * aspect))) if aspect <= 1 else (max(1, round(48 / aspect)), 48)
    with memory_limit(None):
        res = Tracer(resize_frame(frame, w, h), aa_levels=0, max_depth=0, shadows=False, device=device).run()
    d = res.samples.depth.double()
    d = d[d > lens.focal_length_mm * 1.0001]
    if d.numel() == 0:
        return 0.0
    radius = lens.largest_coc_radius_px(float(d.min()), float(d.max()), fb, film) + 2.0
    return float(min(radius, MAX_OVERSCAN_FRACTION * max(fb.width_px, fb.height_px)))


def _focus_options(frame, options: RenderOptions):
    s = frame.settings
    film = options.film or s.film
    mode = options.compositing or s.compositing
    kwargs: dict[str, Any] = {"film": film, "psf": options.psf or s.psf_model}
    if mode and mode != "default":
        kwargs["mode"] = mode
    if options.aperture_sectors is not None:
        sectors = options.aperture_sectors
        kwargs["aperture_sectors"] = sectors if sectors == "auto" else int(sectors)
    wl = s.wavelength_nm
    if wl:
        kwargs["psf_options"] = {"wavelength_nm": float(wl)}
    return FocusOptions(**kwargs)


def _apply_filters(rgb, alpha, frame):
    """The shot's per-frame filters (exposure, star / diffraction, distortion, vignetting, fade) on
    premultiplied RGBA: ``rgb`` (1, 3, H, W) premultiplied by ``alpha`` (1, 1, H, W).

    Returns ``(rgb, alpha)``: the glare, vignetting and fade change the light and keep the coverage;
    distortion moves both (:func:`~cinelens.filters.frame.apply_frame_filters`).
    """
    out = apply_frame_filters(
        torch.cat([rgb, alpha.to(rgb.dtype)], dim=1), frame.settings, camera=frame.camera
    )
    return out[:, :3], out[:, 3:4]


def _lens_metadata(frame) -> dict:
    cam = frame.camera
    lens, fb = cam.lens, cam.filmback
    return {
        "frame": float(frame.time),
        "focal_length_mm": float(lens.focal_length_mm),
        "f_number": float(lens.f_number),
        "focus_distance_mm": float(lens.focus_distance_mm),
        "focus_source": frame.focus_source,
        "gate_mm": [float(fb.width_mm), float(fb.height_mm)],
        "resolution_px": [int(fb.width_px), int(fb.height_px)],
        "shutter": [float(cam.shutter.open), float(cam.shutter.close)],
        "exposure": float(cam.exposure),
        "world_from_camera": np.asarray(cam.world_from_camera, np.float64).tolist(),
        "settings": {
            k: (list(v) if isinstance(v, tuple) else v) for k, v in frame.settings.as_dict().items()
        },
    }


def render_frame(
    frame_time: float,
    shot_path: str,
    options: RenderOptions,
    key: str,
    progress: Callable[[float, str], None] | None = None,
) -> FrameResult:
    """Render one frame of a shot and write its files; never raises for a bad frame.

    Parameters
    ----------
    frame_time : float
        USD time code of the frame.
    shot_path : str
        The shot's ``.usda``.
    options : RenderOptions
    key : str
        The render key (:func:`render_key`) stored in the EXR for ``--resume``.
    progress : callable, optional
        ``progress(frame, stage)`` as each stage starts.

    Returns
    -------
    FrameResult
        ``status`` "rendered", or "failed" with a one-line ``error`` (KeyboardInterrupt still
        propagates, leaving no partial file behind).
    """
    name = shot_name(shot_path)
    paths = frame_paths(options.output_dir, name, frame_time)
    result = FrameResult(frame_time, "rendered")
    failed_exr = {"exr": str(paths["exr"])}  # what a failed frame names
    watch = Stopwatch(result.seconds, (lambda s: progress(frame_time, s)) if progress else None)

    try:
        watch.start("shot")
        shot = load_shot(shot_path, options.camera)
        frame = _resized(shot.frame(frame_time), options)
        fopts = _focus_options(frame, options)
        watch.start("trace")
        margin = overscan_px(frame, fopts.film, options.device)
        n_layers = options.layers or frame.settings.layers  # the option, the shot's, else the tracer's
        layers = {"layers": int(n_layers)} if n_layers else {}
        traced = Tracer(
            frame,
            aa_levels=options.aa_levels,
            overscan_px=margin,
            device=options.device,
            film=fopts.film,
            **layers,
        ).run()
        samples = traced.samples
        result.samples = len(samples)
        watch.start("focus")
        focused = FocusProcessor(fopts)(samples, frame.camera)
        watch.start("filters")
        # the focus processor's RGB is premultiplied by its alpha (it says so in its metadata)
        rgb, alpha = _apply_filters(focused.rgb, focused.alpha, frame)
        watch.start("write")
        beauty = rgb[0].permute(1, 2, 0).detach().cpu().numpy()  # premultiplied: the PNG shows it over black
        alpha = alpha[0, 0].detach().cpu().numpy()
        meta = _lens_metadata(frame)
        meta.update(
            {
                "render_key": key,
                "shot": str(shot_path),
                "samples": len(samples),
                "overscan_px": margin,
                "id_to_path": {str(k): v for k, v in sorted(samples.id_to_path.items())},
                "focus": focused.metadata,
                # R, G, B premultiplied by A: what the focus processor says of its colour
                "alpha_premultiplied": bool(focused.metadata.get("alpha_premultiplied", False)),
                "complete": 1,
            }
        )
        conventions, header = exr_conventions(shot, frame, samples)  # Z units, forward.u/v, Cryptomatte
        meta.update(header)
        layers = frame_layers(
            beauty=beauty,
            alpha=alpha,
            depth=traced.depth.detach().cpu().numpy(),
            surface_id=traced.surface_id.detach().cpu().numpy(),
            motion=traced.motion.detach().cpu().numpy(),
            pinhole=traced.rgb.detach().cpu().numpy(),
            **conventions,
        )
        if options.samples_out:
            write_deep_exr(paths["samples"], samples)
            result.paths["samples"] = str(paths["samples"])
        # Through the module, so that a test can stand in for the writer (a full disk).
        image.write_png(paths["png"], beauty)
        image.write_exr(paths["exr"], layers, meta)  # last: its presence marks the frame done
        result.paths.update(exr=str(paths["exr"]), png=str(paths["png"]))
        result.summary = {
            "focal_length_mm": meta["focal_length_mm"],
            "f_number": meta["f_number"],
            "focus_distance_mm": meta["focus_distance_mm"],
        }
        watch.stop()
        if progress:
            progress(frame_time, "done")
    except Exception as e:  # one line, and on with the other frames (KeyboardInterrupt propagates)
        result.status = "failed"
        result.error, result.internal = frame_error(e, f"{shot_path}, frame {frame_time:g}")
        result.paths = {**failed_exr, **result.paths}
    finally:
        if torch.cuda.is_available():
            torch.cuda.empty_cache()
    return result
