"""``cinelens shot render``: a whole shot to a frame sequence, in process or on a dask cluster."""

from __future__ import annotations

import json
import os
import shlex
import sys
import time
from pathlib import Path

import typer

from cinelens import farm
from cinelens.cli._common import (
    default_output_folder,
    given_options,
    parse_choice,
    parse_device,
    parse_number,
    parse_resolution,
    parse_sectors,
)
from cinelens.cli._memory import cache_max_option, max_memory_option
from cinelens.cli.app import failure_line
from cinelens.cli.shot import shot_app
from cinelens.errors import CinelensError, InputError, OptionError


class FramesFailed(CinelensError):
    """Some frames (or the contact sheet or preview) failed; the others were written.

    Exit code 2 when every failure is the input's, the disk's or the folder's; 1 when one is
    an internal error.
    """

    exit_code = 2

    def __init__(self, message: str, *, internal: bool = False):
        super().__init__(message)
        self.exit_code = 1 if internal else 2


@shot_app.command("render")
def render(
    ctx: typer.Context,
    shot: str = typer.Argument(..., help="The shot (.usda)."),
    output: Path | None = typer.Option(
        None, "--output", "-o", help="Output folder, created if missing (default: render/<shot>)."
    ),
    frames: str | None = typer.Option(None, "--frames", "-f", help="Frames: 12, 1-48, 1-48x2 or 1,5,9-12."),
    resolution: str | None = typer.Option(None, "--resolution", "-r", help="WIDTHxHEIGHT, e.g. 512x512."),
    scale: str | None = typer.Option(None, "--scale", help="Scale of the shot's resolution, e.g. 0.5."),
    device: str = typer.Option("cpu", "--device", help="cpu, cuda or cuda:N."),
    camera: str | None = typer.Option(None, "--camera", help="Render camera prim path (overrides the shot)."),
    samples_out: bool = typer.Option(
        False, "--samples-out", help="Also write each frame's samples (deep EXR)."
    ),
    resume: bool = typer.Option(False, "--resume", help="Skip frames already complete for these settings."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Render over existing frames."),
    scheduler: str | None = typer.Option(
        None,
        "--scheduler",
        help="A farm's dask scheduler tcp://HOST:PORT; default from the variable $DASK_SCHEDULER_ADDRESS",
    ),
    workers: int = typer.Option(
        0, "--workers", help="Start a local dask cluster of N worker processes (at most one per core)."
    ),
    film: str | None = typer.Option(None, "--film", help="fixed-fov or paper (overrides cinelens:film)."),
    compositing: str | None = typer.Option(
        None, "--compositing", help="layered or paper (overrides the shot)."
    ),
    psf: str | None = typer.Option(None, "--psf", help="PSF model: lommel, disk, gaussian, polygon."),
    aa_levels: int = typer.Option(2, "--aa-levels", help="Adaptive antialiasing depth of the tracer (0-8)."),
    layers: int | None = typer.Option(
        None,
        "--layers",
        help="Surfaces the tracer keeps per primary ray: 1 first hits only, N also up to N-1 hidden "
        "surfaces behind them where the lens can uncover them (1-16; default: the shot's cinelens:layers, "
        "else 2).",
        show_default=False,
    ),
    aperture_sectors: str | None = typer.Option(
        None,
        "--aperture-sectors",
        metavar="[auto|N]",
        help="Layered compositing once per equal sector of the lens, averaged: occlusion follows where a "
        "ray crosses the lens (a blurred surface over another blurred one). auto (default): 8 sectors only "
        "where that happens; N (1-64) forces N everywhere (8: about 2-3x the focus time).",
        show_default=False,
    ),
    max_memory: str | None = max_memory_option(),
    cache_max: str | None = cache_max_option(),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="Print nothing but errors."),
    as_json: bool = typer.Option(
        False, "--json", help="Print the summary as one JSON object: the files written, timings per stage."
    ),
) -> None:
    """Render a shot: for each frame trace -> focus (depth of field, motion blur) -> filters -> write.

    Writes DIR/<shot>.<frame>.exr (beauty, alpha, Z, id, motion, pin-hole; lens values in the
    metadata) and .png, then <shot>.contact.png and <shot>.preview.gif. Frames are written atomically;
    --resume skips frames already complete for the same shot and settings.
    """
    # Heavy (torch, pxr, OpenImageIO): imported when the command runs, so `cinelens --help` stays fast.
    from cinelens.focus import MODES
    from cinelens.optics.thin_lens import FILMS
    from cinelens.render import (
        FrameResult,
        RenderOptions,
        finish_shot,
        frame_paths,
        plan_frames,
        render_frame,
        shot_name,
    )
    from cinelens.shot import MAX_RESOLUTION
    from cinelens.shot.frames import format_frames

    if resume and overwrite:
        raise OptionError("--resume", "with --overwrite", "one of --resume or --overwrite, not both")
    device = parse_device(device)
    res = parse_resolution(resolution, MAX_RESOLUTION) if resolution else None
    sc = parse_number("--scale", scale) if scale is not None else None
    if sc is not None and not 0 < sc <= 16:
        raise OptionError("--scale", scale, "a factor in (0, 16]")
    farm.check_local_workers(workers)
    if film is not None:
        film = parse_choice("--film", film, FILMS)
    if compositing is not None:
        compositing = parse_choice("--compositing", compositing, MODES)
    if not 0 <= aa_levels <= 8:
        raise OptionError("--aa-levels", aa_levels, "an integer 0..8")
    if layers is not None and not 1 <= layers <= 16:
        raise OptionError("--layers", layers, "an integer 1..16")
    if aperture_sectors is not None:
        aperture_sectors = parse_sectors(aperture_sectors, compositing)
    out_dir = output or default_output_folder("render", shot)
    options = RenderOptions(
        output_dir=str(out_dir),
        resolution=res,
        scale=sc,
        device=device,
        camera=camera,
        samples_out=samples_out,
        aa_levels=aa_levels,
        layers=layers,
        film=film,
        compositing=compositing,
        psf=psf,
        aperture_sectors=aperture_sectors,
    )
    todo, skipped, key = plan_frames(shot, options, frames, resume=resume, overwrite=overwrite)
    check_output_folder(out_dir, "--output" if output else "the output folder")
    address = farm.scheduler_address(scheduler)
    results, t0 = [], time.perf_counter()

    skipped_results = [
        FrameResult(
            f,
            "skipped",
            paths={k: str(v) for k, v in frame_paths(out_dir, shot_name(shot), f).items() if k != "samples"},
        )
        for f in skipped
    ]

    def report(r) -> None:
        results.append(r)
        if r.status == "failed":
            where = r.paths.get("exr") or f"frame {r.frame:g}"
            what = r.error.removeprefix(f"{where}: ")  # a failed write of the EXR names it already
            typer.echo(failure_line(f"{where} (frame {r.frame:g}): {what}"), err=True)

    run = farm.FarmRun(address, workers, report=farm.FarmReport())
    task_shot, task_options = shot, options
    if run.on_cluster:  # workers run in folders of their own: every path they get is absolute
        from cinelens.cli._farm import shot_render_job

        task_shot, task_options, run.job = shot_render_job(shot, options)
    if quiet or as_json or not sys.stderr.isatty():
        run.frames(render_frame, todo, task_shot, task_options, key, on_result=report)
    else:
        with_progress(render_frame, todo, (task_shot, task_options, key), run, report)
    summary = finish_shot(shot, options, results + skipped_results, time.perf_counter() - t0)
    if as_json:
        data = summary.as_json()
        if run.on_cluster:
            data["farm"] = run.report.as_json()
        written = [r for r in summary.frames if r.status == "rendered"]
        data["outputs"] = {  # what this run wrote, by kind (every command's --json names its outputs)
            "frames": [r.paths.get("exr") for r in written],
            "previews": [r.paths.get("png") for r in written],
            **{k: data[k] for k in ("contact_sheet", "preview") if data[k]},
        }
        typer.echo(json.dumps(data))
    elif not quiet:
        _print_summary(summary, skipped)
        for line in run.report.lines():
            typer.echo(line)
    for line in summary.errors:
        typer.echo(failure_line(line), err=True)
    if summary.failed:
        failed = [r.frame for r in summary.failed]
        again = _resume_command(ctx, shot, out_dir, failed)
        where = f" (the others are in {out_dir})" if len(failed) < len(summary.frames) else ""
        raise FramesFailed(
            f"{len(failed)} of {len(summary.frames)} frames failed: {format_frames(failed)}{where}; "
            f"to render them again: {again}",
            internal=any(r.internal for r in summary.failed),
        )
    if summary.errors:
        raise FramesFailed(
            f"every frame is in {out_dir}, but {len(summary.errors)} shot file(s) could not be written: "
            f"{summary.errors[0]}"
        )


