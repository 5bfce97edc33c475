"""``cinelens filter fade`` and ``cinelens filter dissolve``: the grade, in scene-linear light.

On premultiplied RGBA (:mod:`cinelens.filters.grade`): the fade scales the premultiplied colour and
premultiplies the fade colour by A (the straight colour faded, then premultiplied again), keeping A;
the dissolve mixes every channel, RGBA alike.
"""

from __future__ import annotations

import re
from pathlib import Path

import typer

from cinelens.cli._common import (
    check_not_an_input,
    json_option,
    parse_number,
    parse_stops,
    print_result,
    quiet_option,
)
from cinelens.cli.filter import (
    alpha_tensor,
    check_output,
    filter_app,
    parse_fraction,
    put_rgb,
    read_input,
    to_tensor,
    torch_device,
    write_output,
)
from cinelens.errors import ImageReadError, InputError, OptionError

FRAME_TOKEN = re.compile(r"(#+|%0?(\d*)d)")


# ------------------------------------------------------------------------------------------- fade


@filter_app.command("fade")
def fade_cmd(
    input: Path = typer.Argument(..., help="Scene-linear EXR."),
    output: Path = typer.Option(
        ..., "-o", "--output", help="Output EXR (premultiplied RGB faded; A and the other channels kept)."
    ),
    level: str = typer.Option(
        ..., "--level", help="Picture level: 1 the image unchanged, 0 only the fade colour."
    ),
    color: str = typer.Option("0,0,0", "--color", help="Fade colour R,G,B, scene-linear (default black)."),
    exposure: str = typer.Option("0", "--exposure", help="Exposure change first, stops."),
    rgb_channels: str = typer.Option("R,G,B", "--rgb-channels", help="The three colour channels."),
    device: str = typer.Option("cpu", "--device", help="torch device: cpu, cuda or cuda:N."),
    as_json: bool = json_option(),
    quiet: bool = quiet_option(),
) -> None:
    """Exposure (stops) and a fade to/from a colour, in scene-linear light.

    Premultiplied RGBA: the straight colour is faded and premultiplied again; A is kept (opaque stays opaque).
    """
    from cinelens.filters.grade import exposure as apply_exposure
    from cinelens.filters.grade import fade

    a = parse_fraction("--level", level)
    parts = [p.strip() for p in str(color).split(",")]
    try:
        col = [parse_number("--color", p, allow_zero=True) for p in parts]
    except OptionError:
        col = []  # (the whole value is named below, not one of its parts)
    if len(col) not in (1, 3):
        raise OptionError("--color", color, "one number or three numbers R,G,B >= 0")
    stops = parse_stops("--exposure", exposure)
    check_output(output, [input])
    dev = torch_device(device)
    img, idx = read_input(input, rgb_channels)
    rgb = to_tensor(img.pixels, idx, dev)
    if stops:
        rgb = apply_exposure(rgb, stops)
    out = fade(rgb, a, col if len(col) == 3 else col * 3, alpha=alpha_tensor(img, dev))
    meta = {"filter": "fade", "fade": {"level": a, "color": col, "exposure": stops}}
    write_output(output, img, put_rgb(img, idx, out), meta)
    text = (
        f"{output}: picture level {a:g} over ({', '.join(f'{c:g}' for c in col)}), exposure {stops:+g} stops"
    )
    print_result(
        as_json, text, {"command": "filter fade", "input": input, "outputs": {"image": output}, **meta}, quiet
    )


# ------------------------------------------------------------------------------------------- dissolve


def sequence_files(pattern: str, option: str) -> list[tuple[int, Path]]:
    """Frames of a sequence pattern (``shot.####.exr`` or ``shot.%04d.exr``) or one file, sorted by number."""
    p = Path(pattern)
    m = list(FRAME_TOKEN.finditer(p.name))
    if not m:
        if not p.is_file():
            raise ImageReadError(f"{pattern}: no such file ({option})")
        return [(0, p)]
    tok = m[-1]
    regex = re.compile(
        "^" + re.escape(p.name[: tok.start()]) + r"(-?\d+)" + re.escape(p.name[tok.end() :]) + "$"
    )
    folder = p.parent if str(p.parent) else Path(".")
    if not folder.is_dir():
        raise ImageReadError(f"{pattern}: the directory {folder} does not exist ({option})")
    frames = sorted(
        (int(mm.group(1)), folder / f.name) for f in folder.iterdir() if (mm := regex.match(f.name))
    )
    if not frames:
        raise ImageReadError(f"{pattern}: no frames match ({option})")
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


def _premultiplied(img):
    """``img`` with R, G, B premultiplied by A where its header says they are straight."""
    return img.premultiplied([img.channels.index(n) for n in ("R", "G", "B") if n in img.channels])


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
    device: str = typer.Option("cpu", "--device", help="torch device: cpu, cuda or cuda:N."),
    as_json: bool = json_option("the frames written (in order), the mix of each and the time taken"),
    quiet: bool = quiet_option(),
) -> None:
    """Cross-dissolve two rendered sequences (scene-linear mix over --overlap frames).

    Every channel is mixed: premultiplied RGB and A alike (the linear mix of RGBA).
    """
    import torch

    from cinelens.filters.grade import cross_dissolve, dissolve_plan
    from cinelens.image import read_exr

    a = sequence_files(first, "first sequence")
    b = sequence_files(second, "second sequence")
    if not 0 <= overlap <= min(len(a), len(b)):
        raise OptionError("--overlap", overlap, f"a number of frames from 0 to {min(len(a), len(b))}")
    plan = dissolve_plan(len(a), len(b), overlap)
    first_out = frame_path(output, 0)
    check_output(first_out)
    n0 = a[0][0] if start is None else int(start)
    sources = [path for _, path in (*a, *b)]
    for k in range(len(plan)):  # no output frame may be an input frame
        check_not_an_input("-o/--output", frame_path(output, n0 + k), sources)
    dev = torch_device(device)
    ref = None
    for k, (ia, ib, t) in enumerate(plan):
        ea = _premultiplied(read_exr(a[ia][1])) if ia is not None else None
        eb = _premultiplied(read_exr(b[ib][1])) if ib is not None else None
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
        write_output(frame_path(output, n0 + k), src, pix, {"filter": "dissolve", "dissolve": {"mix": t}})
    text = (
        f"{frame_path(output, n0)} .. {frame_path(output, n0 + len(plan) - 1)}: {len(plan)} frames, "
        f"{overlap}-frame dissolve"
    )
    frames = [
        {"frame": n0 + k, "image": frame_path(output, n0 + k), "mix": t} for k, (_, _, t) in enumerate(plan)
    ]
    print_result(
        as_json,
        text,
        {"command": "filter dissolve", "outputs": {"frames": frames}, "overlap": overlap},
        quiet,
    )
