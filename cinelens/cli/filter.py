"""``cinelens filter``: star, diffraction, distortion, fade and cross-dissolve on any scene-linear EXR."""

from __future__ import annotations

import re
from pathlib import Path

import typer

from cinelens.cli._common import parse_choice, parse_number, parse_number_list
from cinelens.cli.app import app
from cinelens.errors import ImageIOError, InputError, OptionError
from cinelens.optics.spectrum import DEFAULT_WAVELENGTH_NM

filter_app = typer.Typer(
    help="Special-effect filters on scene-linear EXRs: star, diffraction, distort, fade, dissolve.",
    no_args_is_help=True,
)
app.add_typer(filter_app, name="filter")

FRAME_TOKEN = re.compile(r"(#+|%0?(\d*)d)")


# ------------------------------------------------------------------------------------------- helpers


def _read(path: Path, rgb_channels: str):
    """(ExrImage, rgb index list) with a one-line error when the file or a channel is missing."""
    from cinelens.image import read_exr

    img = read_exr(path)
    names = [n.strip() for n in str(rgb_channels).split(",")]
    if len(names) != 3 or any(not n for n in names):
        raise OptionError("--rgb-channels", rgb_channels, "three channel names, e.g. R,G,B")
    missing = [n for n in names if n not in img.channels]
    if missing:
        raise InputError(
            f"{path}: no channel {missing[0]!r} (--rgb-channels); the image has: {', '.join(img.channels)}"
        )
    return img, [img.channels.index(n) for n in names]


def _check_output(output: Path) -> None:
    if output.suffix.lower() != ".exr":
        raise OptionError("-o/--output", str(output), "a path ending in .exr")
    if not output.parent.exists():
        raise InputError(f"{output}: the output directory {output.parent} does not exist")


def _device(device: str):
    import torch

    dev = parse_choice("--device", device, ("cpu", "cuda"))
    if dev == "cuda" and not torch.cuda.is_available():
        raise OptionError("--device", device, "cpu (CUDA is not available here)")
    return torch.device(dev)


def _to_tensor(pixels, idx, device):
    import torch

    return torch.as_tensor(pixels[..., idx].copy()).permute(2, 0, 1)[None].to(device)


def _write(output: Path, img, pixels, meta: dict) -> None:
    from cinelens.image import write_exr

    layers = {",".join(img.channels): pixels}
    metadata = dict(img.metadata)
    metadata.update(meta)
    write_exr(output, layers, metadata)


def _put_rgb(img, idx, rgb_tensor):
    out = img.pixels.copy()
    out[..., idx] = rgb_tensor[0].permute(1, 2, 0).detach().cpu().numpy()
    return out


def _aperture(blades: int, rotation: str, curvature: str):
    from cinelens.camera.lens import ApertureShape

    if blades < 0:
        raise OptionError("--blades", blades, "0 (a circle) or a number of blades >= 3")
    return ApertureShape(
        blades,
        parse_number("--blade-rotation", rotation, positive=False),
        parse_number("--curvature", curvature, allow_zero=True),
    )


def _scale(scale: str | None, f_stop: str, pixel_um: str | None, width: int) -> float:
    """Pixels per unit pupil frequency: --scale, or 2 λ n / p from --f-stop and the pixel pitch."""
    from cinelens.optics.aperture import pattern_scale_px

    if scale is not None:
        return parse_number("--scale", scale)
    n = parse_number("--f-stop", f_stop)
    pitch_mm = parse_number("--pixel-um", pixel_um) * 1e-3 if pixel_um is not None else 36.0 / width
    return pattern_scale_px(DEFAULT_WAVELENGTH_NM, n, pitch_mm)


def _fraction(option: str, text: str) -> float:
    v = parse_number(option, text, allow_zero=True)
    if v > 1:
        raise OptionError(option, text, "a fraction between 0 and 1")
    return v


def _odd(option: str, value: int | None) -> int | None:
    if value is not None and (value < 1 or value % 2 == 0):
        raise OptionError(option, value, "an odd number of pixels >= 1")
    return value


