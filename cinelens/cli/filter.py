"""``cinelens filter``: star, diffraction, distortion, fade and cross-dissolve on any scene-linear EXR.

Colour is premultiplied by alpha in and out: an input's ``A`` channel is taken as premultiplied (the
OpenEXR convention; a header that says ``cinelens:alpha_premultiplied = 0`` is premultiplied on reading),
an input without one is opaque, every output keeps every input channel (``A`` included) and says
``cinelens:alpha_premultiplied = 1``.

This module holds the ``filter`` command group, the EXR in / out helpers every filter command shares and
the two optical filters (``star``, ``diffraction``); the geometric one is in
:mod:`cinelens.cli.filter_distort`, the grade (``fade``, ``dissolve``) in :mod:`cinelens.cli.filter_grade`.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import typer

from cinelens.budget import BudgetError
from cinelens.cli._common import (
    check_output,
    json_option,
    parse_device,
    parse_number,
    print_result,
    quiet_option,
)
from cinelens.cli._memory import max_memory_option
from cinelens.cli.app import app
from cinelens.errors import InputError, OptionError

filter_app = typer.Typer(
    help="Special-effect filters on scene-linear EXRs: star, diffraction, distort, fade, dissolve.",
    no_args_is_help=True,
)
app.add_typer(filter_app, name="filter")


# ------------------------------------------------------------------------------------------- helpers


def read_input(path: Path, rgb_channels: str):
    """(ExrImage, rgb index list) with a one-line error when the file or a channel is missing.

    The colour channels come back premultiplied by the image's alpha (:meth:`ExrImage.premultiplied`).
    """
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
    idx = [img.channels.index(n) for n in names]
    return img.premultiplied(idx), idx


def check_finite(path: Path, img, idx) -> None:
    """A convolution spreads NaN / inf over the whole frame: refuse them, naming the first pixel."""
    import numpy as np

    bad = ~np.isfinite(img.pixels[..., idx]).all(axis=-1)
    if bad.any():
        y, x = (int(v) for v in np.argwhere(bad)[0])
        raise InputError(
            f"{path}: {int(bad.sum())} of {bad.size} pixels have NaN or infinite colour values "
            f"(--rgb-channels; first at x={x}, y={y}); the filter would spread them over the frame"
        )


def torch_device(device: str):
    """``--device`` as a ``torch.device`` (:func:`~cinelens.cli._common.parse_device`)."""
    import torch

    return torch.device(parse_device(device))


def to_tensor(pixels, idx, device):
    import torch

    return torch.as_tensor(pixels[..., idx].copy()).permute(2, 0, 1)[None].to(device)


def alpha_tensor(img, device):
    """The image's alpha as (1, 1, H, W) on ``device``, or None for an image without one (opaque)."""
    k = img.alpha_index
    return None if k is None else to_tensor(img.pixels, [k], device)


def write_output(output: Path, img, pixels, meta: dict) -> None:
    """Every channel of ``img`` (``pixels``, (H, W, C)) with its metadata, ``meta`` and
    ``alpha_premultiplied = True`` (the colour written is premultiplied by A, or A is 1)."""
    from cinelens.image import write_exr
    from cinelens.image.io import PREMULTIPLIED

    layers = {",".join(img.channels): pixels}
    metadata = dict(img.metadata)
    metadata.update(meta)
    metadata[PREMULTIPLIED] = True
    write_exr(output, layers, metadata)


def put_rgb(img, idx, rgb_tensor):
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
    from cinelens.optics.spectrum import DEFAULT_WAVELENGTH_NM

    if scale is not None:
        return parse_number("--scale", scale)
    n = parse_number("--f-stop", f_stop)
    pitch_mm = parse_number("--pixel-um", pixel_um) * 1e-3 if pixel_um is not None else 36.0 / width
    if not pitch_mm > 0:  # a pitch so small that it is 0 in mm (4.9e-324 µm)
        raise OptionError("--pixel-um", pixel_um, "a pixel pitch of at least 1e-300 µm")
    return pattern_scale_px(DEFAULT_WAVELENGTH_NM, n, pitch_mm)


def parse_fraction(option: str, text: str) -> float:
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


def _at_flag(err: BudgetError, flags: dict[str, str | None]) -> BudgetError:
    """``err`` located at the flag that set the library parameter it names (``length_px 1e5`` ->
    ``--length 1e5``); ``flags`` maps parameter names to ``"--flag text"`` (None: keep the library's)."""
    name = err.where.split(" ", 1)[0]
    where = flags.get(name)
    return err.at(where) if where else err


class _LazyProgress:
    """A rich progress bar on stderr that appears only once the work has taken over ``delay`` seconds,
    and never when ``enabled`` is false (``--quiet``, stderr not a terminal)."""

    def __init__(
        self, description: str, enabled: bool, delay: float = 1.0, console=None, clock=time.monotonic
    ):
        self.description, self.enabled, self.delay = description, enabled, delay
        self.console, self.clock = console, clock
        self.t0 = clock()
        self._bar = None
        self._task = None

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        if self._bar is None:
            if self.clock() - self.t0 < self.delay:
                return
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            self._bar = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeRemainingColumn(),
                console=self.console or Console(stderr=True),
                transient=True,
            )
            self._bar.start()
            self._task = self._bar.add_task(self.description, total=total)
        self._bar.update(self._task, completed=done, total=total)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()
            self._bar = None


# ------------------------------------------------------------------------------------------- star


