"""``cinelens focus``: the focus processor on a samples deep EXR or on any renderer's EXR (one or a sequence).

A thin layer over :mod:`cinelens.render.focus_files` and :mod:`cinelens.render.focus_sequence`: parse
the flags, build one :class:`~cinelens.render.focus_job.FocusJob`, then refocus one file
(:func:`focus_file`) or every frame of a pattern (:func:`focus_frame` through
:func:`cinelens.farm.run_frames`, with ``shot render``'s progress bar, ``--resume`` and ``--workers``).
"""

from __future__ import annotations

import time
from pathlib import Path

import typer

from cinelens.cli._common import (
    UNITS_MM,
    check_not_an_input,
    check_output,
    command_seconds,
    json_option,
    parse_choice,
    parse_device,
    parse_number,
    parse_sectors,
    parse_stops,
    print_result,
    same_file,
)
from cinelens.cli._memory import cache_max_option, max_memory_option
from cinelens.cli.app import app
from cinelens.errors import InputError, OptionError
from cinelens.optics.thin_lens import DEFAULT_FILM, FILMS


def parse_gate(text: str, width_px: int, height_px: int) -> tuple[float, float]:
    """``36x24`` (mm), ``36`` (width; height from the image's aspect) or a film-format preset name."""
    from cinelens.render.focus_lens import parse_gate as parse

    return parse(text, width_px, height_px)


def _names(option: str, text: str | None, count: int, example: str) -> tuple[str, ...] | None:
    if text is None:
        return None
    names = tuple(n.strip() for n in str(text).split(","))
    if len(names) != count or not all(names):
        raise OptionError(option, text, f"{count} channel names, e.g. {example}")
    return names


