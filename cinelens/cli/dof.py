"""``cinelens dof``: the depth-of-field calculator (P&C 1981, §2.2, eqs. (3)-(6); Table 1)."""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass
from pathlib import Path

import typer

from cinelens.cli._common import UNITS_MM, check_plot_path, parse_choice, parse_number, parse_number_list
from cinelens.cli.app import app
from cinelens.errors import InputError, OptionError

#: Decimals printed per unit (Table 1 is to the millimetre).
_DECIMALS = {"mm": 0, "cm": 1, "m": 3, "in": 2, "ft": 3}


@dataclass(frozen=True)
class DofRow:
    """One lens setting and its depth of field, all lengths in mm (``far``/``dof`` may be inf)."""

    focal_length_mm: float
    f_stop: float
    focus_mm: float
    hyperfocal_mm: float
    near_mm: float
    far_mm: float
    criterion: str
    coc_mm: float

    @property
    def dof_mm(self) -> float:
        return self.far_mm - self.near_mm

    @property
    def front_mm(self) -> float:
        return self.focus_mm - self.near_mm

    @property
    def behind_mm(self) -> float:
        return self.far_mm - self.focus_mm

    def as_json(self) -> dict:
        def finite(x: float) -> float | None:
            return None if math.isinf(x) else x

        return {
            "focal_length_mm": self.focal_length_mm,
            "f_stop": self.f_stop,
            "focus_mm": self.focus_mm,
            "hyperfocal_mm": self.hyperfocal_mm,
            "near_mm": self.near_mm,
            "far_mm": finite(self.far_mm),
            "dof_mm": finite(self.dof_mm),
            "criterion": self.criterion,
            "coc_mm": self.coc_mm,
        }


def compute_rows(focal_lengths, f_stops, focuses_mm, criterion: str, coc_mm: float) -> list[DofRow]:
    """One :class:`DofRow` per (focal length, f-stop, focus) combination, in that nesting order."""
    from cinelens.optics import acceptable_coc, depth_of_field

    rows = []
    for F, n, U in itertools.product(focal_lengths, f_stops, focuses_mm):
        if not math.isfinite(U):
            raise OptionError("--focus", f"{U:g} mm", "a finite distance")
        if not U > F:
            raise OptionError("--focus", f"{U:g} mm", f"a distance beyond the focal length ({F:g} mm)")
        try:
            near, far, H = depth_of_field(U, F, n, criterion=criterion, coc=coc_mm)
        except (ZeroDivisionError, OverflowError):
            near = far = H = math.nan
        if not (math.isfinite(H) and math.isfinite(near)):
            # A denormal f-stop or CoC: n·c underflows to 0 or F²/(n·c) overflows.
            if criterion == "coc":
                where, formula = f"--f-stop {n:g} --coc {coc_mm:g}", f"F²/(n·c) with F = {F:g} mm"
            else:
                where, formula = f"--f-stop {n:g}", f"1000·F/n with F = {F:g} mm"
            raise InputError(
                f"{where}: the hyperfocal distance {formula} overflows; expected a larger f-stop"
                + (" or CoC" if criterion == "coc" else "")
            )
        rows.append(
            DofRow(F, n, U, H, near, far, criterion, acceptable_coc(F, criterion=criterion, coc=coc_mm))
        )
    return rows


def _length(x_mm: float, units: str) -> str:
    if math.isinf(x_mm):
        return "∞"
    return f"{x_mm / UNITS_MM[units]:.{_DECIMALS[units]}f}"


def _print_table(rows: list[DofRow], units: str, criterion: str, coc_mm: float, fmt: str | None) -> None:
    from rich.console import Console
    from rich.table import Table

    if criterion == "paper":
        caption = "criterion: paper (the eye resolves U/1000: H = 1000·F/n)"
    else:
        caption = f"criterion: coc (c = {coc_mm:g} mm on the film{', format ' + fmt if fmt else ''})"
    table = Table(
        title=f"Depth of field (focal length in mm, distances in {units})",
        caption=caption,
        title_justify="left",
        caption_justify="left",
    )
    for head in (
        "focal",
        "f-stop",
        "focus",
        "hyperfocal",
        "near U−",
        "far U+",
        "depth of field",
        "in front",
        "behind",
    ):
        table.add_column(head, justify="right")
    for r in rows:
        table.add_row(
            f"{r.focal_length_mm:g}",
            f"{r.f_stop:g}",
            _length(r.focus_mm, units),
            _length(r.hyperfocal_mm, units),
            _length(r.near_mm, units),
            _length(r.far_mm, units),
            _length(r.dof_mm, units),
            _length(r.front_mm, units),
            _length(r.behind_mm, units),
        )
    Console(width=max(110, Console().width)).print(table)


def curve_colours(n: int) -> list[tuple[float, float, float, float]]:
    """``n`` RGBA colours, all different: matplotlib's tab10 up to 10 curves, tab20 up to 20, else
    ``n`` even steps along turbo (the default cycle would repeat its first colours from the 11th)."""
    import matplotlib

    if n <= 10:
        cmap = matplotlib.colormaps["tab10"]
        return [cmap(i) for i in range(n)]
    if n <= 20:
        cmap = matplotlib.colormaps["tab20"]
        return [cmap(i) for i in range(n)]
    cmap = matplotlib.colormaps["turbo"]
    return [cmap(0.05 + 0.9 * i / (n - 1)) for i in range(n)]


