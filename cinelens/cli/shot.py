"""``cinelens shot info|validate``: what a USD shot holds, and whether the renderer can use it.

``shot_app`` is the ``cinelens shot`` sub-command group; ``shot render`` (in ``cli.render``) joins it.
"""

from __future__ import annotations

import json
import sys
import warnings
from pathlib import Path

import typer

from cinelens.cli._common import check_plot_path
from cinelens.cli.app import app
from cinelens.cli.dof import COC_HELP, CRITERION_HELP, parse_coc, parse_criterion

shot_app = typer.Typer(
    name="shot",
    help="USD shots: inspect them (info), check them (validate), render them (render).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
app.add_typer(shot_app, name="shot")

_SHOT_HELP = "The shot: a USD file (.usda, .usdc, .usd)."
_CAMERA_HELP = "Camera prim path to use instead of the RenderSettings camera, e.g. /World/Camera."


def _open(shot: str, camera: str | None):
    """read_shot with its warnings collected (printed by the caller, once)."""
    from cinelens.shot import read_shot
    from cinelens.shot._usd import quiet_stderr

    with warnings.catch_warnings(), quiet_stderr():  # USD's Tf warnings: problems are cinelens lines
        warnings.simplefilter("ignore")
        return read_shot(shot, camera=camera)


def _warn(lines: list[str]) -> None:
    for w in lines:
        typer.echo("cinelens: warning: " + " ".join(w.split()), err=True)


def _frames(s, text: str | None):
    from cinelens.shot import parse_frames

    if text is None:
        return s.frames()
    return parse_frames(text, "--frames", start=s.start, end=s.end)


def _n(count: int, noun: str) -> str:
    return f"{count:,} {noun}{'' if count == 1 else 's'}"


def _checked_text(checked: int, listed: int, verb: str = "checked") -> str:
    """``48 frames``, or ``1,000 of 1,000,000,000 frames checked: the first, the last, ...``."""
    if checked == listed:
        return _n(listed, "frame")
    return (
        f"{checked:,} of {listed:,} frames {verb}: the first, the last, every authored time sample "
        "and evenly spaced frames (pass --frames for others)"
    )


def _console():
    from rich.console import Console

    return Console(highlight=False, emoji=False, soft_wrap=False, width=None if sys.stdout.isatty() else 140)


@shot_app.command("info")
def info(
    shot: str = typer.Argument(..., help=_SHOT_HELP, show_default=False),
    frames: str | None = typer.Option(
        None,
        "--frames",
        help="Frames to tabulate: 12, 1-48, 1-48x2 or 1,5,9-12 (default: the whole shot).",
        show_default=False,
    ),
    camera: str | None = typer.Option(None, "--camera", help=_CAMERA_HELP, show_default=False),
    plot: Path | None = typer.Option(
        None,
        "--plot",
        help="Draw the focus chart to this image (.png, .svg, .pdf, ...): per frame the focus distance, "
        "the near and far limits of the depth of field and the depth of each subject.",
        show_default=False,
    ),
    criterion: str = typer.Option("coc", "--criterion", help="Depth-of-field criterion. " + CRITERION_HELP),
    coc: str | None = typer.Option(None, "--coc", help=COC_HELP, show_default=False),
    subjects: list[str] | None = typer.Option(
        None,
        "--subject",
        help="Prim whose depth the chart shows (repeatable; default: the focus target, then the "
        "shot's prims, 8 in all).",
        show_default=False,
    ),
    as_json: bool = typer.Option(
        False, "--json", help="Print one JSON object instead of tables (with the focus chart's data)."
    ),
) -> None:
    """Show a shot: frame range, fps, resolution, camera, prims, lights and the lens per frame.

    Prints the prims and lights with their surface ids, and per frame the focal length, f-stop,
    focus distance (and where it came from: the attribute or the focus target), the near and far
    limits of the depth of field (--criterion, as cinelens dof), shutter, exposure, fade and the
    camera's cinelens: settings. --plot draws the focus chart; --json prints all of it, the chart's
    data under focus_chart.
    """
    from cinelens.shot._usd import quiet_stderr
    from cinelens.shot.focus_chart import CHART_FRAME_LIMIT, focus_chart
    from cinelens.shot.frames import TABLE_FRAME_LIMIT, frame_text

    criterion = parse_criterion(criterion)
    coc_mm = parse_coc(criterion, coc, None)
    if plot is not None:
        check_plot_path(plot)
    s = _open(shot, camera)
    fs = _frames(s, frames)
    with quiet_stderr():  # USD's own Tf warnings: every problem is reported as a cinelens line
        d = s.describe(fs)
        chart = focus_chart(
            s,
            fs,
            criterion=criterion,
            coc_mm=coc_mm,
            subjects=subjects or None,
            limit=CHART_FRAME_LIMIT if plot is not None else TABLE_FRAME_LIMIT,
        ).as_json()
    _warn(s.warnings)
    written = None
    if plot is not None:
        from cinelens.cli._plot import plot_focus_chart

        written = plot_focus_chart(chart, plot, title=Path(shot).name)
    if as_json:
        d["focus_chart"] = chart
        d["outputs"] = {"plot": str(written)} if written is not None else {}
        typer.echo(json.dumps(d, indent=2))
        return
    from rich.table import Table

    con = _console()
    con.print(f"[bold]{d['file']}[/bold]")
    if d["doc"]:
        con.print(d["doc"])
    con.print(
        f"frames {frame_text(d['frame_range'][0])}-{frame_text(d['frame_range'][1])} "
        f"({_n(d['frame_count'], 'frame')}) "
        f"at {d['fps']:g} fps · "
        f"{d['resolution'][0]}x{d['resolution'][1]} px (pixel aspect {d['pixel_aspect']:g}) · "
        f"gate {d['gate_mm'][0]:g}x{d['gate_mm'][1]:g} mm · camera {d['camera']}"
        + (f" (from {d['render_settings']})" if d["render_settings"] else "")
        + f" · {d['meters_per_unit']:g} m per scene unit"
    )
    t = Table(title="prims", title_justify="left")
    for c in ("surface id", "kind", "path"):
        t.add_column(c, justify="right" if c == "surface id" else "left")
    for p in d["prims"]:
        t.add_row(str(p["surface_id"]), p["kind"], p["path"])
    for lg in d["lights"]:
        t.add_row(str(lg["surface_id"]), f"light ({lg['type']})", lg["path"])
    con.print(t)
    shown = len(d["frames"])
    title = "camera per frame"
    if shown != d["frames_listed"]:
        title += ", " + _checked_text(shown, d["frames_listed"], "shown")
    t = Table(title=title, title_justify="left")
    columns = ("frame", "focal mm", "f-stop", "focus mm", "focus from", "near mm", "far mm")
    for c in (*columns, "shutter", "exposure", "fade"):
        t.add_column(c, justify="left" if c == "focus from" else "right")
    limits = {r["frame"]: r for r in chart["frames"]}
    for r in d["frames"]:
        fade = f"{r['fade_amount']:.3g}"
        if r["fade_amount"] > 0:
            fade += " to (" + ", ".join(f"{c:g}" for c in r["fade_color"]) + ")"
        lim = limits.get(r["frame"], {})
        t.add_row(
            f"{r['frame']:g}",
            f"{r['focal_length_mm']:.4g}",
            "pinhole" if r["f_stop"] == 0 else f"{r['f_stop']:.3g}",
            f"{r['focus_distance_mm']:.5g}",
            r["focus_source"],
            _limit(lim, "near_mm"),
            _limit(lim, "far_mm"),
            f"{r['shutter_open']:g}..{r['shutter_close']:g} ({r['shutter_angle_deg']:g}°)",
            f"{r['exposure']:+.3g}",
            fade,
        )
    con.print(t)
    crit = "the eye resolves U/1000" if criterion == "paper" else f"CoC {coc_mm:g} mm on the film"
    con.print(f"depth of field: criterion {criterion} ({crit})")
    if d["settings"]:
        t = Table(title="cinelens: settings per frame", title_justify="left")
        t.add_column("frames", justify="right")
        for name in d["settings"]:
            t.add_column(name.removeprefix("cinelens:"), justify="right")
        for first, last, values in _runs(d["frames"]):
            span = f"{first:g}" if first == last else f"{first:g}-{last:g}"
            t.add_row(span, *(_setting_text(values[n]) for n in d["settings"]))
        con.print(t)
    else:
        con.print("cinelens: settings: none authored (every setting at its default)")
    if written is not None:
        con.print(f"focus chart: {written}")


def _limit(row: dict, key: str) -> str:
    """A depth-of-field limit for the table: mm, ``∞`` beyond infinity, blank where not charted."""
    if key not in row:
        return ""
    return "∞" if row[key] is None else f"{row[key]:.5g}"


def _setting_text(v) -> str:
    if isinstance(v, list):
        return "(" + ", ".join(f"{c:g}" for c in v) + ")"
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def _runs(rows: list[dict]):
    """(first frame, last frame, settings) for each run of rows whose settings are the same."""
    runs: list[list] = []
    for r in rows:
        if runs and runs[-1][2] == r["settings"]:
            runs[-1][1] = r["frame"]
        else:
            runs.append([r["frame"], r["frame"], r["settings"]])
    return runs


@shot_app.command("validate")
def validate(
    shot: str = typer.Argument(..., help=_SHOT_HELP, show_default=False),
    frames: str | None = typer.Option(
        None, "--frames", help="Frames to check (default: the whole shot).", show_default=False
    ),
    camera: str | None = typer.Option(None, "--camera", help=_CAMERA_HELP, show_default=False),
    as_json: bool = typer.Option(False, "--json", help="Print {problems, warnings} as JSON."),
) -> None:
    """Check that the renderer can use every frame of a shot; list every problem.

    Evaluates camera, lens values, focus, shutter, cinelens: settings, geometry, materials,
    textures and lights at every frame. Exits 0 when the shot is fine; otherwise prints every
    problem (one line each, with the frames it occurs at) and exits 2.
    """
    from cinelens.errors import CinelensError

    try:
        s = _open(shot, camera)
    except CinelensError as e:
        if not as_json:  # a shot that cannot be read at all: the one error line every command gives
            raise
        problems, warns, fs, listed = [str(e)], [], [], 0
    else:
        from cinelens.shot._usd import quiet_stderr

        every = _frames(s, frames)
        listed = len(every)
        with quiet_stderr():
            fs = s.checked_frames(every)
            problems, warns = s.validate(fs), s.warnings
    if as_json:
        typer.echo(
            json.dumps(
                {
                    "file": shot,
                    "ok": not problems,
                    "problems": problems,
                    "warnings": warns,
                    "frames_checked": len(fs),
                    "frames_listed": listed,
                },
                indent=2,
            )
        )
    else:
        _warn(warns)
        for p in problems:
            typer.echo("problem: " + " ".join(p.split()))
        if not problems:
            things = f"{_n(len(s.primitives), 'prim')}, {_n(len(s.lights), 'light')}"
            frames_text = _checked_text(len(fs), listed)
            line = f"{frames_text}, {things}" if len(fs) == listed else f"{things}; {frames_text}"
            typer.echo(f"ok: {shot}: {line}")
        else:
            if not listed:
                checked = ""
            elif len(fs) == listed:
                checked = f" ({_n(listed, 'frame')} checked)"
            else:
                checked = f"; {_checked_text(len(fs), listed)}"
            typer.echo(f"{_n(len(problems), 'problem')} in {shot}{checked}", err=True)
    if problems:
        raise typer.Exit(2)
