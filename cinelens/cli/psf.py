"""``cinelens psf``: the point-spread function of one depth (P&C 1981, §2.4 and §3.2)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import typer

from cinelens.camera.filmback import DEFAULT_FORMAT
from cinelens.cli._common import UNITS_MM, check_plot_path, command_seconds, parse_choice, parse_number
from cinelens.cli.app import app
from cinelens.errors import OptionError
from cinelens.optics.spectrum import DEFAULT_WAVELENGTH_NM, check_wavelength
from cinelens.optics.thin_lens import DEFAULT_FILM, FILMS


def psf_summary(
    lens, filmback, depth_mm: float, *, model: str, film: str, wavelength_nm: float, cache: bool = True
) -> dict:
    """Everything ``cinelens psf`` prints, lengths in mm (px where named), plus the bank built."""
    from cinelens.focus import build_psf_bank
    from cinelens.optics.diffraction import AIRY_FIRST_ZERO, encircled_energy

    bank = build_psf_bank(
        lens, filmback, depth_mm, depth_mm, model=model, film=film, wavelength_nm=wavelength_nm, cache=cache
    )
    pitch = filmback.pixel_pitch_mm
    if lens.is_pinhole:
        u, v_per_mm, coc_r, airy = 0.0, 0.0, 0.0, 0.0
    else:
        p = lens.defocus(depth_mm, film, wavelength_nm)
        u, v_per_mm = float(p["u"]), float(p["v_per_mm"])
        coc_r, airy = float(p["coc_radius_mm"]), float(p["airy_radius_mm"])
    if model == "lommel":
        if v_per_mm > 0:
            e_geo, e_plus = encircled_energy(u, [max(u, 1e-12), u + 3 * AIRY_FIRST_ZERO])
        else:
            e_geo, e_plus = 1.0, 1.0
    elif model == "disk":
        e_geo = e_plus = 1.0
    elif model == "gaussian":  # sigma = R / 2 (GaussianModel)
        sigma = coc_r / 2.0
        e_geo = 1.0 - math.exp(-(coc_r**2) / (2 * sigma**2)) if sigma > 0 else 1.0
        e_plus = 1.0 - math.exp(-((coc_r + 3 * airy) ** 2) / (2 * sigma**2)) if sigma > 0 else 1.0
    else:  # any other registered model: integrate its density over the circle
        from cinelens.focus import PsfSpec

        spec = PsfSpec(depth_mm, coc_r / pitch, u, v_per_mm * pitch, wavelength_nm, lens)
        e_geo, e_plus = (
            _model_energy_inside(model, spec, r / pitch * (1 + 1e-9)) for r in (coc_r, coc_r + 3 * airy)
        )
    table = bank.tables[0]
    return {
        "focal_length_mm": lens.focal_length_mm,
        "f_stop": lens.f_number,
        "focus_mm": lens.focus_distance_mm,
        "depth_mm": depth_mm,
        "model": model,
        "film": film,
        "wavelength_nm": wavelength_nm,
        "coc_diameter_mm": 2 * coc_r,
        "coc_diameter_px": 2 * coc_r / pitch,
        "u": u,
        "airy_radius_mm": airy,
        "airy_radius_px": airy / pitch,
        "energy_in_coc": float(e_geo),
        "energy_in_coc_plus_3_airy": float(e_plus),
        "table_px": int(table.shape[-1]),
        "pixel_pitch_mm": pitch,
        "_bank": bank,
    }


def _model_energy_inside(model: str, spec, radius_px: float) -> float:
    """∫∫ over the disk r < radius of the model's density (polar Gauss-Legendre x uniform angles)."""
    import numpy as np

    from cinelens.focus import PSF_MODELS

    if radius_px <= 0:
        return 0.0
    x, w = np.polynomial.legendre.leggauss(400)
    r = 0.5 * radius_px * (x + 1.0)
    wr = 0.5 * radius_px * w
    th = np.linspace(0.0, 2 * np.pi, 256, endpoint=False)
    px = r[:, None] * np.cos(th)[None, :]
    py = r[:, None] * np.sin(th)[None, :]
    f = PSF_MODELS[model].density(spec, px, py)
    return float(np.sum(wr * r * f.mean(axis=1)) * 2 * np.pi)