def _cache(cache_dir: Path | None):
    from cinelens.filters.kernels import KERNEL_CACHE, KernelCache

    return KernelCache(directory=cache_dir) if cache_dir is not None else KERNEL_CACHE


# ------------------------------------------------------------------------------------------- star


@filter_app.command("star")
def star(
    input: Path = typer.Argument(
        ..., help="Scene-linear EXR (any channels; the filter acts on --rgb-channels)."
    ),
    output: Path = typer.Option(
        ..., "-o", "--output", help="Output EXR (every input channel, RGB filtered)."
    ),
    points: int = typer.Option(6, "--points", help="Spikes: 4, 6 or 8 (2, 3 or 4 crossed gratings)."),
    rotation: str = typer.Option(
        "0", "--rotation", help="Direction of the first spike, degrees CCW from +x."
    ),
    strength: str = typer.Option(
        "0.1", "--strength", help="Fraction of the light the filter diffracts, 0..1."
    ),
    threshold: str = typer.Option(
        "0", "--threshold", help="Luminance below which light is left alone (0: none)."
    ),
    length: str = typer.Option(
        None, "--length", help="Spike length at 550 nm, px (default 4% of the width)."
    ),
    spacing: str = typer.Option(
        None, "--spacing", help="First diffraction order at 550 nm, px (default length/25)."
    ),
    falloff: str = typer.Option(
        "0", "--falloff", help="Artistic fade of the spikes, exp(-r/FALLOFF), px (0: none)."
    ),
    blades: int = typer.Option(
        0, "--blades", help="Iris blades (0: circle); each order is the iris's pattern."
    ),
    blade_rotation: str = typer.Option("0", "--blade-rotation", help="Iris rotation, degrees."),
    curvature: str = typer.Option("0", "--curvature", help="Blade curvature 0 (straight) .. 1 (circle)."),
    f_stop: str = typer.Option(
        "8", "--f-stop", help="f-number: sets the iris pattern's scale with --pixel-um."
    ),
    pixel_um: str = typer.Option(None, "--pixel-um", help="Pixel pitch, µm (default: a 36 mm wide gate)."),
    size: int = typer.Option(None, "--size", help="Kernel side, px, odd (default 1.25x the reddest spike)."),
    rgb_channels: str = typer.Option("R,G,B", "--rgb-channels", help="The three colour channels."),
    device: str = typer.Option("cpu", "--device", help="torch device: cpu or cuda."),
    cache_dir: Path = typer.Option(None, "--cache-dir", help="Keep built kernels here (default: memory)."),
) -> None:
    """Cross-screen star filter: spectral spikes from the grating's Fraunhofer orders."""
    from cinelens.filters.kernels import STAR_POINTS
    from cinelens.filters.star import star_filter

    if points not in STAR_POINTS:
        raise OptionError("--points", points, "4, 6 or 8")
    s = _fraction("--strength", strength)
    thr = parse_number("--threshold", threshold, allow_zero=True)
    rot = parse_number("--rotation", rotation, positive=False)
    ap = _aperture(blades, blade_rotation, curvature)
    _odd("--size", size)
    _check_output(output)
    dev = _device(device)
    img, idx = _read(input, rgb_channels)
    length_px = parse_number("--length", length) if length is not None else 0.04 * img.width
    spacing_px = parse_number("--spacing", spacing) if spacing is not None else length_px / 25.0
    fo = parse_number("--falloff", falloff, allow_zero=True)
    if spacing_px >= length_px:
        raise OptionError(
            "--spacing",
            spacing if spacing is not None else spacing_px,
            f"less than --length ({length_px:g} px)",
        )
    rgb = _to_tensor(img.pixels, idx, dev)
    out = star_filter(
        rgb,
        points,
        strength=s,
        rotation_deg=rot,
        length_px=length_px,
        spacing_px=spacing_px,
        threshold=thr,
        falloff_px=fo,
        aperture=ap,
        scale_px=_scale(None, f_stop, pixel_um, img.width),
        size=size,
        cache=_cache(cache_dir),
    )
    meta = {
        "filter": "star",
        "star": {
            "points": points,
            "rotation_deg": rot,
            "strength": s,
            "threshold": thr,
            "length_px": length_px,
            "spacing_px": spacing_px,
        },
    }
    _write(output, img, _put_rgb(img, idx, out), meta)
    typer.echo(f"{output}: {points}-point star, strength {s:g}, length {length_px:g} px")


