"""The pipeline for one frame and for a whole shot: trace -> focus -> filters -> write.

This is the one place that wires the stages together (DESIGN.md). Each frame is independent:
:func:`render_frame` is a module-level, picklable function that reads the shot, renders one frame
and writes its files atomically, so it runs the same in this process or on a dask worker
(:mod:`cinelens.farm`). A frame's EXR is renamed into place last; its metadata carries a *render
key* (a digest of the shot's layers and of every option that changes pixels), so ``--resume``
can tell a finished frame of *this* render from a stale one.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from cinelens.errors import CinelensError, InputError, OptionError

#: The stages, in order, as the progress bar and the summary name them.
STAGES = ("shot", "trace", "focus", "filters", "write")
#: Overscan is capped at this fraction of the larger frame side (a very near, very blurred
#: object would otherwise ask for an enormous margin).
MAX_OVERSCAN_FRACTION = 0.5


@dataclass(frozen=True)
class RenderOptions:
    """Everything that decides a render's pixels and where they go.

    Attributes
    ----------
    output_dir : str
        Folder of the frame files.
    resolution : tuple[int, int] or None
        Override of the shot's resolution (width, height), px.
    scale : float or None
        Scale of the shot's resolution (``--scale 0.5``); ignored when ``resolution`` is given.
    device : str
        Torch device for the tracer and the focus processor.
    camera : str or None
        Render camera prim path (overrides the shot's choice).
    samples_out : bool
        Also write each frame's samples as a deep EXR (``<shot>.<frame>.samples.exr``).
    aa_levels : int
        The tracer's adaptive subdivision depth.
    film, compositing, psf : str or None
        Override the shot's ``cinelens:film``, ``cinelens:compositing`` and ``cinelens:psf:model``.
    """

    output_dir: str
    resolution: tuple[int, int] | None = None
    scale: float | None = None
    device: str = "cpu"
    camera: str | None = None
    samples_out: bool = False
    aa_levels: int = 2
    film: str | None = None
    compositing: str | None = None
    psf: str | None = None

    def pixel_key(self) -> dict:
        """The options that change pixels (not where files go, nor the device)."""
        d = dataclasses.asdict(self)
        for k in ("output_dir", "device", "samples_out"):
            d.pop(k)
        return d


@dataclass
class FrameResult:
    """What rendering one frame produced (small and picklable: it travels back from workers)."""

    frame: float
    status: str  # "rendered" | "skipped" | "failed"
    paths: dict[str, str] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)
    samples: int = 0
    error: str | None = None
    summary: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status != "failed"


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
    return Path(shot_path).stem


def render_key(shot_path: str | os.PathLike, options: RenderOptions) -> str:
    """A digest of cinelens's version, the shot's layers (and textures) and the pixel-changing options."""
    from cinelens import __version__
    from cinelens.shot.digest import shot_digest

    h = hashlib.sha256(__version__.encode())
    h.update(shot_digest(shot_path).encode())
    h.update(json.dumps(options.pixel_key(), sort_keys=True, default=str).encode())
    return h.hexdigest()[:32]


def frame_is_complete(paths: dict[str, Path], key: str) -> bool:
    """True when the frame's EXR and PNG exist, read back whole, and the EXR is of this render."""
    from cinelens.image import read_exr

    if not (paths["exr"].is_file() and paths["png"].is_file()):
        return False
    try:
        img = read_exr(paths["exr"])  # reads every pixel: a damaged file fails here
    except CinelensError:
        return False
    if img.metadata.get("render_key") != key or not np.isfinite(img.pixels).all():
        return False
    try:
        from PIL import Image

        with Image.open(paths["png"]) as im:
            im.load()
            return im.size == (img.width, img.height)
    except OSError:
        return False


@lru_cache(maxsize=4)
def _cached_shot(path: str, mtime: float, camera: str | None):
    from cinelens.shot import read_shot

    return read_shot(path, camera=camera)


def load_shot(shot_path: str | os.PathLike, camera: str | None = None):
    """Read a shot, reusing it within a process while the file is unchanged."""
    p = str(Path(shot_path).resolve())
    try:
        mtime = os.stat(p).st_mtime
    except OSError:
        mtime = -1.0
    return _cached_shot(p, mtime, camera)


def _resized(frame, options: RenderOptions):
    """The frame with its cameras' rasters set to the requested resolution."""
    fb = frame.camera.filmback
    if options.resolution:
        w, h = options.resolution
    elif options.scale:
        w, h = max(1, round(fb.width_px * options.scale)), max(1, round(fb.height_px * options.scale))
    else:
        return frame

    def cam(c):
        return dataclasses.replace(
            c, filmback=dataclasses.replace(c.filmback, width_px=int(w), height_px=int(h))
        )

    return dataclasses.replace(
        frame,
        camera=cam(frame.camera),
        camera_open=cam(frame.camera_open),
        camera_close=cam(frame.camera_close),
    )


def overscan_px(frame, film: str, device: str) -> float:
    """The largest CoC radius in px over the frame's visible depths (from a coarse pin-hole pass).

    Light from outside the frame blurs into it (DESIGN.md, "Borders"): the tracer traces this
    margin around the frame. Capped at :data:`MAX_OVERSCAN_FRACTION` of the larger side.
    """
    from cinelens.trace import Tracer

    cam = frame.camera
    lens, fb = cam.lens, cam.filmback
    if lens.is_pinhole:
        return 0.0
    w = 48
    h = max(1, round(w * fb.height_px / fb.width_px))
    small = dataclasses.replace(
        frame, camera=dataclasses.replace(cam, filmback=dataclasses.replace(fb, width_px=w, height_px=h))
    )
    res = Tracer(small, aa_levels=0, max_depth=0, shadows=False, device=device).run()
    d = res.samples.depth.double()
    d = d[d > lens.focal_length_mm * 1.0001]
    if d.numel() == 0:
        return 0.0
    dmin, dmax = float(d.min()), float(d.max())
    # on the paper film the frame breathes: V_U / F larger
    c = max(lens.coc_radius_px(x, fb, film) for x in (dmin, dmax)) * lens.film_magnification(film)
    radius = c + 2.0
    return float(min(radius, MAX_OVERSCAN_FRACTION * max(fb.width_px, fb.height_px)))


def _focus_options(frame, options: RenderOptions):
    from cinelens.focus import FocusOptions

    s = frame.settings or {}
    film = options.film or s.get("film", "fixed-fov")
    mode = options.compositing or s.get("compositing", "default")
    kwargs: dict[str, Any] = {"film": film, "psf": options.psf or s.get("psf_model", "lommel")}
    if mode and mode != "default":
        kwargs["mode"] = mode
    wl = s.get("wavelength_nm")
    if wl:
        kwargs["psf_options"] = {"wavelength_nm": float(wl)}
    return FocusOptions(**kwargs)


def _apply_filters(rgb, frame):
    """The shot's per-frame filters (exposure, star / diffraction, distortion, vignetting, fade)."""
    from cinelens.filters.frame import apply_frame_filters

    return apply_frame_filters(rgb, frame.settings or {}, camera=frame.camera)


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
        "settings": {k: (list(v) if isinstance(v, tuple) else v) for k, v in (frame.settings or {}).items()},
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
    import torch

    from cinelens.focus import FocusProcessor
    from cinelens.image import write_exr, write_png
    from cinelens.trace import Tracer

    name = shot_name(shot_path)
    paths = frame_paths(options.output_dir, name, frame_time)
    result = FrameResult(frame_time, "rendered")
    clock = time.perf_counter()

    def stage(s: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        if result.seconds:
            last = next(reversed(result.seconds))
            result.seconds[last] = round(now - clock, 4)
        result.seconds[s] = 0.0
        clock = now
        if progress:
            progress(frame_time, s)

    try:
        stage("shot")
        shot = load_shot(shot_path, options.camera)
        frame = _resized(shot.frame(frame_time), options)
        fopts = _focus_options(frame, options)
        stage("trace")
        margin = overscan_px(frame, fopts.film, options.device)
        traced = Tracer(frame, aa_levels=options.aa_levels, overscan_px=margin, device=options.device).run()
        samples = traced.samples
        result.samples = len(samples)
        stage("focus")
        focused = FocusProcessor(fopts)(samples, frame.camera)
        stage("filters")
        rgb = _apply_filters(focused.rgb, frame)
        stage("write")
        beauty = rgb[0].permute(1, 2, 0).detach().cpu().numpy()
        alpha = focused.alpha[0, 0].detach().cpu().numpy()
        meta = _lens_metadata(frame)
        meta.update(
            {
                "render_key": key,
                "shot": str(shot_path),
                "samples": len(samples),
                "overscan_px": margin,
                "id_to_path": {str(k): v for k, v in sorted(samples.id_to_path.items())},
                "focus": focused.metadata,
                "complete": 1,
            }
        )
        layers = {
            "R,G,B": beauty,
            "A": alpha,
            "Z": traced.depth.detach().cpu().numpy(),
            "id": traced.surface_id.detach().cpu().numpy().astype(np.float32),
            "motion.x,motion.y": traced.motion.detach().cpu().numpy(),
            "pinhole.R,pinhole.G,pinhole.B": traced.rgb.detach().cpu().numpy(),
        }
        if options.samples_out:
            from cinelens.samples.deepexr import write_samples

            write_samples(paths["samples"], samples)
            result.paths["samples"] = str(paths["samples"])
        write_png(paths["png"], beauty)
        write_exr(paths["exr"], layers, meta)  # last: its presence marks the frame done
        result.paths.update(exr=str(paths["exr"]), png=str(paths["png"]))
        result.summary = {
            "focal_length_mm": meta["focal_length_mm"],
            "f_number": meta["f_number"],
            "focus_distance_mm": meta["focus_distance_mm"],
        }
        stage("done")
        result.seconds.pop("done", None)
    except KeyboardInterrupt:
        raise
    except CinelensError as e:
        result.status, result.error = "failed", " ".join(str(e).split())
    except OSError as e:  # disk full, permissions: outside the library's own checks
        result.status, result.error = (
            "failed",
            f"{e.strerror or e}" + (f" ({e.filename})" if e.filename else ""),
        )
    except Exception as e:  # a bug: keep going with the other frames, say where
        tb = traceback.extract_tb(e.__traceback__)[-1]
        result.status = "failed"
        result.error = f"internal error {type(e).__name__}: {e} ({Path(tb.filename).name}:{tb.lineno})"
    finally:
        if torch.cuda.is_available():
            torch.cuda.empty_cache()
    return result


@dataclass
class ShotRender:
    """The outcome of a whole shot."""

    shot: str
    output_dir: str
    frames: list[FrameResult]
    seconds: float
    contact_sheet: str | None = None
    preview: str | None = None

    @property
    def failed(self) -> list[FrameResult]:
        return [r for r in self.frames if r.status == "failed"]

    def stage_seconds(self) -> dict[str, float]:
        total: dict[str, float] = {}
        for r in self.frames:
            for k, v in r.seconds.items():
                total[k] = total.get(k, 0.0) + v
        return total

    def as_json(self) -> dict:
        return {
            "shot": self.shot,
            "output_dir": self.output_dir,
            "seconds": round(self.seconds, 3),
            "rendered": sum(r.status == "rendered" for r in self.frames),
            "skipped": sum(r.status == "skipped" for r in self.frames),
            "failed": [{"frame": r.frame, "error": r.error} for r in self.failed],
            "stage_seconds": {k: round(v, 3) for k, v in self.stage_seconds().items()},
            "contact_sheet": self.contact_sheet,
            "preview": self.preview,
            "frames": [dataclasses.asdict(r) for r in self.frames],
        }


def plan_frames(
    shot_path: str, options: RenderOptions, frames_text: str | None, *, resume: bool, overwrite: bool
) -> tuple[list[float], list[float], str]:
    """Which frames to render and which to skip; raise InputError when existing files would be lost.

    Returns ``(to_render, skipped, key)``.
    """
    from cinelens.shot import parse_frames

    shot = load_shot(shot_path, options.camera)
    frames = parse_frames(frames_text, start=shot.start, end=shot.end) if frames_text else shot.frames()
    key = render_key(shot_path, options)
    name = shot_name(shot_path)
    todo, skipped, existing = [], [], []
    for f in frames:
        paths = frame_paths(options.output_dir, name, f)
        if resume and frame_is_complete(paths, key):
            skipped.append(f)
            continue
        if paths["exr"].exists() and not (resume or overwrite):
            existing.append(f)
        todo.append(f)
    if existing:
        first = frame_paths(options.output_dir, name, existing[0])["exr"]
        raise InputError(
            f"{first} and {len(existing) - 1} other frame file(s) exist: pass --resume to keep "
            "finished frames or --overwrite to render them again"
        )
    return todo, skipped, key


def finish_shot(
    shot_path: str, options: RenderOptions, results: list[FrameResult], seconds: float
) -> ShotRender:
    """Write the contact sheet and the animated preview of every finished frame of the shot."""
    from cinelens.image.preview import animated_preview, contact_sheet

    name = shot_name(shot_path)
    out = ShotRender(str(shot_path), options.output_dir, sorted(results, key=lambda r: r.frame), seconds)
    done = [r for r in out.frames if r.status != "failed"]
    pngs = [frame_paths(options.output_dir, name, r.frame)["png"] for r in done]
    pngs_ok = [(r, p) for r, p in zip(done, pngs, strict=True) if p.is_file()]
    if pngs_ok:
        labels = [_label(r) for r, _ in pngs_ok]
        sheet = Path(options.output_dir) / f"{name}.contact.png"
        gif = Path(options.output_dir) / f"{name}.preview.gif"
        fps = float(load_shot(shot_path, options.camera).fps or 24.0)
        out.contact_sheet = str(contact_sheet([p for _, p in pngs_ok], labels, sheet, title=name))
        out.preview = str(animated_preview([p for _, p in pngs_ok], gif, fps=fps))
    return out


def _label(r: FrameResult) -> str:
    s = r.summary
    if not s:
        from cinelens.image import read_exr

        try:
            meta = read_exr(frame_paths_from_result(r)).metadata
            s = {k: meta.get(k) for k in ("f_number", "focus_distance_mm")}
        except (CinelensError, KeyError):
            s = {}
    text = frame_label(r.frame)
    if s.get("f_number"):
        text += f"  f/{float(s['f_number']):.3g}"
    if s.get("focus_distance_mm"):
        text += f"  {float(s['focus_distance_mm']):.0f} mm"
    return text


def frame_paths_from_result(r: FrameResult) -> Path:
    if "exr" in r.paths:
        return Path(r.paths["exr"])
    raise KeyError(r.frame)


def parse_resolution(text: str) -> tuple[int, int]:
    """``512x512`` -> (512, 512); OptionError otherwise."""
    from cinelens.shot import MAX_RESOLUTION

    try:
        w, h = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise OptionError("--resolution", text, "WIDTHxHEIGHT in pixels, e.g. 512x512") from None
    if not (1 <= w <= MAX_RESOLUTION and 1 <= h <= MAX_RESOLUTION):
        raise OptionError("--resolution", text, f"1..{MAX_RESOLUTION} px per side")
    return w, h
