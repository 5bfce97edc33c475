"""``cinelens trace``: the hidden-surface processor alone: pin-hole image, AOVs, deep samples."""

from __future__ import annotations

import json
import time
import warnings
from pathlib import Path

import typer

from cinelens.cli._common import (
    default_output_folder,
    ensure_folder,
    parse_choice,
    parse_device,
    parse_number,
    parse_resolution,
)
from cinelens.cli._memory import max_memory_option
from cinelens.cli.app import app
from cinelens.errors import OptionError
from cinelens.optics.thin_lens import FILMS


@app.command("trace")
def trace(
    shot: str = typer.Argument(..., help="The shot: a USD file (.usda, .usdc, .usd).", show_default=False),
    frame: str | None = typer.Option(
        None, "--frame", "-f", help="Frame to trace (default: the shot's first frame).", show_default=False
    ),
    output: str | None = typer.Option(
        None, "--output", "-o", help="Output folder (default: trace/<shot>).", show_default=False
    ),
    camera: str | None = typer.Option(
        None, "--camera", help="Camera prim path instead of the RenderSettings camera.", show_default=False
    ),
    aa_levels: int = typer.Option(
        2, "--aa-levels", help="Adaptive 2x2 subdivision levels (0: corners only)."
    ),
    threshold: str = typer.Option(
        "25", "--threshold", help="Split a pixel whose corners differ by more than this many 8-bit levels."
    ),
    overscan: str = typer.Option(
        "auto",
        "--overscan",
        help="Margin traced around the frame, px; auto: the frame's largest CoC radius, as shot render "
        "traces it (the light its lens blurs in from outside).",
    ),
    max_depth: int = typer.Option(1, "--max-depth", help="Reflection / refraction bounces."),
    shadows: bool = typer.Option(True, "--shadows/--no-shadows", help="Trace shadow rays."),
    layers: int | None = typer.Option(
        None,
        "--layers",
        help="Surfaces kept per primary ray: 1 first hits only; N also up to N-1 hidden surfaces behind "
        "them where the lens (its CoC at the frame, on --film) can uncover them (1-16; default: the "
        "shot's cinelens:layers, else 2).",
        show_default=False,
    ),
    film: str | None = typer.Option(
        None,
        "--film",
        help="fixed-fov or paper: the film the CoC for --layers is measured on (default: the shot's "
        "cinelens:film).",
        show_default=False,
    ),
    samples: bool = typer.Option(True, "--samples/--no-samples", help="Also write the deep samples file."),
    resolution: str | None = typer.Option(
        None, "--resolution", "-r", help="WIDTHxHEIGHT, e.g. 512x512 (as shot render; the gate stays)."
    ),
    scale: str = typer.Option(
        "1", "--scale", help="Resolution scale (0.25: a quarter-size proxy, same gate)."
    ),
    device: str = typer.Option("cpu", "--device", help="Torch device: cpu, cuda or cuda:N."),
    max_memory: str | None = max_memory_option(),
    as_json: bool = typer.Option(
        False, "--json", help="Print one JSON object: the files written, sample counts, timings."
    ),
) -> None:
    """Trace one frame of a shot with the pin-hole camera (P&C 1981, §3.1).

    Writes OUTPUT/<shot>.<frame>.exr (RGBA with Z, id and motion AOVs and camera/lens metadata), a PNG preview beside it, and OUTPUT/<shot>.<frame>.samples.exr (every point sample, as a deep EXR); OUTPUT defaults to trace/<shot> (as shot render writes render/<shot>) and is created if missing. Prints the sample count and the time taken.
    """  # noqa: E501
    # Heavy (torch, pxr, OpenImageIO): imported when the command runs, so `cinelens --help` stays fast.
    from cinelens.shot import MAX_RESOLUTION, parse_frames, read_shot
    from cinelens.trace import Tracer, resize_frame, scale_frame
    from cinelens.trace.output import write_trace_outputs

    thr = parse_number("--threshold", threshold, allow_zero=True)
    margin = (
        None if overscan.strip().lower() == "auto" else parse_number("--overscan", overscan, allow_zero=True)
    )
    dev = parse_device(device)
    k = parse_number("--scale", scale)
    if k > 8:
        raise OptionError("--scale", scale, "a factor > 0 and <= 8")
    res = parse_resolution(resolution, MAX_RESOLUTION) if resolution else None
    if res is not None and k != 1:
        raise OptionError("--scale", scale, "1 with --resolution (one or the other)")
    if not 0 <= aa_levels <= 8:
        raise OptionError("--aa-levels", aa_levels, "an integer 0..8")
    if not 0 <= max_depth <= 16:
        raise OptionError("--max-depth", max_depth, "an integer 0..16")
    if layers is not None and not 1 <= layers <= 16:
        raise OptionError("--layers", layers, "an integer 1..16")
    if film is not None:
        film = parse_choice("--film", film, FILMS)
    out_dir = ensure_folder(
        default_output_folder("trace", shot) if output is None else output,
        "--output" if output is not None else "the output folder",
    )

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        s = read_shot(shot, camera=camera)
    for w in caught:
        typer.echo("cinelens: warning: " + " ".join(str(w.message).split()), err=True)
    if frame is None:
        t = s.frames()[0]
    else:
        ts = parse_frames(frame, "--frame", start=s.start, end=s.end)
        if len(ts) != 1:
            raise OptionError("--frame", frame, "one frame number, e.g. 12")
        t = ts[0]
    t0 = time.perf_counter()
    fr = s.frame(t)
    if k != 1:
        fr = scale_frame(fr, k)
    if res is not None:
        fr = resize_frame(fr, *res)
    if margin is None:  # what shot render traces for this frame
        from cinelens.render.frame import overscan_px

        margin = overscan_px(fr, film or fr.settings.film, dev)
    result = Tracer(
        fr,
        aa_levels=aa_levels,
        aa_threshold=thr,
        overscan_px=margin,
        max_depth=max_depth,
        shadows=shadows,
        film=film or fr.settings.film,
        device=dev,
        **({} if layers is None else {"layers": layers}),
    ).run()
    label = f"{int(t):04d}" if float(t).is_integer() else f"{t:g}"
    stem = f"{Path(shot).stem}.{label}"
    paths = write_trace_outputs(
        result, out_dir, stem, samples=samples, camera=fr.camera, mm_per_unit=s.mm_per_unit, fps=s.fps
    )
    total = time.perf_counter() - t0
    n = len(result.samples)
    fb = fr.camera.filmback
    if as_json:
        typer.echo(
            json.dumps(
                {
                    "shot": shot,
                    "frame": t,
                    "output_dir": str(out_dir),
                    "outputs": {kind: str(p) for kind, p in paths.items()},
                    "resolution": [fb.width_px, fb.height_px],
                    "samples": n,
                    "samples_per_pixel": n / (fb.width_px * fb.height_px),
                    "samples_per_level": list(result.counts),
                    "overscan_px": margin,
                    "hidden_samples": result.samples.metadata.get("hidden_samples", []),
                    "trace_seconds": result.seconds,
                    "seconds": total,
                }
            )
        )
        return
    hidden = result.samples.metadata.get("hidden_samples", [])
    typer.echo(
        f"frame {t:g}: {n} samples ({n / (fb.width_px * fb.height_px):.2f} per pixel, levels "
        f"{'/'.join(str(c) for c in result.counts)}"
        + (f"; hidden per layer {'/'.join(str(c) for c in hidden)}" if hidden else "")
        + f"), {margin:.1f} px overscan, traced in {result.seconds:.2f} s, "
        f"{total:.2f} s with files"
    )
    for kind, p in paths.items():
        typer.echo(f"  {kind:<8} {p}")