# ------------------------------------------------------------------------------------------- diffraction


@filter_app.command("diffraction")
def diffraction(
    input: Path = typer.Argument(..., help="Scene-linear EXR."),
    output: Path = typer.Option(
        ..., "-o", "--output", help="Output EXR (every input channel, RGB filtered)."
    ),
    blades: int = typer.Option(6, "--blades", help="Iris blades (0: circle, the Airy pattern)."),
    blade_rotation: str = typer.Option("0", "--blade-rotation", help="Iris rotation, degrees CCW from +x."),
    curvature: str = typer.Option("0", "--curvature", help="Blade curvature 0 (straight) .. 1 (circle)."),
    f_stop: str = typer.Option(
        "8", "--f-stop", help="f-number (with --pixel-um: the physical pattern scale)."
    ),
    pixel_um: str = typer.Option(None, "--pixel-um", help="Pixel pitch, µm (default: a 36 mm wide gate)."),
    scale: str = typer.Option(
        None, "--scale", help="Pattern scale 2λn/p at 550 nm, px (overrides --f-stop)."
    ),
    strength: str = typer.Option("1", "--strength", help="Fraction of the light through the pattern, 0..1."),
    threshold: str = typer.Option(
        "0", "--threshold", help="Luminance below which light is left alone (0: none)."
    ),
    size: int = typer.Option(127, "--size", help="Kernel side, px (odd)."),
    rgb_channels: str = typer.Option("R,G,B", "--rgb-channels", help="The three colour channels."),
    device: str = typer.Option("cpu", "--device", help="torch device: cpu or cuda."),
    cache_dir: Path = typer.Option(None, "--cache-dir", help="Keep built kernels here (default: memory)."),
) -> None:
    """Diffraction of the iris: the band-integrated |FFT(pupil)|² (Airy rings, blade spikes)."""
    from cinelens.filters.star import diffraction_filter

    s = _fraction("--strength", strength)
    thr = parse_number("--threshold", threshold, allow_zero=True)
    ap = _aperture(blades, blade_rotation, curvature)
    _odd("--size", size)
    _check_output(output)
    dev = _device(device)
    img, idx = _read(input, rgb_channels)
    sc = _scale(scale, f_stop, pixel_um, img.width)
    out = diffraction_filter(
        _to_tensor(img.pixels, idx, dev),
        ap,
        scale_px=sc,
        size=size,
        strength=s,
        threshold=thr,
        cache=_cache(cache_dir),
    )
    meta = {
        "filter": "diffraction",
        "diffraction": {
            "blades": ap.blades,
            "rotation_deg": ap.rotation_deg,
            "curvature": ap.curvature,
            "scale_px": sc,
            "strength": s,
        },
    }
    _write(output, img, _put_rgb(img, idx, out), meta)
    typer.echo(
        f"{output}: diffraction of a {'circular' if ap.is_circular else f'{ap.blades}-blade'} iris, "
        f"Airy radius {0.6098 * sc:.3g} px"
    )


# ------------------------------------------------------------------------------------------- distort


