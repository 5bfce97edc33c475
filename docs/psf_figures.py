"""Draw the figures of docs/psf.md: ``.venv/bin/python docs/psf_figures.py`` (writes docs/img/psf_*.png)."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import matplotlib

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # this checkout's cinelens and its tests' reference twins

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from cinelens.camera import Filmback, Lens  # noqa: E402
from cinelens.focus import PSF_MODELS, PsfSpec, build_psf_bank  # noqa: E402
from cinelens.focus.psf_models import radial_tables  # noqa: E402
from cinelens.optics.diffraction import AIRY_FIRST_ZERO, encircled_energy, lommel_intensity  # noqa: E402
from tests.reference.focus import reference_table  # noqa: E402

IMG = Path(__file__).resolve().parent / "img"


def profiles() -> None:
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4), dpi=110)
    v = np.linspace(0, 16, 2001)
    for u in (0.0, 2 * math.pi, 4 * math.pi, 6 * math.pi, 8 * math.pi):
        a.plot(v, lommel_intensity(u, v), lw=1.2, label=f"u = {u / math.pi:g}π")
    a.axvline(AIRY_FIRST_ZERO, color="k", ls=":", lw=0.8)
    a.set_xlabel("v")
    a.set_ylabel("I(u, v) / I0")
    a.set_title("Near focus: Airy (u = 0) to the axial zero at u = 4π (eq. 19)", fontsize=9)
    a.legend(fontsize=8)
    a.grid(alpha=0.3)
    for u in (50.0, 200.0, 669.0):
        x = np.linspace(0, 1.3, 20001)
        b.plot(x, lommel_intensity(u, x * u) * (u / 2) ** 2, lw=0.5, label=f"u = {u:g}")
    b.axvline(1.0, color="k", ls="--", lw=0.8, label="geometric edge v = u (eq. 8)")
    b.set_xlabel("v / u  (radius / geometric CoC radius)")
    b.set_ylabel("I(u, v) / I0 × (u/2)²")
    b.set_title("Far from focus: a flat disk with fine rings and a diffraction-softened edge", fontsize=9)
    b.legend(fontsize=8, loc="lower left")
    b.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(IMG / "psf_lommel_profiles.png")
    plt.close(fig)


def energy() -> None:
    fig, ax = plt.subplots(figsize=(6.5, 4), dpi=110)
    for u in (0.0, 10.0, 100.0, 669.0):
        dv = np.linspace(-20, 60, 400)
        e = encircled_energy(u, np.maximum(u + dv, 1e-9))
        ax.plot(dv / AIRY_FIRST_ZERO, e, label=f"u = {u:g}")
    ax.axvline(0, color="k", ls="--", lw=0.8)
    ax.set_xlabel("(v − u) / 3.8317: distance from the geometric edge in Airy radii")
    ax.set_ylabel("encircled energy")
    ax.set_ylim(0.5, 1.0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Energy inside the geometric circle plus n Airy radii", fontsize=9)
    fig.tight_layout()
    fig.savefig(IMG / "psf_energy.png")
    plt.close(fig)


def tables() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        bank = build_psf_bank(
            Lens(55.0, 5.6, 290.0), Filmback(30.0, 30.0, 512, 512), 270.0, 1000.0, cache_dir=tmp
        )
    picks = [0, 5, 12, 25, len(bank.tables) - 1]
    fig, axes = plt.subplots(2, len(picks), figsize=(3 * len(picks), 6), dpi=110)
    for col, k in enumerate(picks):
        t = bank.tables[k][0].numpy()
        s = t.shape[-1]
        r = float(bank.coc_radius_px[k])
        half = min(s // 2, int(math.ceil(1.3 * r + 2)))
        c = s // 2
        for row, (iy, ix, name) in enumerate(((0, 0, "corner"), (1, 1, "centre"))):
            ax = axes[row, col]
            ax.imshow(
                t[iy, ix, c - half : c + half + 1, c - half : c + half + 1],
                cmap="magma",
                interpolation="nearest",
                extent=(-half - 0.5, half + 0.5, half + 0.5, -half - 0.5),
            )
            ax.set_title(f"{float(bank.depths_mm[k]):.0f} mm, R = {r:.2f} px, {name}", fontsize=8)
            ax.tick_params(labelsize=7)
    fig.suptitle(
        f"Lommel tables (eq. 21), 55 mm f/5.6 at 290 mm, 512 px on 30 mm: {len(bank.tables)} depths, "
        f"{max(bank.sizes)} px support (tail), centre shown",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(IMG / "psf_tables.png")
    plt.close(fig)


def convergence() -> None:
    model = PSF_MODELS["lommel"]
    lens = Lens(55.0, 5.6, 290.0)
    steps = [1 / 4, 1 / 8, 1 / 16, 1 / 32, 1 / 64]
    fig, ax = plt.subplots(figsize=(6.5, 4), dpi=110)
    for u, vpp in ((0.0, 3.0), (30.0, 4.0), (60.0, 6.0)):
        spec = PsfSpec(500.0, u / vpp, u, vpp, 550.0, lens)
        errs = []
        ref, ref_r = None, None
        for step in steps:
            (t,), (radius,), _ = radial_tables(
                model, [spec], np.array([0.25]), energy_tol=2e-2, radial_step_px=step
            )
            half = t.shape[-1] // 2
            if ref is None or ref.shape[-1] != t.shape[-1] or ref_r != radius:
                ref = reference_table(model, spec, 0.25, 0.25, half, nodes=32, r_max_px=radius)
                ref_r = radius
            errs.append(np.abs(t[0, 0] - ref).max() / ref.max())
        ax.loglog(steps, errs, "o-", label=f"u = {u:g}, {vpp:g} v per px")
    ax.loglog(steps, [0.5 * s**2 for s in steps], "k:", label="∝ step²")
    ax.set_xlabel("annulus width radial_step_px [px]")
    ax.set_ylabel("max |table − reference| / max")
    ax.set_title("Pixel integration converges (sample at (0.25, 0.25))", fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(IMG / "psf_convergence.png")
    plt.close(fig)


def cli_plot() -> None:
    exe = Path(sys.executable).with_name("cinelens")
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, CINELENS_CACHE_DIR=tmp)
        subprocess.run(
            [
                str(exe),
                "psf",
                "--focal-length",
                "55",
                "--f-stop",
                "5.6",
                "--focus",
                "290",
                "--depth",
                "980",
                "--format",
                "paper-30mm",
                "--plot",
                str(IMG / "psf_980.png"),
            ],
            check=True,
            env=env,
        )
        subprocess.run(
            [
                str(exe),
                "psf",
                "--focal-length",
                "55",
                "--f-stop",
                "5.6",
                "--focus",
                "290",
                "--depth",
                "300",
                "--format",
                "paper-30mm",
                "--plot",
                str(IMG / "psf_300.png"),
            ],
            check=True,
            env=env,
        )


if __name__ == "__main__":
    IMG.mkdir(parents=True, exist_ok=True)
    profiles()
    energy()
    tables()
    convergence()
    cli_plot()
