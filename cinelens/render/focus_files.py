"""``cinelens focus`` on one file as renderers write them: read -> samples -> focus -> write.

:func:`focus_file` takes a samples deep EXR, any renderer's deep EXR or a flat EXR (single- or
multi-part; :mod:`.focus_input` finds the colour, depth and depth unit), the lens from the options, a
USD camera at the frame's time or the file's header (:mod:`.focus_lens`), focuses the samples
(:class:`cinelens.focus.FocusProcessor`, PSF banks kept in process: :mod:`.focus_banks`) and writes
the EXR (and its PNG preview, and with ``--deep-out`` the layers as a deep EXR) atomically.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from cinelens.budget import BudgetError
from cinelens.camera import Camera, Filmback, Shutter
from cinelens.errors import ImageReadError, OptionError, SampleError
from cinelens.focus.deep_layers import deep_layers
from cinelens.image.deep_out import write_deep_layers
from cinelens.image.io import write_exr, write_png
from cinelens.render import focus_banks
from cinelens.render.focus_input import (
    deep_kind,
    depth_unit_of,
    flat_samples,
    read_flat,
    standard_deep_samples,
    unit_named_in_depth_errors,
)
from cinelens.render.focus_job import FocusJob, FrameOutcome
from cinelens.render.focus_lens import camera_time, gate_from, lens_from, usd_camera
from cinelens.render.stopwatch import Stopwatch
from cinelens.samples.deep_input import read_deep_image
from cinelens.samples.deepexr import read_deep_exr


class MarginWarning(UserWarning):
    """A samples file traced with less margin around its frame than its lens blurs in from outside."""


def check_traced_margin(buf, cam: Camera, film: str, path: str) -> None:
    """Warn (:class:`MarginWarning`) when ``buf``'s traced margin is under the largest CoC radius of its
    depths on ``cam``'s lens: the light from beyond the margin is missing, and the border darkens."""
    if cam.lens.is_pinhole or not len(buf):
        return
    d = buf.depth.double()
    d = d[torch.isfinite(d) & (d > cam.lens.focal_length_mm * 1.0001)]
    if not d.numel():
        return
    need = cam.lens.largest_coc_radius_px(float(d.min()), float(d.max()), cam.filmback, film)
    have = float(buf.overscan_px)
    if have + 1.0 < need:
        warnings.warn(
            MarginWarning(
                f"{path}: traced with a {have:g} px margin, but this lens blurs up to {need:.0f} px in from "
                "outside the frame: the frame's border is darker and more transparent than it should be "
                "(trace it with --overscan auto, as shot render does)"
            ),
            stacklevel=2,
        )


