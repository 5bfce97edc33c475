"""``cinelens focus``: the focus processor on a samples deep EXR or on any renderer's beauty + depth EXR."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from cinelens.budget import BudgetError
from cinelens.cli._common import UNITS_MM, check_output, parse_choice, parse_device, parse_number, parse_stops
from cinelens.cli._memory import max_memory_option
from cinelens.cli.app import app
from cinelens.errors import ImageReadError, OptionError, SampleError
from cinelens.optics.thin_lens import DEFAULT_FILM, FILMS


def parse_gate(text: str, width_px: int, height_px: int) -> tuple[float, float]:
    """``36x24`` (mm), ``36`` (width; height from the image's aspect) or a film-format preset name."""
    from cinelens.camera import FILM_FORMATS

    t = str(text).strip().lower()
    if t in FILM_FORMATS:
        f = FILM_FORMATS[t]
        w_mm, h_mm = f.width_mm, f.height_mm
    else:
        parts = t.split("x")
        if len(parts) not in (1, 2) or any(p.strip() == "" for p in parts):
            raise OptionError(
                "--gate",
                text,
                "WIDTHxHEIGHT in mm (e.g. 36x24), a width, or a preset: " + ", ".join(FILM_FORMATS),
            )
        w_mm = parse_number("--gate", parts[0])
        h_mm = parse_number("--gate", parts[1]) if len(parts) == 2 else w_mm * height_px / width_px
        if len(parts) == 1:
            return w_mm, h_mm
    if abs((w_mm / h_mm) / (width_px / height_px) - 1) > 0.01:
        raise OptionError(
            "--gate",
            text,
            f"a gate with the image's aspect ratio {width_px}x{height_px} "
            f"({width_px / height_px:.4g}); give only the width (e.g. --gate {w_mm:g}) to fit it",
        )
    return w_mm, h_mm


def _channels(img, names: list[str], option: str, path: str) -> list[int]:
    idx = []
    for n in names:
        if n not in img.channels:
            raise SampleError(
                f"{path}: no channel {n!r} ({option}); the image has: {', '.join(img.channels)}"
            )
        idx.append(img.channels.index(n))
    return idx


def _is_deep(path: str) -> bool:
    """Whether ``path`` is a deep image; ImageReadError when it cannot be opened at all."""
    from cinelens.image.io import open_image

    _, inp, _ = open_image(path)
    try:
        return bool(inp.spec().deep)
    finally:
        inp.close()


def _load_deep(path: str, device: str):
    from cinelens.samples.deepexr import read_deep_exr

    return read_deep_exr(path, device=device)


@app.command("focus")
def focus(
    input: Path = typer.Argument(
        ..., help="A samples deep EXR (cinelens trace) or a flat EXR with RGB + depth."
    ),
    output: Path = typer.Option(..., "-o", "--output", help="Output EXR (R, G, B, A + lens metadata)."),
    focal_length: str = typer.Option(
        None, "--focal-length", help="Focal length, mm (a samples EXR: from it)."
    ),
    f_stop: str = typer.Option(None, "--f-stop", help="f-number; 0 is a pinhole (a samples EXR: from it)."),
    focus_mm: str = typer.Option(None, "--focus", help="Focus distance, mm (a samples EXR: from it)."),
    gate: str = typer.Option(
        None,
        "--gate",
        help="Film gate WIDTHxHEIGHT mm, a width, or a preset name "
        "(default: a samples EXR's own gate, else 36x24).",
    ),
    depth_channel: str = typer.Option("Z", "--depth-channel", help="Depth channel of a flat EXR."),
    depth_units: str = typer.Option(
        "mm", "--depth-units", help="Units of the depth channel: mm, cm, m, in, ft."
    ),
    rgb_channels: str = typer.Option("R,G,B", "--rgb-channels", help="Colour channels of a flat EXR."),
    motion_channels: str = typer.Option(
        None, "--motion-channels", help="Two channels: film displacement over the shutter, px, +y down."
    ),
    motion_scale: str = typer.Option("1", "--motion-scale", help="Factor on the motion vectors (-1 flips)."),
    film: str = typer.Option(
        DEFAULT_FILM, "--film", help="Film convention: fixed-fov (film at F) or paper (eq. 8)."
    ),
    mode: str = typer.Option(None, "--mode", help="Compositing: layered (default) or paper (eq. 20's sum)."),
    psf: str = typer.Option("lommel", "--psf", help="PSF model of the tables: lommel, disk, gaussian, ..."),
    depth_attenuation: bool = typer.Option(
        False,
        "--depth-attenuation/--no-depth-attenuation",
        help="The 1/z^2 factor of eq. (20) (off by default).",
    ),
    normalise: bool = typer.Option(
        True, "--normalise/--no-normalise", help="Divide by eq. (20)'s denominator (off: plain energy splat)."
    ),
    subpixel: int = typer.Option(
        1, "--subpixel", help="Evaluate eq. (20) on NxN squares per pixel (paper: 2)."
    ),
    preview: Path = typer.Option(None, "--preview", help="PNG preview path (default: the output with .png)."),
    no_preview: bool = typer.Option(False, "--no-preview", help="Do not write a PNG preview."),
    exposure: str = typer.Option("0", "--exposure", help="Exposure of the PNG preview, stops."),
    device: str = typer.Option("cpu", "--device", help="torch device: cpu, cuda or cuda:N."),
    cache_dir: Path = typer.Option(None, "--cache-dir", help="Cache PSF tables here."),
    max_memory: str = max_memory_option(),
) -> None:
    """Defocus an image through a lens (P&C 1981 focus processor, eq. (20)): depth of field, motion blur."""
    import numpy as np

    from cinelens.camera import Camera, Filmback, Lens, Shutter
    from cinelens.focus import DEFAULT_MODE, MODES, FocusProcessor, samples_from_image
    from cinelens.image import read_exr, write_exr, write_png

    t0 = time.perf_counter()
    film = parse_choice("--film", film, FILMS)
    mode = parse_choice("--mode", mode, MODES) if mode else DEFAULT_MODE
    units = parse_choice("--depth-units", depth_units, UNITS_MM)
    if subpixel < 1 or subpixel > 8:
        raise OptionError("--subpixel", subpixel, "an integer 1..8")
    device = parse_device(device)
    stops = parse_stops("--exposure", exposure)
    check_output(output)
    path = str(input)
    if not input.is_file():
        raise ImageReadError(f"{path}: no such file")
    deep = _is_deep(path)
    meta_in: dict = {}
    if deep:
        buf = _load_deep(path, device)
        meta_in = dict(buf.metadata)
        width, height = buf.width_px, buf.height_px
    else:
        img = read_exr(path)
        height, width = img.height, img.width
        rgb = img.pixels[..., _channels(img, rgb_channels.split(","), "--rgb-channels", path)]
        if len(rgb_channels.split(",")) != 3:
            raise OptionError("--rgb-channels", rgb_channels, "three channel names, e.g. R,G,B")
        z = img.pixels[..., _channels(img, [depth_channel], "--depth-channel", path)[0]].astype(np.float64)
        # The colour's layer's A (R -> A, beauty.R -> beauty.A): premultiplied RGB with alpha (OpenEXR).
        layer = rgb_channels.split(",")[0].rpartition(".")[0]
        alpha_channel = f"{layer}.A" if layer else "A"
        alpha = img.pixels[..., img.channels.index(alpha_channel)] if alpha_channel in img.channels else None
        mv = None
        if motion_channels:
            names = motion_channels.split(",")
            if len(names) != 2:
                raise OptionError("--motion-channels", motion_channels, "two channel names, e.g. MX,MY")
            mv = img.pixels[..., _channels(img, names, "--motion-channels", path)] * parse_number(
                "--motion-scale", motion_scale, positive=False
            )
    lens_meta = meta_in.get("lens", {}) if isinstance(meta_in.get("lens"), dict) else {}

    def value(opt_text, option, key, positive_zero=False):
        if opt_text is not None:
            return parse_number(option, opt_text, allow_zero=positive_zero)
        for k in (key, f"{key}_mm"):
            if k in lens_meta:
                return float(lens_meta[k])
            if k in meta_in:
                return float(meta_in[k])
        raise OptionError(option, None, "a value (required for a flat EXR)")

    F_mm = value(focal_length, "--focal-length", "focal_length")
    n = value(f_stop, "--f-stop", "f_number", positive_zero=True)
    U = value(focus_mm, "--focus", "focus_distance")
    lens = Lens(F_mm, n, U)
    cam_meta = meta_in.get("camera", {}) if isinstance(meta_in.get("camera"), dict) else {}
    if gate is None and "filmback_mm" in cam_meta:
        gw, gh = (float(v) for v in cam_meta["filmback_mm"])
    else:
        gw, gh = parse_gate(gate or "36x24", width, height)
    if "shutter" in cam_meta:
        shutter = Shutter(*(float(v) for v in cam_meta["shutter"]))
    elif deep:
        shutter = Shutter(*buf.shutter) if buf.shutter[1] > buf.shutter[0] else Shutter()
    else:  # a flat image's vectors span the shutter centred on the frame
        shutter = Shutter(-0.5, 0.5) if mv is not None else Shutter()
    off = [float(v) for v in cam_meta.get("offset_mm", (0.0, 0.0))] if gate is None else [0.0, 0.0]
    cam = Camera(lens, Filmback(gw, gh, width, height, off[0], off[1]), shutter)
    if not deep:
        buf = samples_from_image(
            rgb,
            z * UNITS_MM[units],
            alpha=alpha,
            motion_px=mv,
            camera=cam,
            film=film,
            source=path,
            depth_channel=depth_channel,
            alpha_channel=alpha_channel,
            device=device,
        )
    proc = FocusProcessor(
        mode=mode,
        film=film,
        psf=psf,
        depth_attenuation=depth_attenuation,
        normalise=normalise,
        subpixel=subpixel,
        cache_dir=str(cache_dir) if cache_dir else None,
    )
    try:
        res = proc(buf, cam)
    except BudgetError as err:  # the PSF bank's estimate: name the flags that shaped it
        given = [
            f"{flag} {text}"
            for flag, text in (
                ("--f-stop", f_stop),
                ("--focal-length", focal_length),
                ("--focus", focus_mm),
                ("--gate", gate),
            )
            if text is not None
        ]
        if err.where.startswith("raster "):
            raise err.at(f"--subpixel {subpixel}" if subpixel > 1 else path) from None
        if err.where == "motion paths":
            moving = f"--motion-channels {motion_channels}" if motion_channels else f"{path} (its motion)"
            raise err.at(
                moving + (f" with --motion-scale {motion_scale}" if motion_scale != "1" else "")
            ) from None
        raise err.at(", ".join(given) or f"{path} (its lens and depths)") from None
    rgba = res.image[0].permute(1, 2, 0).cpu().numpy()
    if not np.isfinite(rgba).all():  # finite input whose sums overflow float32: refuse, write nothing
        peak = float(buf.rgb.abs().max()) if len(buf) else 0.0
        raise SampleError(
            f"{path}: the result overflows float32 (the brightest colour value is {peak:g}); "
            "expected colour values below about 1e30"
        )
    meta = dict(res.metadata, source=path)
    write_exr(output, {"R,G,B,A": rgba}, meta)
    written = [str(output)]
    if not no_preview:
        pv = preview or output.with_suffix(".png")
        write_png(pv, rgba[..., :3], exposure=stops)
        written.append(str(pv))
    typer.echo(
        f"focus: {width}x{height}, {F_mm:g} mm f/{n:g} focused at {U:g} mm, film {film}, mode {mode}, "
        f"{len(res.bank.tables)} PSF tables, {time.perf_counter() - t0:.2f} s -> {', '.join(written)}"
    )