@filter_app.command("distort")
def distort(
    input: Path = typer.Argument(..., help="Scene-linear EXR."),
    output: Path = typer.Option(..., "-o", "--output", help="Output EXR (every channel warped)."),
    k1: str = typer.Option("0", "--k1", help="Radial coefficient k1 (< 0 barrel, > 0 pincushion)."),
    k2: str = typer.Option("0", "--k2", help="Radial coefficient k2."),
    k3: str = typer.Option("0", "--k3", help="Radial coefficient k3."),
    p1: str = typer.Option("0", "--p1", help="Tangential coefficient p1."),
    p2: str = typer.Option("0", "--p2", help="Tangential coefficient p2."),
    undistort: bool = typer.Option(False, "--undistort", help="Remove the distortion instead of adding it."),
    focal_px: str = typer.Option(
        None,
        "--focal-px",
        help="Focal length in px for the normalisation "
        "(default: half the image diagonal, r = 1 at the corners).",
    ),
    centre: str = typer.Option(
        None, "--centre", help="Principal point X,Y in px (default: the image centre)."
    ),
    filter_: str = typer.Option("bicubic", "--filter", help="Resampling: bicubic, bilinear or nearest."),
    supersample: str = typer.Option("auto", "--supersample", help="Samples per pixel side: auto or 1..8."),
    st_map_path: Path = typer.Option(
        None, "--st-map", help="Also write the warp as an ST map EXR (R=u, G=v)."
    ),
    vignette: bool = typer.Option(False, "--vignette", help="Also apply natural cos^4 vignetting."),
    focal_length: str = typer.Option("50", "--focal-length", help="Focal length, mm (for --vignette)."),
    gate_width: str = typer.Option("36", "--gate-width", help="Film gate width, mm (for --vignette)."),
    rgb_channels: str = typer.Option(
        "R,G,B", "--rgb-channels", help="Colour channels (with A: --filter; others nearest)."
    ),
    device: str = typer.Option("cpu", "--device", help="torch device: cpu or cuda."),
) -> None:
    """Brown–Conrady lens distortion (or undistortion), ST-map export, cos^4 vignetting."""
    import numpy as np

    from cinelens.filters.distortion import (
        FILTERS,
        BrownConrady,
        st_map,
        warp_image,
    )
    from cinelens.filters.distortion import vignette as apply_vignette

    model = BrownConrady(
        *(
            parse_number(f"--{n}", v, positive=False)
            for n, v in (("k1", k1), ("k2", k2), ("k3", k3), ("p1", p1), ("p2", p2))
        )
    )
    fpx = parse_number("--focal-px", focal_px) if focal_px is not None else None
    cpx = None
    if centre is not None:
        c = parse_number_list("--centre", centre, positive=False)
        if len(c) != 2:
            raise OptionError("--centre", centre, "two numbers X,Y in pixels")
        cpx = (c[0], c[1])
    flt = parse_choice("--filter", filter_, FILTERS)
    ss: int | str = "auto"
    if str(supersample).strip().lower() != "auto":
        try:
            ss = int(supersample)
        except ValueError:
            raise OptionError("--supersample", supersample, "auto or a number 1..8") from None
        if not 1 <= ss <= 8:
            raise OptionError("--supersample", supersample, "auto or a number 1..8")
    fl = parse_number("--focal-length", focal_length)
    gw = parse_number("--gate-width", gate_width)
    _check_output(output)
    if st_map_path is not None:
        _check_output(st_map_path)
    dev = _device(device)
    img, idx = _read(input, rgb_channels)
    direction = "undistort" if undistort else "distort"
    rgb = _to_tensor(img.pixels, idx, dev)
    out = img.pixels.copy()
    kw = {"focal_px": fpx, "centre_px": cpx}
    warped = warp_image(rgb, model, direction, filter=flt, supersample=ss, **kw)
    if vignette:
        warped = apply_vignette(warped, focal_length_mm=fl, filmback_width_mm=gw, centre_px=cpx)
    out[..., idx] = warped[0].permute(1, 2, 0).cpu().numpy()
    alpha = [i for i, n in enumerate(img.channels) if n in ("A", "alpha") and i not in idx]
    if alpha:  # coverage is filtered like colour
        a = warp_image(_to_tensor(img.pixels, alpha, dev), model, direction, filter=flt, supersample=ss, **kw)
        out[..., alpha] = a[0].permute(1, 2, 0).cpu().numpy()
    rest = [i for i in range(len(img.channels)) if i not in idx and i not in alpha]
    if rest:  # depth, ids, motion...: nearest, so no value is invented between two surfaces
        other = _to_tensor(img.pixels, rest, dev)
        out[..., rest] = (
            warp_image(other, model, direction, filter="nearest", supersample=1, **kw)[0]
            .permute(1, 2, 0)
            .cpu()
            .numpy()
        )
    meta = {
        "filter": direction,
        "distortion": {
            "k1": model.k1,
            "k2": model.k2,
            "k3": model.k3,
            "p1": model.p1,
            "p2": model.p2,
            "focal_px": fpx,
            "vignette": vignette,
        },
    }
    _write(output, img, out, meta)
    coeffs = ", ".join(f"{n}={getattr(model, n):g}" for n in ("k1", "k2", "k3", "p1", "p2"))
    msg = f"{output}: {direction}ed ({coeffs})"
    if st_map_path is not None:
        from cinelens.image import write_exr

        st = st_map(img.height, img.width, model, direction, device=dev, **kw).cpu().numpy()
        st = np.nan_to_num(st, nan=-1.0)  # no source: outside [0, 1], an STMap reads black there
        zeros = np.zeros(st.shape[:2], dtype=np.float32)
        write_exr(
            st_map_path, {"R,G": st, "B": zeros}, {"st_map": {"direction": direction, **meta["distortion"]}}
        )
        msg += f"; ST map {st_map_path}"
    typer.echo(msg)


