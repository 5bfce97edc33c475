"""Figures of docs/filters.md: blade spikes, star kernels, polygon bokeh.

Run: ``python docs/filters_figures.py``.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from cinelens.camera.lens import ApertureShape  # noqa: E402
from cinelens.filters import diffraction_kernel, star_kernel  # noqa: E402
from cinelens.optics.aperture import coc_kernel  # noqa: E402

OUT = Path(__file__).resolve().parent / "img"


def _log_rgb(k: np.ndarray, decades: float = 5.0) -> np.ndarray:
    """(3, S, S) kernel -> (S, S, 3) display image, log scale over ``decades`` below the peak."""
    k = np.moveaxis(k, 0, -1) / k.max()
    return np.clip(1.0 + np.log10(np.maximum(k, 1e-30)) / decades, 0.0, 1.0)


def main() -> None:
    OUT.mkdir(exist_ok=True)
    irises = [
        ("circle", ApertureShape()),
        ("5 blades", ApertureShape(5, 90.0)),
        ("6 blades", ApertureShape(6)),
        ("7 blades", ApertureShape(7, 90.0)),
        ("8 blades", ApertureShape(8)),
        ("6 blades, curvature 0.6", ApertureShape(6, 0.0, 0.6)),
    ]
    fig, ax = plt.subplots(1, len(irises), figsize=(3 * len(irises), 3.3))
    for a, (name, ap) in zip(ax, irises, strict=True):
        k = diffraction_kernel(ap, size=161, scale_px=3.0).numpy()
        a.imshow(_log_rgb(k))
        a.set_title(name)
        a.axis("off")
    fig.suptitle(
        "Fraunhofer PSF |FFT(pupil)|², 380-780 nm, log scale (5 decades): n spikes for even n, 2n for odd n"
    )
    fig.tight_layout()
    fig.savefig(OUT / "filters_spikes.png", dpi=80)
    plt.close(fig)

    fig, ax = plt.subplots(1, 3, figsize=(10, 3.6))
    for a, pts in zip(ax, (4, 6, 8), strict=True):
        k = star_kernel(pts, rotation_deg=10.0, length_px=60, spacing_px=3.0, strength=0.2).numpy()
        a.imshow(_log_rgb(k, 4.0))
        a.set_title(f"{pts}-point star (length 60 px, orders 3 px)")
        a.axis("off")
    fig.suptitle("Star-filter kernels: grating orders summed over the spectrum (red outermost), log scale")
    fig.tight_layout()
    fig.savefig(OUT / "filters_star.png", dpi=80)
    plt.close(fig)

    fig, ax = plt.subplots(1, 4, figsize=(12, 3.4))
    cases = [
        ("5 blades, vertex up: far point", ApertureShape(5, 90.0), False),
        ("the same iris: near point", ApertureShape(5, 90.0), True),
        ("6 blades, 15°", ApertureShape(6, 15.0), False),
        ("9 blades, curvature 0.5", ApertureShape(9, 0.0, 0.5), False),
    ]
    for a, (name, ap, near) in zip(ax, cases, strict=True):
        k = coc_kernel(ap, 20.0, size=51, near=near, dtype=torch.float64).numpy()
        a.imshow(k, cmap="gray")
        a.set_title(name, fontsize=10)
        a.axis("off")
    fig.suptitle('Geometric CoC of the iris (the "polygon" PSF model), radius 20 px, pixel-integrated')
    fig.tight_layout()
    fig.savefig(OUT / "filters_bokeh.png", dpi=80)
    plt.close(fig)


if __name__ == "__main__":
    main()