@filter_app.command("star")
def star(
    input: Path = typer.Argument(
        ..., help="Scene-linear EXR (any channels; the filter acts on --rgb-channels)."
    ),
    output: Path = typer.Option(
        ..., "-o", "--output", help="Output EXR (every input channel; premultiplied RGB filtered, A kept)."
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
    size: int = typer.Option(
        None,
        "--size",
        help="Kernel side, px, odd (default 1.25x the reddest spike, at most twice the image's diagonal).",
    ),
    rgb_channels: str = typer.Option("R,G,B", "--rgb-channels", help="The three colour channels."),
    device: str = typer.Option("cpu", "--device", help="torch device: cpu, cuda or cuda:N."),
    cache_dir: Path = typer.Option(None, "--cache-dir", help="Keep built kernels here (default: memory)."),
    max_memory: str = max_memory_option(),
    as_json: bool = json_option(),
    quiet: bool = quiet_option(),
) -> None:
    """Cross-screen star filter: spectral spikes from the grating's Fraunhofer orders.

    Premultiplied RGB is convolved and A kept: the spikes are light the filter glass adds, not coverage.
    """
    from cinelens.filters.kernels import STAR_POINTS
    from cinelens.filters.star import star_filter

    if points not in STAR_POINTS:
        raise OptionError("--points", points, "4, 6 or 8")
    s = parse_fraction("--strength", strength)
    thr = parse_number("--threshold", threshold, allow_zero=True)
    rot = parse_number("--rotation", rotation, positive=False)
    ap = _aperture(blades, blade_rotation, curvature)
    _odd("--size", size)
    check_output(output, [input])
    dev = torch_device(device)
    img, idx = read_input(input, rgb_channels)
    check_finite(input, img, idx)
    length_px = parse_number("--length", length) if length is not None else 0.04 * img.width
    spacing_px = parse_number("--spacing", spacing) if spacing is not None else length_px / 25.0
    fo = parse_number("--falloff", falloff, allow_zero=True)
    if spacing_px >= length_px:
        raise OptionError(
            "--spacing",
            spacing if spacing is not None else spacing_px,
            f"less than --length ({length_px:g} px)",
        )
    rgb = to_tensor(img.pixels, idx, dev)
    length_flag = f"--length {length}" if length is not None else f"--length (default {length_px:g} px)"
    pattern_flag = f"--f-stop {f_stop}" + (f" with --pixel-um {pixel_um}" if pixel_um is not None else "")
    try:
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
    except BudgetError as err:
        raise _at_flag(
            err,
            {
                "length_px": length_flag,
                "size": f"--size {size}" if size is not None else length_flag,
                "spacing_px": f"--spacing {spacing}" if spacing is not None else length_flag,
                "scale_px": pattern_flag,
                "image": f"{input}",
            },
        ) from None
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
    write_output(output, img, put_rgb(img, idx, out), meta)
    text = f"{output}: {points}-point star, strength {s:g}, length {length_px:g} px"
    print_result(
        as_json, text, {"command": "filter star", "input": input, "outputs": {"image": output}, **meta}, quiet
    )


# ------------------------------------------------------------------------------------------- diffraction


@filter_app.command("diffraction")
def diffraction(
    input: Path = typer.Argument(..., help="Scene-linear EXR."),
    output: Path = typer.Option(
        ..., "-o", "--output", help="Output EXR (every input channel; premultiplied RGB filtered, A kept)."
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
    device: str = typer.Option("cpu", "--device", help="torch device: cpu, cuda or cuda:N."),
    cache_dir: Path = typer.Option(None, "--cache-dir", help="Keep built kernels here (default: memory)."),
    quiet: bool = typer.Option(
        False, "--quiet", "-q", help="Print nothing but errors (and no progress bar, which shows after 1 s)."
    ),
    max_memory: str = max_memory_option(),
    as_json: bool = json_option(),
) -> None:
    """Diffraction of the iris: the band-integrated |FFT(pupil)|² (Airy rings, blade spikes).

    Premultiplied RGB is convolved and A kept: the rings are light spread by the iris, not coverage.
    """
    from cinelens.filters.star import diffraction_filter

    s = parse_fraction("--strength", strength)
    thr = parse_number("--threshold", threshold, allow_zero=True)
    ap = _aperture(blades, blade_rotation, curvature)
    _odd("--size", size)
    check_output(output, [input])
    dev = torch_device(device)
    img, idx = read_input(input, rgb_channels)
    check_finite(input, img, idx)
    sc = _scale(scale, f_stop, pixel_um, img.width)
    pattern_flag = (
        f"--scale {scale}"
        if scale is not None
        else f"--f-stop {f_stop}" + (f" with --pixel-um {pixel_um}" if pixel_um is not None else "")
    )
    bar = _LazyProgress("diffraction kernel", enabled=not quiet and sys.stderr.isatty())
    try:
        out = diffraction_filter(
            to_tensor(img.pixels, idx, dev),
            ap,
            scale_px=sc,
            size=size,
            strength=s,
            threshold=thr,
            cache=_cache(cache_dir),
            progress=bar,
        )
    except BudgetError as err:
        raise _at_flag(
            err, {"size": f"--size {size}", "scale_px": pattern_flag, "image": f"{input}"}
        ) from None
    finally:
        bar.close()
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
    write_output(output, img, put_rgb(img, idx, out), meta)
    text = (
        f"{output}: diffraction of a {'circular' if ap.is_circular else f'{ap.blades}-blade'} iris, "
        f"Airy radius {0.6098 * sc:.3g} px"
    )
    result = {"command": "filter diffraction", "input": input, "outputs": {"image": output}, **meta}
    print_result(as_json, text, result, quiet)