# ------------------------------------------------------------------------------------------- fade


@filter_app.command("fade")
def fade_cmd(
    input: Path = typer.Argument(..., help="Scene-linear EXR."),
    output: Path = typer.Option(
        ..., "-o", "--output", help="Output EXR (RGB faded, other channels as they are)."
    ),
    level: str = typer.Option(
        ..., "--level", help="Picture level: 1 the image unchanged, 0 only the fade colour."
    ),
    color: str = typer.Option("0,0,0", "--color", help="Fade colour R,G,B, scene-linear (default black)."),
    exposure: str = typer.Option("0", "--exposure", help="Exposure change first, stops."),
    rgb_channels: str = typer.Option("R,G,B", "--rgb-channels", help="The three colour channels."),
    device: str = typer.Option("cpu", "--device", help="torch device: cpu or cuda."),
) -> None:
    """Exposure (stops) and a fade to/from a colour, in scene-linear light."""
    from cinelens.filters.grade import exposure as apply_exposure
    from cinelens.filters.grade import fade

    a = _fraction("--level", level)
    parts = [p.strip() for p in str(color).split(",")]
    col = [parse_number("--color", p, allow_zero=True) for p in parts]
    if len(col) not in (1, 3):
        raise OptionError("--color", color, "one number or three numbers R,G,B >= 0")
    stops = parse_number("--exposure", exposure, positive=False)
    _check_output(output)
    dev = _device(device)
    img, idx = _read(input, rgb_channels)
    rgb = _to_tensor(img.pixels, idx, dev)
    if stops:
        rgb = apply_exposure(rgb, stops)
    out = fade(rgb, a, col if len(col) == 3 else col * 3)
    _write(
        output,
        img,
        _put_rgb(img, idx, out),
        {"filter": "fade", "fade": {"level": a, "color": col, "exposure": stops}},
    )
    typer.echo(
        f"{output}: picture level {a:g} over ({', '.join(f'{c:g}' for c in col)}), exposure {stops:+g} stops"
    )


# ------------------------------------------------------------------------------------------- dissolve


