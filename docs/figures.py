"""The paper's Figures 11-13 (P&C 1981, §4, Table 1) as one labelled contact sheet: ``make figures``.

The paper's scene (:func:`cinelens.trace.paper.paper_frame`: the cube at ~550 mm, the brown sphere at
~290 mm, the blue background at ~980 mm; 55 mm lens, 30 x 30 mm gate, 512 x 512) is traced once through a
pin-hole with an overscan margin as wide as the largest CoC, and the focus processor renders it at the
twelve settings of Table 1 (f/5.6, f/11, f/22 x focus 2000, 980, 550, 290 mm) as the paper did:
eq. (20)'s normalised sum with 1/z^2 (``mode="paper"``), the film at the focused image distance
(``film="paper"``, eq. (8)) without reframing (the paper's images keep their framing), Lommel tables,
the 2 x 2 sub-pixel evaluation of eq. (20). A second sheet shows the same settings in cinelens's default
(``mode="layered"``, ``film="fixed-fov"``).

Usage: ``python docs/figures.py [--res 512] [--out docs/figures] [--quick]``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

F_STOPS = (5.6, 11.0, 22.0)
FOCUS_MM = (2000.0, 980.0, 550.0, 290.0)


def trace_paper_samples(res: int, overscan_px: float):
    """Pin-hole samples of the paper's scene (the hidden-surface processor's output)."""
    from cinelens.trace import Tracer
    from cinelens.trace.paper import paper_frame

    frame = paper_frame(res, f_number=0.0, focus_mm=550.0)
    return Tracer(frame, overscan_px=overscan_px).run().samples, frame


def render_sheet(samples, frame, res: int, options: dict, title: str, path: Path, subpixel: int) -> list[str]:
    import dataclasses

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cinelens.camera import Lens
    from cinelens.focus import FocusProcessor
    from cinelens.image import to_display

    cam = frame.camera
    log = []
    fig, axes = plt.subplots(3, 5, figsize=(15, 9.6), gridspec_kw={"wspace": 0.04, "hspace": 0.16})
    pin = FocusProcessor(**options)(samples, dataclasses.replace(cam, lens=Lens(55.0, 0.0, 550.0)))
    axes[0, 0].imshow(to_display(pin.rgb[0].permute(1, 2, 0).numpy()))
    axes[0, 0].set_title("Fig. 10: pin-hole", fontsize=10)
    for r, n in enumerate(F_STOPS):
        for c, U in enumerate(FOCUS_MM):
            t0 = time.perf_counter()
            res_img = FocusProcessor(subpixel=subpixel, **options)(samples, cam, lens=Lens(55.0, n, U))
            dt = time.perf_counter() - t0
            ax = axes[r, c + 1]
            ax.imshow(to_display(res_img.rgb[0].permute(1, 2, 0).numpy()))
            ax.set_title(f"Fig. {11 + r}({'abcd'[c]}): f/{n:g}, focus {U:g} mm", fontsize=10)
            log.append(f"f/{n:g} focus {U:g} mm: {dt:.2f} s, {len(res_img.bank.tables)} tables")
            print(title, log[-1], flush=True)
    for ax in axes.flat:
        ax.set_xticks([])
        ax.set_yticks([])
    for ax in axes[1:, 0]:
        ax.axis("off")
    fig.suptitle(title, fontsize=12)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return log


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--out", default=str(ROOT / "docs" / "figures"))
    ap.add_argument("--quick", action="store_true", help="128 x 128, no sub-pixel evaluation (a smoke run)")
    args = ap.parse_args()
    res = 128 if args.quick else args.res
    out = Path(args.out)
    t0 = time.perf_counter()
    # Largest CoC radius over Table 1 (f/5.6, focus 2000 mm, sphere front at 270 mm), film at V_U, + 4 px.
    from cinelens.optics import coc_diameter

    c = coc_diameter(270.0, 2000.0, 55.0, 5.6, film="paper") / (30.0 / res)
    samples, frame = trace_paper_samples(res, overscan_px=c / 2 + 4)
    print(f"traced {len(samples)} samples in {time.perf_counter() - t0:.1f} s", flush=True)
    sub = 1 if args.quick else 2
    paper = dict(mode="paper", film="paper", breathing=False, depth_attenuation=True, psf="lommel")
    log = render_sheet(
        samples,
        frame,
        res,
        paper,
        "P&C 1981 Figures 11-13 by cinelens: mode paper (eq. 20 with 1/z²), film paper (eq. 8), "
        f"Lommel PSF, {sub}x{sub} sub-pixel eq. (20)",
        out / "figures_11_13_paper.png",
        sub,
    )
    log2 = render_sheet(
        samples,
        frame,
        res,
        dict(mode="layered", film="fixed-fov", psf="lommel"),
        "The same settings in cinelens's default: mode layered, film fixed-fov, Lommel PSF",
        out / "figures_11_13_layered.png",
        sub,
    )
    (out / "figures_log.txt").write_text(
        "\n".join(["paper mode:", *log, "layered mode:", *log2, f"total {time.perf_counter() - t0:.0f} s"])
        + "\n"
    )
    print(f"done in {time.perf_counter() - t0:.0f} s -> {out}")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