def sample_position(bank) -> tuple[float, float]:
    """Where the sample of the plotted table (the last cell, ``tables[0][:, -1, -1]``) lies, ``(x, y)`` px
    from the centre of its pixel: its cell's centre, ``(G - 1/2) / G - 1/2`` (0.25 px right and down for
    G = 2; the offsets are cell centres, ``(g + 1/2) / G``)."""
    return float(bank.offsets[-1]) - 0.5, float(bank.offsets[-1]) - 0.5


def plot_psf(summary: dict, path: Path) -> Path:
    """The radial profile (the paper's Fig. 7 style) beside the pixel table, as an image file."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from cinelens.image import atomic_path
    from cinelens.optics.diffraction import AIRY_FIRST_ZERO, lommel_intensity

    pitch = summary["pixel_pitch_mm"]
    r_coc = summary["coc_diameter_px"] / 2
    r_airy = summary["airy_radius_px"]
    bank = summary["_bank"]
    table = bank.tables[0][0, -1, -1].double().numpy()  # the sample at the last cell's centre
    cx, cy = sample_position(bank)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.6), dpi=120, gridspec_kw={"width_ratios": [1.5, 1]})
    extent = max(1.3 * r_coc + 4 * r_airy, 2.0)
    r = np.linspace(-extent, extent, 12001)
    u = summary["u"]
    v_per_px = (AIRY_FIRST_ZERO / r_airy) if r_airy > 0 else 0.0
    if summary["model"] == "lommel":
        y = lommel_intensity(u, np.abs(r) * v_per_px) if v_per_px else (r == 0).astype(float)
        ylabel = "I(u, v) / I0  (eq. 13)"
    elif summary["model"] == "disk":
        y = (np.abs(r) <= r_coc).astype(float)
        ylabel = "relative intensity (uniform disk)"
    elif summary["model"] == "gaussian":
        s = max(r_coc / 2, 1e-9)
        y = np.exp(-(r**2) / (2 * s * s))
        ylabel = "relative intensity (Gaussian, σ = R/2)"
    else:  # another registered model: the table's middle row, per pixel
        row = table[table.shape[0] // 2]
        cols = np.arange(row.size) - row.size // 2
        y = np.interp(r, cols, row / max(row.max(), 1e-30), left=0.0, right=0.0)
        ylabel = "pixel table, middle row (relative)"
    ax.plot(r * pitch, y, lw=0.6, color="C0")
    for sgn in (-1, 1):
        ax.axvline(
            sgn * r_coc * pitch,
            color="C3",
            ls="--",
            lw=0.8,
            label="geometric CoC (eq. 8)" if sgn > 0 else None,
        )
    ax.set_xlabel("radius on the film [mm]")
    ax.set_ylabel(ylabel)
    ax.set_title(
        f"{summary['model']}: F={summary['focal_length_mm']:g} mm f/{summary['f_stop']:g}, "
        f"U={summary['focus_mm']:g} mm, depth {summary['depth_mm']:g} mm, u={u:.1f}",
        fontsize=9,
    )
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    s = table.shape[-1]
    half = min(s // 2, int(math.ceil(1.3 * r_coc + 3)))
    c = s // 2
    crop = table[c - half : c + half + 1, c - half : c + half + 1]
    im = bx.imshow(
        crop, cmap="magma", extent=(-half - 0.5, half + 0.5, half + 0.5, -half - 0.5), interpolation="nearest"
    )
    t = np.linspace(0, 2 * np.pi, 200)
    bx.plot(cx + r_coc * np.cos(t), cy + r_coc * np.sin(t), color="c", lw=0.7)  # about the sample
    bx.set_title(f"pixel table (eq. 21), {s}x{s} px, centre {2 * half + 1}x{2 * half + 1} shown", fontsize=9)
    bx.set_xlabel("px")
    fig.colorbar(im, ax=bx, fraction=0.046, label="energy per pixel")
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=path.suffix.lower().lstrip(".") or "png")
    plt.close(fig)
    return path


@app.command("psf")
def psf(
    focal_length: str = typer.Option(..., "--focal-length", "-F", help="Focal length in mm."),
    f_stop: str = typer.Option(..., "--f-stop", "-n", help="Aperture number, e.g. 5.6 (0: a pinhole)."),
    focus: str = typer.Option(..., "--focus", "-U", help="Focused distance in --units."),
    depth: str = typer.Option(..., "--depth", "-z", help="Depth of the point in --units."),
    model: str = typer.Option(
        "lommel",
        "--model",
        help="PSF model: lommel (diffraction, default), disk, gaussian, polygon, or one registered.",
    ),
    film: str = typer.Option(
        DEFAULT_FILM,
        "--film",
        help="fixed-fov: film at the focal length (default); paper: at the focused image.",
    ),
    wavelength: str = typer.Option(f"{DEFAULT_WAVELENGTH_NM:g}", "--wavelength", help="Wavelength in nm."),
    film_format: str = typer.Option(
        DEFAULT_FORMAT,
        "--format",
        help="Gate preset: full-frame (default, as dof), paper-30mm, super35, aps-c, 16mm, imax-65.",
    ),
    width_px: str = typer.Option("512", "--width-px", help="Raster width in pixels (height from the gate)."),
    units: str = typer.Option("mm", "--units", help="Units of --focus and --depth: mm, cm, m, ft, in."),
    as_json: bool = typer.Option(
        False,
        "--json",
        help="Print one JSON object: the values (lengths in mm), the plot written, the time taken.",
    ),
    plot: Path | None = typer.Option(
        None, "--plot", help="Write the radial profile and pixel table to this image."
    ),
) -> None:
    """The PSF of a point at one depth: CoC diameter (mm, px), u, Airy radius, energy in the CoC.

    Example (the paper's hardest setting, on the paper's gate):
    `cinelens psf --focal-length 55 --f-stop 5.6 --focus 290 --depth 980 --format paper-30mm --plot psf.png`.
    """
    from cinelens.camera import FILM_FORMATS, Filmback, Lens

    units = parse_choice("--units", units, UNITS_MM)
    from cinelens.focus import PSF_MODELS

    model = parse_choice("--model", model, PSF_MODELS)
    film = parse_choice("--film", film, FILMS)
    F = parse_number("--focal-length", focal_length)
    n = parse_number("--f-stop", f_stop, allow_zero=True)
    U = parse_number("--focus", focus) * UNITS_MM[units]
    z = parse_number("--depth", depth) * UNITS_MM[units]
    wl = check_wavelength("--wavelength", parse_number("--wavelength", wavelength))
    w = parse_number("--width-px", width_px)
    if w != int(w) or not 1 <= w <= 65536:
        raise OptionError("--width-px", width_px, "a whole number of pixels 1..65536")
    if not U > F:
        raise OptionError("--focus", focus, f"a distance beyond the focal length ({F:g} mm)")
    if not z > F:
        raise OptionError("--depth", depth, f"a distance beyond the focal length ({F:g} mm)")
    if plot is not None:
        check_plot_path(plot)
    lens = Lens(F, n, U)
    filmback = Filmback.from_format(parse_choice("--format", film_format, FILM_FORMATS), int(w))
    s = psf_summary(lens, filmback, z, model=model, film=film, wavelength_nm=wl)
    written = plot_psf(s, plot) if plot is not None else None
    if as_json:
        outputs = {"plot": str(written)} if written is not None else {}
        values = {k: v for k, v in s.items() if not k.startswith("_")}
        typer.echo(json.dumps({**values, "outputs": outputs, "seconds": round(command_seconds(), 4)}))
    else:
        lines = [
            ("lens", f"F = {F:g} mm, f/{n:g}, focused at {U:g} mm; depth {z:g} mm; {wl:g} nm"),
            (
                "film",
                f"{film}, {filmback.width_mm:g} x {filmback.height_mm:g} mm gate, "
                f"{filmback.width_px} x {filmback.height_px} px ({s['pixel_pitch_mm'] * 1000:.1f} µm/px)",
            ),
            ("CoC diameter", f"{s['coc_diameter_mm']:.4f} mm = {s['coc_diameter_px']:.2f} px  (eq. 8)"),
            ("u", f"{s['u']:.2f}  (eqs. 15, 17)"),
            (
                "Airy radius",
                f"{s['airy_radius_mm'] * 1000:.2f} µm = {s['airy_radius_px']:.3f} px  (v = 3.8317)",
            ),
            (
                "energy in CoC",
                f"{100 * s['energy_in_coc']:.2f} %  ({model}); "
                f"{100 * s['energy_in_coc_plus_3_airy']:.2f} % within 3 Airy radii of its edge",
            ),
            ("pixel table", f"{s['table_px']} x {s['table_px']} px  (energy left out < 1e-4)"),
        ]
        for k, v in lines:
            typer.echo(f"{k + ':':<15} {v}")
        if written is not None:
            typer.echo(f"plot written to {written}")