def with_progress(fn, todo, args, run, report) -> None:
    """Run ``fn(frame, *args)`` over the frames ``todo`` (where ``run`` says) with a progress bar on the
    terminal, each result to ``report``."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    columns = (
        TextColumn("[bold]{task.fields[frame]}"),
        TextColumn("{task.fields[stage]:<8}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
    )
    with Progress(*columns, transient=False) as bar:
        task = bar.add_task("render", total=len(todo), frame="", stage="")

        def stage(frame, name):
            bar.update(task, frame=f"frame {frame:g}", stage=name)

        def done(r):
            report(r)
            bar.advance(task)

        if run.on_cluster:
            bar.update(task, frame="farm", stage=f"{run.workers or 'cluster'} workers")
            run.frames(fn, todo, *args, on_result=done)
        else:
            run.frames(lambda f, *a: fn(f, *a, progress=stage), todo, *args, on_result=done)


def _print_summary(summary, skipped) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console(stderr=False)
    rendered = [r for r in summary.frames if r.status == "rendered"]
    console.print(
        f"{Path(summary.shot).name}: {len(rendered)} rendered, {len(skipped)} skipped, "
        f"{len(summary.failed)} failed in {summary.seconds:.1f} s"
    )
    table = Table()
    table.add_column("stage")
    table.add_column("total (s)", justify="right")
    table.add_column("per frame (s)", justify="right")
    for stage, secs in summary.stage_seconds().items():
        table.add_row(stage, f"{secs:.2f}", f"{secs / max(1, len(rendered)):.2f}")
    console.print(table)
    if rendered:
        console.print(f"samples per frame: {sum(r.samples for r in rendered) / len(rendered):,.0f}")
    console.print(f"frames:        {summary.output_dir}")
    if summary.contact_sheet:
        console.print(f"contact sheet: {summary.contact_sheet}")
        console.print(f"preview:       {summary.preview}")


def check_output_folder(folder: Path, where: str) -> None:
    """Create the output folder now, so that an unusable one is one line before any frame renders."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except (OSError, ValueError) as e:
        raise InputError(
            f"{where} {folder}: cannot create the folder: {getattr(e, 'strerror', None) or e}"
        ) from None
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(f"{where} {folder}: the folder is not writable")


#: Options left out of the command that renders failed frames again (it names its own).
_NOT_REPEATED = {"shot", "output", "frames", "resume", "overwrite", "quiet", "as_json"}


def _resume_command(ctx: typer.Context, shot: str, out_dir: Path, frames: list[float]) -> str:
    """``cinelens shot render SHOT -o DIR --frames F [the options given] --resume``, shell-quoted."""
    from cinelens.shot.frames import format_frames

    args = ["cinelens", "shot", "render", shot, "-o", str(out_dir), "--frames", format_frames(frames)]
    args += given_options(ctx, _NOT_REPEATED)
    return shlex.join([*args, "--resume"])