@app.command("focus")
def focus(
    ctx: typer.Context,
    input: Path = typer.Argument(
        ...,
        help="A samples deep EXR (cinelens trace), any renderer's deep EXR (R, G, B, A, Z, ZBack), "
        "a flat EXR with RGB + depth (any part of a "
        "multi-part file), or a sequence: beauty.####.exr or beauty.%04d.exr.",
    ),
    output: Path = typer.Option(
        ...,
        "-o",
        "--output",
        help="Output EXR (R, G, B, A + lens metadata); a pattern (out/beauty.####.exr) for a sequence.",
    ),
    focal_length: str = typer.Option(
        None, "--focal-length", "-F", help="Focal length, mm (default: the camera's, else the file's header)."
    ),
    f_stop: str = typer.Option(
        None,
        "--f-stop",
        "-n",
        help="f-number; 0 is a pinhole (default: the camera's, else the file's header).",
    ),
    focus_mm: str = typer.Option(
        None, "--focus", "-U", help="Focus distance, mm (default: the camera's, else the file's header)."
    ),
    gate: str = typer.Option(
        None,
        "--gate",
        help="Film gate WIDTHxHEIGHT mm, a width (height from the image's aspect), or a preset name "
        "(default: the camera's, else the file's, else 36 mm wide).",
    ),
    camera: str = typer.Option(
        None,
        "--camera",
        help="A USD camera for the lens, focus and f-stop at each frame: shot.usda[:/path/to/Camera].",
    ),
    frames: str = typer.Option(
        None,
        "--frames",
        "-f",
        help="Frames of a sequence: 12, 1-48, 1-48x2 or 1,5,9-12 (default: all on disk).",
    ),
    depth_channel: str = typer.Option(
        None,
        "--depth-channel",
        help="Depth channel of a flat EXR (default: detected, e.g. Z, ViewLayer.Depth.Z).",
    ),
    depth_units: str = typer.Option(
        None,
        "--depth-units",
        help="Units of the depth channel: mm, cm, m, in, ft (default: the file's, else the camera's "
        "scene units, else mm).",
    ),
    rgb_channels: str = typer.Option(
        None, "--rgb-channels", help="Colour channels of a flat EXR (default: detected, e.g. R,G,B)."
    ),
    motion_channels: str = typer.Option(
        None, "--motion-channels", help="Two channels: film displacement over the shutter, px, +y down."
    ),
    motion_scale: str = typer.Option("1", "--motion-scale", help="Factor on the motion vectors (-1 flips)."),
    film: str = typer.Option(
        DEFAULT_FILM, "--film", help="Film convention: fixed-fov (film at F) or paper (eq. 8)."
    ),
    mode: str = typer.Option(None, "--mode", help="Compositing: layered (default) or paper (eq. 20's sum)."),
    psf: str = typer.Option(
        "lommel",
        "--psf",
        help="PSF model of the tables: lommel (diffraction), disk, gaussian, polygon, or one registered.",
    ),
    depth_attenuation: bool = typer.Option(
        False,
        "--depth-attenuation/--no-depth-attenuation",
        help="The paper's 1/z^2 factor of eq. (20) (off by default: it lets a far background vanish).",
    ),
    normalise: bool = typer.Option(
        True, "--normalise/--no-normalise", help="Divide by eq. (20)'s denominator (off: plain energy splat)."
    ),
    aperture_sectors: str = typer.Option(
        "auto",
        "--aperture-sectors",
        metavar="[auto|N]",
        help="Layered mode: composite once per equal sector of the lens and average, so occlusion follows "
        "where a ray crosses the lens (a blurred surface over another blurred one). auto (default): 8 "
        "sectors only where that happens, the whole lens at once elsewhere; N (1-64) forces N everywhere "
        "(8: about 2-3x the cost).",
    ),
    subpixel: int = typer.Option(
        1, "--subpixel", help="Evaluate eq. (20) on NxN squares per pixel (paper: 2)."
    ),
    preview: Path = typer.Option(
        None, "--preview", help="PNG preview path of one frame (default: the output with .png)."
    ),
    no_preview: bool = typer.Option(False, "--no-preview", help="Do not write PNG previews."),
    deep_out: Path = typer.Option(
        None,
        "--deep-out",
        help="Also write a deep EXR (R, G, B, A, Z in mm, ZBack): one sample per layer of the layered "
        "composite per pixel, front to back, flattening to the output. One file, --mode layered.",
    ),
    exposure: str = typer.Option("0", "--exposure", help="Exposure of the PNG preview, stops."),
    device: str = typer.Option("cpu", "--device", help="torch device: cpu, cuda or cuda:N."),
    cache_dir: Path = typer.Option(None, "--cache-dir", help="Cache PSF tables here."),
    resume: bool = typer.Option(
        False, "--resume", help="A sequence: skip frames already done with these settings."
    ),
    overwrite: bool = typer.Option(
        False, "--overwrite", help="A sequence: process over existing output frames."
    ),
    workers: int = typer.Option(
        0, "--workers", help="A sequence: start a local dask cluster of N processes (at most one per core)."
    ),
    scheduler: str = typer.Option(
        None,
        "--scheduler",
        help="A sequence: a farm's dask scheduler tcp://HOST:PORT; default from the variable "
        "$DASK_SCHEDULER_ADDRESS",
    ),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="Print nothing but errors."),
    max_memory: str = max_memory_option(),
    cache_max: str | None = cache_max_option(),
    as_json: bool = json_option(),
) -> None:
    """Defocus an image or a sequence through a lens (P&C 1981 focus processor, eq. (20)).

    Depth of field and motion blur for any renderer's EXRs: colour and depth are found across
    every part of the file (Blender, Arnold, RenderMan, Karma, Nuke names), the depth unit from
    the file or the camera; the lens from the options, a USD camera (--camera, animated: its time
    samples per frame) or cinelens's own EXR header.
    """
    from cinelens.focus import DEFAULT_MODE, MODES, PSF_MODELS
    from cinelens.render.focus_files import focus_file
    from cinelens.render.focus_job import FocusJob
    from cinelens.render.focus_lens import split_camera
    from cinelens.render.focus_sequence import FramePattern

    t0 = time.perf_counter()
    if subpixel < 1 or subpixel > 8:
        raise OptionError("--subpixel", subpixel, "an integer 1..8")
    aperture_sectors = parse_sectors(aperture_sectors, mode)
    psf = parse_choice("--psf", psf, PSF_MODELS)  # (before the lens: every flag's error names its flag)
    cam_file, cam_prim = split_camera(camera) if camera else (None, None)
    if cam_file is not None and not Path(cam_file).is_file():
        raise InputError(f"--camera {camera}: no such file {cam_file}")
    job = FocusJob(
        focal_length_mm=parse_number("--focal-length", focal_length) if focal_length is not None else None,
        f_number=parse_number("--f-stop", f_stop, allow_zero=True) if f_stop is not None else None,
        focus_distance_mm=parse_number("--focus", focus_mm) if focus_mm is not None else None,
        gate=gate,
        rgb_channels=_names("--rgb-channels", rgb_channels, 3, "R,G,B"),
        depth_channel=depth_channel,
        depth_units=parse_choice("--depth-units", depth_units, UNITS_MM) if depth_units is not None else None,
        motion_channels=_names("--motion-channels", motion_channels, 2, "MX,MY"),
        motion_scale=parse_number("--motion-scale", motion_scale, positive=False),
        camera=cam_file,
        camera_prim=cam_prim,
        mode=parse_choice("--mode", mode, MODES) if mode else DEFAULT_MODE,
        film=parse_choice("--film", film, FILMS),
        psf=psf,
        depth_attenuation=depth_attenuation,
        normalise=normalise,
        subpixel=subpixel,
        aperture_sectors=aperture_sectors,
        cache_dir=str(cache_dir) if cache_dir else None,
        device=parse_device(device),
        preview=not no_preview,
        exposure=parse_stops("--exposure", exposure),
        given=tuple(
            (flag, str(text))
            for flag, text in (
                ("--f-stop", f_stop),
                ("--focal-length", focal_length),
                ("--focus", focus_mm),
                ("--gate", gate),
            )
            if text is not None
        ),
    )
    F, U = job.focal_length_mm, job.focus_distance_mm
    if F is not None and U is not None and U <= F:  # (named here, where the flags are known)
        raise OptionError(
            "--focus", focus_mm, f"a distance beyond the focal length {F:g} mm (--focal-length)"
        )
    in_pattern, out_pattern = FramePattern.parse(str(input)), FramePattern.parse(str(output))
    if deep_out is not None:
        _check_deep_out(deep_out, output, job.mode, in_pattern is not None or out_pattern is not None)
    if in_pattern is not None or out_pattern is not None:
        from cinelens.cli.focus_sequence import run_sequence

        if in_pattern is None:
            raise OptionError(
                "-o/--output", str(output), "a file name (the input is one file, not a pattern)"
            )
        if out_pattern is None:
            raise OptionError(
                "-o/--output", str(output), "a pattern such as out/beauty.####.exr for a sequence"
            )
        if preview is not None:
            raise OptionError(
                "--preview", str(preview), "no --preview for a sequence (each frame's is <output>.png)"
            )
        if not out_pattern.tail.lower().endswith(".exr"):
            raise OptionError("-o/--output", str(output), "a pattern ending in .exr")
        run_sequence(
            ctx, in_pattern, out_pattern, job, frames, resume, overwrite, workers, scheduler, quiet, as_json
        )
        return
    inputs = [input, cam_file]  # no output may be one of them, nor one of the other outputs
    check_output(output, inputs)
    if preview is not None:
        check_not_an_input("--preview", preview, [*inputs, output])
    if deep_out is not None:
        check_not_an_input("--deep-out", deep_out, [*inputs, preview])  # (the output: _check_deep_out)
    if resume or workers:
        raise OptionError(
            "--resume" if resume else "--workers", "with one file", "an input pattern (beauty.####.exr)"
        )
    frame = None
    if frames is not None:  # one file: the camera's time
        from cinelens.shot.frames import parse_frames

        listed = parse_frames(frames)
        if len(listed) != 1 or job.camera is None:
            raise OptionError(
                "--frames", frames, "an input pattern, or one frame (the camera's time) with --camera"
            )
        frame = listed[0]
    out = focus_file(input, output, job, frame=frame, preview_path=preview, deep_path=deep_out)
    s = out.summary
    text = (
        f"focus: {s['width']}x{s['height']}, {s['focal_length_mm']:g} mm f/{s['f_number']:g} focused at "
        f"{s['focus_distance_mm']:g} mm, film {job.film}, mode {job.mode}, {s['psf_tables']} PSF tables, "
        f"{time.perf_counter() - t0:.2f} s to read, focus and write ({command_seconds():.2f} s in all, as "
        f"--json's seconds) -> {', '.join(out.paths.values())}"
    )
    if out.line and not (quiet or as_json):
        typer.echo(f"cinelens: {out.line}")
    if quiet and not as_json:
        return
    result = {
        "command": "focus",
        "input": str(input),
        "outputs": {
            "image": out.paths["exr"],
            **({"deep": out.paths["deep"]} if "deep" in out.paths else {}),
            **({"preview": out.paths["png"]} if "png" in out.paths else {}),
        },
        "resolution": [s["width"], s["height"]],
        "focal_length_mm": s["focal_length_mm"],
        "f_stop": s["f_number"],
        "focus_distance_mm": s["focus_distance_mm"],
        "gate_mm": s["gate_mm"],
        "lens_source": s["lens_source"],
        "channels": s.get("channels"),
        "chosen": out.line or None,
        "film": job.film,
        "mode": job.mode,
        "psf_tables": s["psf_tables"],
        **({"deep": s["deep"]} if "deep" in s else {}),
    }
    print_result(as_json, text, result)


def _check_deep_out(deep_out: Path, output: Path, mode: str, sequence: bool) -> None:
    """``--deep-out``: a .exr file other than the output, of one frame, in the layered mode; its folder is
    created if missing (one line naming what is wrong otherwise)."""
    from cinelens.cli._common import ensure_folder

    if sequence:
        raise OptionError("--deep-out", str(deep_out), "one input file (--deep-out is single-frame only)")
    if mode != "layered":
        raise OptionError(
            "--deep-out",
            str(deep_out),
            "--mode layered (paper mode's eq. (20) sum has no layers to keep apart)",
        )
    if deep_out.suffix.lower() != ".exr":
        raise OptionError("--deep-out", str(deep_out), "a path ending in .exr")
    if same_file(deep_out, output):
        raise OptionError("--deep-out", str(deep_out), "a file other than -o/--output's")
    if deep_out.is_dir():
        raise InputError(f"--deep-out {deep_out}: is a directory")
    ensure_folder(deep_out.parent, f"--deep-out {deep_out}: the directory")