def focus_file(
    input_path: str | Path,
    output_path: str | Path,
    job: FocusJob,
    *,
    frame: float | None = None,
    extra_metadata: dict | None = None,
    preview_path: str | Path | None = None,
    progress: Callable[[str], None] | None = None,
    deep_path: str | Path | None = None,
) -> FrameOutcome:
    """Refocus one file and write ``output_path`` (EXR: R, G, B, A + metadata) and its PNG preview.

    Parameters
    ----------
    input_path, output_path : path
    job : FocusJob
    frame : float, optional
        The USD time code of the camera's lens (a sequence's frame number); default the file's
        ``cinelens:frame``, else the number its name ends with (``beauty.1005.exr``), else the
        shot's first frame.
    extra_metadata : dict, optional
        Added to the output's metadata (the sequence's resume key).
    preview_path : path, optional
        The PNG preview (default: the output with ``.png``), when ``job.preview``.
    progress : callable, optional
        ``progress(stage)`` as each stage (read, focus, write) starts.
    deep_path : path, optional
        Also write the layered composite's layers as a deep EXR there (``job.mode`` "layered";
        :mod:`cinelens.image.deep_out`), before the flat output.

    Returns
    -------
    FrameOutcome
        ``status`` "done"; ``line`` the one-line description of the channels chosen (empty for a
        samples file); ``seconds`` per stage.

    Raises
    ------
    CinelensError
        One line naming the file and what is wrong (every missing lens value at once).
    """
    out = FrameOutcome(float(frame) if frame is not None else 0.0, "done")
    watch = Stopwatch(out.seconds, progress)

    path = str(input_path)
    if deep_path is not None and job.mode != "layered":
        raise OptionError("--deep-out", str(deep_path), "--mode layered (paper mode has no layers)")
    if not Path(path).is_file():
        raise ImageReadError(f"{path}: no such file")
    watch.start("read")
    shot = usd_camera(job.camera, job.camera_prim) if job.camera else None
    flat, deep_buf, deep = None, None, None
    kind = deep_kind(path)
    if kind == "samples":
        deep_buf = read_deep_exr(path, device=job.device)
        meta_in, width, height = dict(deep_buf.metadata), deep_buf.width_px, deep_buf.height_px
    elif kind == "standard":  # any renderer's deep EXR
        deep = read_deep_image(path, rgb=job.rgb_channels, depth=job.depth_channel)
        meta_in, width, height = dict(deep.metadata), deep.width, deep.height
        k_mm, deep_unit = depth_unit_of(job, deep.parts, deep.choice, shot)
        back = f" and back {deep.zback_channel}" if deep.zback_channel else ""
        out.line = "using deep " + deep.choice.describe(deep_unit) + back
    else:
        flat = read_flat(path, job, shot)
        meta_in, (height, width) = flat.metadata, flat.rgb.shape[:2]
        out.line = "using " + flat.choice.describe(flat.unit_text)
    camera = None
    if shot is not None:
        out.frame = camera_time(shot, frame, meta_in, path)
        camera = shot.camera_at(out.frame).camera
    elif frame is None and isinstance(meta_in.get("frame"), int | float):
        out.frame = float(meta_in["frame"])
    lens, lens_sources = lens_from(job, meta_in, camera, path)
    gw, gh, off, gate_source = gate_from(job, meta_in, camera, width, height)
    buf = deep_buf
    if deep is not None:
        buf = standard_deep_samples(
            deep, k_mm, deep_unit, path, job, Camera(lens, Filmback(gw, gh, width, height, *off))
        )
    if flat is not None:
        with unit_named_in_depth_errors(flat.unit_text):
            buf = flat_samples(flat, path, job, lens, Filmback(gw, gh, width, height, off[0], off[1]))
    cam_meta = meta_in.get("camera") if isinstance(meta_in.get("camera"), dict) else {}
    if flat is None and "shutter" in cam_meta:
        shutter = Shutter(*(float(v) for v in cam_meta["shutter"]))
    else:
        shutter = Shutter(*buf.shutter) if buf.shutter[1] > buf.shutter[0] else Shutter()
    cam = Camera(lens, Filmback(gw, gh, width, height, off[0], off[1]), shutter)
    if deep_buf is not None:
        check_traced_margin(buf, cam, job.film, path)
    watch.start("focus")
    reused = focus_banks.BANK_STATS["reused"]
    try:
        res = job.processor()(buf, cam, layers=deep_path is not None)
    except BudgetError as err:  # the PSF bank's estimate: name what shaped it
        raise located(err, job, path, lens_sources) from None
    rgba = res.image[0].permute(1, 2, 0).cpu().numpy()
    if not np.isfinite(rgba).all():  # finite input whose sums overflow float32: refuse, write nothing
        peak = float(buf.rgb.abs().max()) if len(buf) else 0.0
        raise SampleError(
            f"{path}: the result overflows float32 (the brightest colour value is {peak:g}); "
            "expected colour values below about 1e30"
        )
    watch.start("write")
    meta = dict(res.metadata, source=path)
    meta["lens_source"] = {**lens_sources, "gate": gate_source}
    if camera is not None:
        meta["camera"] = f"{job.camera}:{shot.camera_path}"
        meta["frame"] = out.frame
    elif "frame" in meta_in:
        meta["frame"] = meta_in["frame"]
    if flat is not None:
        ch = flat.choice
        meta["channels"] = {
            "rgb": [c.name for c in ch.rgb],
            "depth": ch.depth.name,
            "depth_part": ch.depth.part,
            "depth_units": flat.unit_text.split(" ")[0],
        }
    if deep is not None:
        meta["channels"] = dict(buf.metadata["deep_input"]["channels"], depth_units=deep_unit.split(" ")[0])
        meta["deep_input"] = {k: v for k, v in buf.metadata["deep_input"].items() if k != "channels"}
    meta.update(extra_metadata or {})
    output = Path(output_path)
    deep_info = None
    if deep_path is not None:  # first: a deep file that cannot be written leaves no flat one either
        layers = deep_layers(res.layers or [], width, height)
        write_deep_layers(deep_path, layers, meta)
        deep_info = {"samples": len(layers), "layers": len(res.layers or [])}
    write_exr(output, {"R,G,B,A": rgba}, meta)  # atomic: the file appears whole or not at all
    out.paths["exr"] = str(output)
    if deep_path is not None:
        out.paths["deep"] = str(deep_path)
    if job.preview:
        pv = Path(preview_path) if preview_path else output.with_suffix(".png")
        pv.parent.mkdir(parents=True, exist_ok=True)  # like every output folder
        write_png(pv, rgba[..., :3], exposure=job.exposure)
        out.paths["png"] = str(pv)
    watch.stop()
    out.summary = {
        "width": width,
        "height": height,
        "focal_length_mm": float(lens.focal_length_mm),
        "f_number": float(lens.f_number),
        "focus_distance_mm": float(lens.focus_distance_mm),
        "gate_mm": [float(gw), float(gh)],
        "lens_source": meta["lens_source"],
        "channels": meta.get("channels"),
        "psf_tables": len(res.bank.tables),
        "bank_reused": focus_banks.BANK_STATS["reused"] > reused,
        **({"deep": deep_info} if deep_info is not None else {}),
        "seconds": round(watch.elapsed(), 4),
    }
    return out


def located(err: BudgetError, job: FocusJob, path: str, sources: dict) -> BudgetError:
    """A budget error of the focus stage, located at what shaped the estimate: ``--subpixel`` or the
    file (the raster), the motion channels (the motion paths), else the lens flags as typed (the PSF bank)."""
    if err.where.startswith("raster "):
        return err.at(f"--subpixel {job.subpixel}" if job.subpixel > 1 else path)
    if err.where == "motion paths":
        moving = (
            f"--motion-channels {','.join(job.motion_channels)}"
            if job.motion_channels
            else f"{path} (its motion)"
        )
        return err.at(
            moving + (f" with --motion-scale {job.motion_scale:g}" if job.motion_scale != 1 else "")
        )
    given = [f"{flag} {text}" for flag, text in job.given]
    if "camera" in sources.values():
        given.append(f"--camera {job.camera}")
    return err.at(", ".join(given) or f"{path} (its lens and depths)")