def sequence_files(pattern: str, option: str) -> list[tuple[int, Path]]:
    """Frames of a sequence pattern (``shot.####.exr`` or ``shot.%04d.exr``) or one file, sorted by number."""
    p = Path(pattern)
    m = list(FRAME_TOKEN.finditer(p.name))
    if not m:
        if not p.is_file():
            raise ImageIOError(f"{pattern}: no such file ({option})")
        return [(0, p)]
    tok = m[-1]
    regex = re.compile(
        "^" + re.escape(p.name[: tok.start()]) + r"(-?\d+)" + re.escape(p.name[tok.end() :]) + "$"
    )
    folder = p.parent if str(p.parent) else Path(".")
    if not folder.is_dir():
        raise ImageIOError(f"{pattern}: the directory {folder} does not exist ({option})")
    frames = sorted(
        (int(mm.group(1)), folder / f.name) for f in folder.iterdir() if (mm := regex.match(f.name))
    )
    if not frames:
        raise ImageIOError(f"{pattern}: no frames match ({option})")
    return frames


def frame_path(pattern: str, number: int) -> Path:
    """The file of frame ``number`` in an output pattern."""
    p = Path(pattern)
    m = list(FRAME_TOKEN.finditer(p.name))
    if not m:
        raise OptionError("-o/--output", pattern, "a sequence pattern with a frame token, e.g. out.####.exr")
    tok = m[-1]
    width = len(tok.group(0)) if tok.group(0).startswith("#") else int(tok.group(2) or 0)
    return p.with_name(p.name[: tok.start()] + f"{number:0{width}d}" + p.name[tok.end() :])


@filter_app.command("dissolve")
def dissolve(
    first: str = typer.Argument(..., help="First sequence: a pattern like a.####.exr (or a.%04d.exr)."),
    second: str = typer.Argument(..., help="Second sequence, the same size and channels."),
    output: str = typer.Option(..., "-o", "--output", help="Output pattern, e.g. out.####.exr."),
    overlap: int = typer.Option(
        ..., "--overlap", help="Frames over which the first dissolves into the second."
    ),
    start: int = typer.Option(
        None, "--start", help="Number of the first output frame (default: the first's)."
    ),
    device: str = typer.Option("cpu", "--device", help="torch device: cpu or cuda."),
) -> None:
    """Cross-dissolve two rendered sequences (scene-linear mix over --overlap frames)."""
    import torch

    from cinelens.filters.grade import cross_dissolve, dissolve_plan
    from cinelens.image import read_exr

    a = sequence_files(first, "first sequence")
    b = sequence_files(second, "second sequence")
    if not 0 <= overlap <= min(len(a), len(b)):
        raise OptionError("--overlap", overlap, f"a number of frames from 0 to {min(len(a), len(b))}")
    plan = dissolve_plan(len(a), len(b), overlap)
    first_out = frame_path(output, 0)
    _check_output(first_out)
    dev = _device(device)
    n0 = a[0][0] if start is None else int(start)
    ref = None
    for k, (ia, ib, t) in enumerate(plan):
        ea = read_exr(a[ia][1]) if ia is not None else None
        eb = read_exr(b[ib][1]) if ib is not None else None
        for e, path in (
            (ea, a[ia][1] if ia is not None else None),
            (eb, b[ib][1] if ib is not None else None),
        ):
            if e is None:
                continue
            if ref is None:
                ref = (e.pixels.shape, e.channels, path)
            elif e.pixels.shape != ref[0] or e.channels != ref[1]:
                raise InputError(
                    f"{path}: {e.width}x{e.height} with channels {','.join(e.channels)} does not match "
                    f"{ref[2]} ({ref[0][1]}x{ref[0][0]}, {','.join(ref[1])})"
                )
        if ea is not None and eb is not None:
            ta = torch.as_tensor(ea.pixels).permute(2, 0, 1)[None].to(dev)
            tb = torch.as_tensor(eb.pixels).permute(2, 0, 1)[None].to(dev)
            pix = cross_dissolve(ta, tb, t)[0].permute(1, 2, 0).cpu().numpy()
            src = ea
        else:
            src = ea if ea is not None else eb
            pix = src.pixels
        _write(frame_path(output, n0 + k), src, pix, {"filter": "dissolve", "dissolve": {"mix": t}})
    typer.echo(
        f"{frame_path(output, n0)} .. {frame_path(output, n0 + len(plan) - 1)}: {len(plan)} frames, "
        f"{overlap}-frame dissolve"
    )