def plot_rows(rows: list[DofRow], path: Path, units: str) -> Path:
    """CoC diameter against object distance for each row, DOF limits marked (the paper's Fig. 5)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from cinelens.image import atomic_path
    from cinelens.optics import coc_diameter

    fig, ax = plt.subplots(figsize=(8, 5), dpi=120)
    scale = UNITS_MM[units]
    for i, (r, colour) in enumerate(zip(rows, curve_colours(len(rows)), strict=True)):
        hi = r.far_mm * 1.6 if math.isfinite(r.far_mm) else r.focus_mm * 4
        lo = max(r.focal_length_mm * 1.05, r.near_mm * 0.6)
        P = np.linspace(lo, hi, 800)
        c = coc_diameter(P, r.focus_mm, r.focal_length_mm, r.f_stop, film="paper")
        (line,) = ax.plot(
            P / scale,
            c,
            lw=1.4,
            color=colour,
            label=f"F={r.focal_length_mm:g} f/{r.f_stop:g} U={_length(r.focus_mm, units)} {units}",
        )
        for lim in (r.near_mm, r.far_mm):
            if math.isfinite(lim):
                ax.axvline(lim / scale, color=line.get_color(), ls=":", lw=1)
        if i == 0:
            ax.axhline(r.coc_mm, color="k", ls="--", lw=0.8, label=f"acceptable CoC {r.coc_mm:g} mm")
    ax.set_xlabel(f"object distance P [{units}]")
    ax.set_ylabel("circle of confusion diameter on film [mm]")
    ax.set_title("Circle of confusion (P&C 1981, eq. 8); dotted: near / far limits of depth of field")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=path.suffix.lower().lstrip(".") or "png")
    plt.close(fig)
    return path


#: ``--help`` of ``--criterion`` (``dof`` and ``shot info --plot``).
CRITERION_HELP = "coc: a fixed CoC on the film (default); paper: the eye resolves U/1000."
#: ``--help`` of ``--coc``.
COC_HELP = "Acceptable CoC diameter on the film in mm (criterion coc; default: the --format's)."


def parse_criterion(text: str) -> str:
    """``--criterion``: one of :data:`cinelens.optics.CRITERIA` (``coc``, ``paper``)."""
    from cinelens.optics import CRITERIA

    return parse_choice("--criterion", text, CRITERIA)


def parse_coc(criterion: str, coc: str | None, film_format: str | None) -> float:
    """The acceptable CoC diameter on the film, mm, from ``--coc`` / ``--format`` (0 for ``paper``).

    ``coc``: the given diameter; else the film format's (default: full frame, c = 0.03 mm). The
    ``paper`` criterion takes neither (its CoC is F/1000).
    """
    from cinelens.camera import DEFAULT_FORMAT, FILM_FORMATS

    if criterion == "paper":
        for opt, given in (("--coc", coc), ("--format", film_format)):
            if given is not None:
                raise OptionError(
                    opt, given, "no value with --criterion paper (it applies to --criterion coc)"
                )
        return 0.0
    if coc is not None:
        return parse_number("--coc", coc)
    return FILM_FORMATS[parse_choice("--format", film_format or DEFAULT_FORMAT, FILM_FORMATS)].coc_mm


@app.command("dof")
def dof(
    focal_length: str = typer.Option(
        ..., "--focal-length", "-F", help="Focal length in mm (comma list allowed)."
    ),
    f_stop: str = typer.Option(..., "--f-stop", "-n", help="Aperture number(s), e.g. 5.6 or 5.6,11,22."),
    focus: str = typer.Option(
        ..., "--focus", "-U", help="Focused distance(s) in --units, e.g. 2000,980,550,290."
    ),
    criterion: str = typer.Option("coc", "--criterion", help=CRITERION_HELP),
    coc: str | None = typer.Option(None, "--coc", help=COC_HELP),
    film_format: str | None = typer.Option(
        None,
        "--format",
        help="Film format preset setting c: paper-30mm, full-frame (default), super35, aps-c, 16mm, imax-65.",
    ),
    units: str = typer.Option("mm", "--units", help="Units of --focus and of the output: mm, cm, m, ft, in."),
    as_json: bool = typer.Option(False, "--json", help="One JSON object per row (lengths in mm)."),
    plot: Path | None = typer.Option(
        None, "--plot", help="Write CoC against distance (Fig. 5) to this image file."
    ),
) -> None:
    """Depth of field: hyperfocal distance, far limit U+, near limit U−, total and split.

    Focal length and CoC are in millimetres (as lenses and film are specified); focus distances and
    the printed lengths are in --units. With --criterion paper,
    `cinelens dof -F 55 --f-stop 5.6,11,22 --focus 2000,980,550,290` reproduces the paper's Table 1.
    """
    criterion = parse_criterion(criterion)
    units = parse_choice("--units", units, UNITS_MM)
    focal_lengths = parse_number_list("--focal-length", focal_length)
    f_stops = parse_number_list("--f-stop", f_stop)
    focuses = [u * UNITS_MM[units] for u in parse_number_list("--focus", focus)]
    coc_mm = parse_coc(criterion, coc, film_format)
    if plot is not None:
        check_plot_path(plot)
    rows = compute_rows(focal_lengths, f_stops, focuses, criterion, coc_mm)
    if as_json:
        for r in rows:
            typer.echo(json.dumps(r.as_json()))
    else:
        _print_table(rows, units, criterion, coc_mm, film_format)
    if plot is not None:
        written = plot_rows(rows, plot, units)
        if not as_json:
            typer.echo(f"plot written to {written}")
