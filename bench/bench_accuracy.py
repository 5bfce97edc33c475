"""Accuracy of the default PSF bank, measured on the image: against a dense bank, and a lone highlight
against the exact table.

The focus processor interpolates linearly between PSF tables whose CoC radii are at most
``max_step_px`` (0.25 px) apart (P&C 1981 §3.2's two nearest tables; :mod:`cinelens.focus.depth_spacing`)
and integrates each radial table over pixels on annuli ``radial_step_px`` (1/32 px) wide
(:mod:`cinelens.focus.psf_models`). Both are discretisations; this topic measures what they cost on the
image, so that a faster approximation can later be held to the same figures.

1. **Image against the dense bank.** The default processor's output (modes ``layered`` and ``paper``)
   against the same processor with the dense bank :data:`DENSE`, every table convolved on the frame's
   own grid (``coarse=False``; every other setting equal: model, film, offsets, ``psf_floor``, energy
   tolerance, table cap): PSNR over the frame of linear RGB clipped to
   [0, 1] with peak 1, and the largest alpha difference (alpha is premultiplied coverage). Inputs: the
   paper-layout stand-in of ``bench_focus`` at 512² (f/5.6 focused at 290 mm, the largest blur of the
   paper's Table 1) and frame 1 of ``shots/highlights.usda`` traced at 512 px wide (1920 x 1080 as well
   with the environment variable ``BENCH_ACCURACY_HD=1``: its trace alone takes ~50 s on two cores).
   The dense bank's own error is checked against a bank 16 times as dense on the stand-in.
2. **An isolated highlight.** One point sample (weight 1, rgb 1, no footprint) at depths whose CoC radius
   is 10 ... 200 px, splatted with the default bank (:func:`cinelens.focus.splat.splat`), at sub-table
   positions t = 0.25, 0.5, 0.75 between the two nodes around each radius, against the exact table at its
   depth (:func:`cinelens.focus.psf_bank.psf_table` at the offset of the sample's lattice cell centre,
   where the splat puts it). The profile's rings are annuli about the sample, ``max(1, r / 10)`` px wide,
   out to the table's support (a pixel belongs to the ring of its centre's distance); for r <= 25 px, for
   each ring that holds more than 0.1 % of the energy, the relative error of its energy (1 % per ring).
   For r > 25 px, where the tables are spaced by a fraction of their radius
   (:mod:`cinelens.focus.depth_spacing`), what a viewer sees of a lone highlight: the largest error of
   its encircled energy over every radius (1 % of the total) and how much wider its rim (10-90 %) is
   than the exact table's (``max(2 px, r / 40)``).

No table is cached on disk (every bank is built with ``cache=False``). The figures are accuracy, not
time: they do not depend on the machine.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import torch

from cinelens.camera import Filmback, Lens
from cinelens.focus.depth_spacing import RELATIVE_STEP
from cinelens.focus.psf_bank import DEFAULT_RADIAL_STEP_PX

#: The default bank's spacing of neighbouring CoC radii, px (``build_psf_bank``'s ``max_step_px``).
DEFAULT_STEP_PX = 0.25
#: The dense bank: 4x the tables (radii 1/16 px apart) and annuli 4x finer (1/128 px). Linear
#: interpolation between tables errs by O(step^2) (the tables vary smoothly with the radius: the rim is
#: softened by diffraction and the pixel integration), measured here: halving the step at r = 10 px cuts
#: the worst ring error 3.5x, and the stand-in's image error falls 24 dB from the dense to the 16x bank.
#: So the dense bank carries ~1/16 of the default's error; the finer annuli take the quadrature's share
#: out as well (~30 dB below the interpolation's on the stand-in).
DENSE = {
    "max_step_px": DEFAULT_STEP_PX / 4,
    "relative_step": RELATIVE_STEP / 4,
    "radial_step_px": DEFAULT_RADIAL_STEP_PX / 4,
}
#: A check on the dense bank itself: 16x the tables, annuli 16x finer.
DENSER = {
    "max_step_px": DEFAULT_STEP_PX / 16,
    "relative_step": RELATIVE_STEP / 16,
    "radial_step_px": DEFAULT_RADIAL_STEP_PX / 16,
}
#: The acceptance figures.
PSNR_TARGET_DB = 50.0
RING_TARGET_PCT = 1.0
#: Rings holding at most this fraction of the energy are not scored.
RING_MIN_SHARE = 1e-3
#: The isolated highlight's camera: 50 mm f/2 focused at 400 mm on a 36 x 24 mm gate at 3840 x 2560
#: (9.375 µm pixels): CoC radii up to 167 px behind the focus plane and any radius in front of it.
HIGHLIGHT_LENS = Lens(50.0, 2.0, 400.0)
HIGHLIGHT_FILMBACK = Filmback(36.0, 24.0, 3840, 2560)


def psnr_db(a: torch.Tensor, b: torch.Tensor) -> float:
    """PSNR of the RGB of two (1, 4, H, W) images, linear values clipped to [0, 1], peak 1, dB."""
    x = a[:, :3].double().clamp(0.0, 1.0)
    y = b[:, :3].double().clamp(0.0, 1.0)
    mse = float(((x - y) ** 2).mean())
    return math.inf if mse == 0 else 10.0 * math.log10(1.0 / mse)


def _builder(**kw):
    """A ``bank_builder`` for :class:`FocusProcessor`: the processor's own bank (its model, film,
    offsets and PSF options), with ``kw`` on top and no disk cache."""
    from cinelens.focus.processor import build_bank

    def build(lens, filmback, dmin, dmax, opts, device):
        return build_bank(lens, filmback, dmin, dmax, opts, device, cache=False, **kw)

    return build


def _image_figures(report, label: str, samples, camera, *, options=None, hdr: bool = False) -> None:
    """Default against dense bank for one frame, modes layered and paper: one PSNR figure each."""
    from dataclasses import replace

    from cinelens.focus import FocusOptions, FocusProcessor

    base = options or FocusOptions()
    for mode in ("layered", "paper"):
        opts = replace(base, mode=mode)
        ref = FocusProcessor(opts, bank_builder=_builder())(samples, camera)
        exact = replace(opts, coarse=False)  # every table on the frame's own grid
        dense = FocusProcessor(exact, bank_builder=_builder(**DENSE))(samples, camera)
        a, b = ref.image, dense.image
        d_alpha = float((a[:, 3] - b[:, 3]).abs().max())
        d_rgb = float((a[:, :3] - b[:, :3]).abs().max())
        note = (
            f"alpha max error {d_alpha:.2g}; RGB max error {d_rgb:.2g} (unclipped); "
            f"{len(ref.bank.tables)} vs {len(dense.bank.tables)} tables"
        )
        if hdr:
            peak = float(b[:, :3].abs().max())
            mse = float(((a[:, :3].double() - b[:, :3].double()) ** 2).mean())
            note += (
                f"; unclipped PSNR at the frame's peak {peak:.3g}: {10 * math.log10(peak**2 / mse):.1f} dB"
            )
        report.add(
            f"{label}, mode {mode}: PSNR default vs dense bank",
            psnr_db(a, b),
            "dB",
            target=PSNR_TARGET_DB,
            better="higher",
            note=note,
        )


def _standin(report, quick: bool) -> None:
    from bench.bench_focus import paper_camera, paper_standin
    from cinelens.focus import FocusOptions, FocusProcessor

    res = 128 if quick else 512
    buf = paper_standin(res)
    cam = paper_camera(res)
    _image_figures(report, f"paper stand-in {res}² f/5.6 @ 290 mm", buf, cam)
    if quick:
        return
    # the dense bank's own error: default and dense against a bank 16x as dense (mode paper)
    opts = FocusOptions(mode="paper")
    ims = {
        name: FocusProcessor(opts, bank_builder=_builder(**kw))(buf, cam).image
        for name, kw in (("default", {}), ("dense", DENSE), ("denser", DENSER))
    }
    to_16x = psnr_db(ims["default"], ims["denser"])
    to_dense = psnr_db(ims["default"], ims["dense"])
    report.add(
        f"paper stand-in {res}², mode paper: PSNR dense vs 16x bank",
        psnr_db(ims["dense"], ims["denser"]),
        "dB",
        note=f"the reference's own error; default vs 16x bank {to_16x:.1f} dB (vs dense {to_dense:.1f} dB)",
    )


def _wide_open(report, quick: bool) -> None:
    """The paper scene wide open at 1920 x 1080 (55 mm f/2 focused at 290 mm: CoC radii up to ~100 px,
    the tables above 25 px spaced by 1.5 % of their radius, those above 70 px convolved on coarser grids)
    against the dense bank on the frame's own grid."""
    if quick:
        return
    from bench.bench_production import _case

    samples, cam = _case(1920, 1080, f_number=2.0)
    _image_figures(report, "paper scene 1920x1080 f/2 @ 290 mm (CoC radius up to ~100 px)", samples, cam)


def traced_shot_frame(name: str, time_code: float, width: int):
    """A frame of ``shots/<name>.usda`` at ``width`` px wide: (frame, its traced samples, the focus
    options as keywords) as the renderer makes them (its overscan, the shot's film, PSF model and
    wavelength, its layers)."""
    from cinelens.render import load_shot
    from cinelens.render.frame import overscan_px
    from cinelens.trace import Tracer, resize_frame

    shot = load_shot(Path(__file__).resolve().parent.parent / "shots" / f"{name}.usda")
    frame = shot.frame(float(time_code))
    fb = frame.camera.filmback
    frame = resize_frame(frame, width, max(1, round(width * fb.height_px / fb.width_px)))
    s = frame.settings
    opts = dict(film=s.film, psf=s.psf_model, psf_options={"wavelength_nm": float(s.wavelength_nm)})
    n_layers = {"layers": int(s.layers)} if s.layers else {}
    traced = Tracer(frame, overscan_px=overscan_px(frame, s.film, "cpu"), film=s.film, **n_layers).run()
    return frame, traced.samples, opts


def _highlights_frame(width: int):
    """Frame 1 of highlights.usda at ``width`` px wide: (frame, its traced samples, focus options)."""
    from cinelens.focus import FocusOptions

    frame, samples, opts = traced_shot_frame("highlights", 1.0, width)
    return frame, samples, FocusOptions(**opts)


def _highlights(report, quick: bool) -> None:
    widths = [128] if quick else [512]
    if not quick and os.environ.get("BENCH_ACCURACY_HD") == "1":
        widths.append(1920)
    for w in widths:
        try:
            frame, samples, opts = _highlights_frame(w)
        except Exception as e:  # the shot reader or tracer not available: say so rather than fail the topic
            report.add(f"highlights.usda frame 1 at {w} px", "n/a", note=f"could not trace the shot: {e}")
            continue
        cam = frame.camera
        fb = cam.filmback
        r = cam.lens.coc_radius_px(samples.depth.double(), fb, opts.film)
        label = f"highlights.usda frame 1 {fb.width_px}x{fb.height_px} (CoC <= {float(r.max()):.2f} px)"
        _image_figures(report, label, samples, cam, options=opts, hdr=True)


def ring_energies(image: np.ndarray, cx: float, cy: float, width_px: float) -> np.ndarray:
    """Energy per annulus about ``(cx, cy)`` (px, raster coordinates), annuli ``width_px`` wide.

    ``image`` (H, W); a pixel counts whole in the annulus of its centre's distance. Returns (n,).
    """
    h, w = image.shape
    yy, xx = np.mgrid[0:h, 0:w]
    ring = (np.hypot(xx + 0.5 - cx, yy + 0.5 - cy) // width_px).astype(np.int64)
    return np.bincount(ring.ravel(), image.ravel(), int(ring.max()) + 1)


#: Radial bins of the encircled-energy and rim figures, px.
PROFILE_BIN_PX = 0.5
#: The decision for CoCs over 25 px: the encircled energy within 1 % of the total at every radius, and
#: the rim (10-90 %) no wider than max(2 px, r / 40). The exact Lommel table's own rim measures 3-4.5 px
#: this way at 50-100 px (the pattern's Fresnel ripples inside the rim, and pixel integration), so the
#: figure is the splat's widening of the rim over the exact table's.
EE_TARGET_PCT = 1.0


def rim_target_px(radius_px: float) -> float:
    return max(2.0, radius_px / 40.0)


def _profile(image: np.ndarray, cx: float, cy: float):
    """Energy and mean intensity per :data:`PROFILE_BIN_PX` ring about ``(cx, cy)``: ``(energy (n,),
    mean (n,))`` (a pixel counts whole in the ring of its centre's distance)."""
    h, w = image.shape
    yy, xx = np.mgrid[0:h, 0:w]
    ring = (np.hypot(xx + 0.5 - cx, yy + 0.5 - cy) // PROFILE_BIN_PX).astype(np.int64)
    n = int(ring.max()) + 1
    energy = np.bincount(ring.ravel(), image.ravel(), n)
    count = np.bincount(ring.ravel(), minlength=n)
    return energy, np.where(count > 0, energy / np.maximum(count, 1), 0.0)


def encircled_energy_error(image: np.ndarray, exact: np.ndarray, cx: float, cy: float) -> float:
    """Largest difference of the two images' encircled energies about ``(cx, cy)`` over every radius, as a
    fraction of the exact image's total."""
    a, _ = _profile(image, cx, cy)
    b, _ = _profile(exact, cx, cy)
    n = max(a.size, b.size)
    a, b = np.pad(a, (0, n - a.size)), np.pad(b, (0, n - b.size))
    return float(np.abs(np.cumsum(a) - np.cumsum(b)).max() / b.sum())


def rim_width(image: np.ndarray, cx: float, cy: float, radius_px: float) -> float:
    """The 10-90 % width of a disc's rim, px: from the last radius whose ring's mean intensity is at least
    90 % of the disc's (the mean over 0.3-0.7 of its radius) to the first beyond it under 10 %."""
    _, mean = _profile(image, cx, cy)
    rho = (np.arange(mean.size) + 0.5) * PROFILE_BIN_PX
    inner = (rho > 0.3 * radius_px) & (rho < 0.7 * radius_px)
    level = float(mean[inner].mean())
    above = np.flatnonzero(mean >= 0.9 * level)
    r90 = rho[above[-1]]
    below = np.flatnonzero((mean <= 0.1 * level) & (rho > r90))
    r10 = rho[below[0]] if below.size else rho[-1]
    return float(r10 - r90)


def _depth_of_radius(lens: Lens, filmback: Filmback, r_px: float, film: str) -> float:
    """The depth in front of the focus plane whose CoC radius is ``r_px`` (the radius is linear in 1/z,
    eq. (8))."""
    U = lens.focus_distance_mm
    z1 = 0.5 * U
    k = float(lens.coc_radius_px(z1, filmback, film)) / (1.0 / z1 - 1.0 / U)
    return 1.0 / (1.0 / U + r_px / k)


def _floored(t: np.ndarray, floor: float) -> np.ndarray:
    """``t`` with entries below ``floor x peak`` dropped and rescaled to its sum (as the splat's tables,
    :func:`cinelens.focus.splat.prepare_tables`)."""
    kept = np.where(t >= floor * t.max(), t, 0.0)
    return kept * (t.sum() / kept.sum())


def isolated_highlight(
    radius_px: float, ts, ring_px: float | None = None, *, max_step_px=DEFAULT_STEP_PX, relative_step=None
):
    """A lone sample at CoC radius ~``radius_px`` splatted with a default bank, against the exact table.

    The bank covers the radii ``radius_px ± 2.5`` steps in front of the focus plane (five intervals of
    the bank's spacing there, ``radius_px`` near the middle one's centre; ``relative_step`` None: the
    default bank's); a sample is placed at each sub-table position ``t`` of that interval (its depth
    ``(1 - t) z_k + t z_k+1``), at the centre of lattice cell (0, 1) of its pixel (x offset 0.25, y offset
    0.75 px).

    Returns a list of dicts per ``t``: ``radius_px`` (the sample's), ``width_px`` (the rings'), ``rel`` (per
    scored ring: |splat - exact| / exact, exact without the floor), ``rel_floored`` (against the exact
    table with the splat's floor), ``share`` (the rings' exact energy fractions), ``ring`` (their indices),
    ``abs_total`` (largest |splat - exact| over all rings / total), ``ee`` (largest |encircled energy
    of the splat - of the exact table| over every radius, / total), ``rim`` and ``rim_exact`` (the
    rims' 10-90 % widths, px: :func:`rim_width`).
    """
    from cinelens.focus import build_psf_bank
    from cinelens.focus.depth_spacing import RELATIVE_STEP, step_at
    from cinelens.focus.psf_bank import psf_table
    from cinelens.focus.tables import PSF_FLOOR
    from tests._splat_util import splat_arrays

    lens, fb, film = HIGHLIGHT_LENS, HIGHLIGHT_FILMBACK, "fixed-fov"
    rel = RELATIVE_STEP if relative_step is None else relative_step
    half = 2.5 * step_at(radius_px, max_step_px, rel)
    z_lo = _depth_of_radius(lens, fb, radius_px + half, film)
    z_hi = _depth_of_radius(lens, fb, radius_px - half, film)
    bank = build_psf_bank(
        lens, fb, z_lo, z_hi, film=film, max_step_px=max_step_px, relative_step=rel, cache=False
    )
    d = bank.depths_mm.double().numpy()
    rad = bank.coc_radius_px.double().numpy()
    k = next(i for i in range(len(d) - 1) if min(rad[i], rad[i + 1]) <= radius_px <= max(rad[i], rad[i + 1]))
    width = ring_px if ring_px is not None else max(1.0, radius_px / 10.0)
    ox, oy = float(bank.offsets[0]), float(bank.offsets[-1])
    out = []
    for t in ts:
        z = (1.0 - t) * d[k] + t * d[k + 1]
        exact = psf_table(lens, fb, z, offset=(ox, oy), film=film)[0]  # (S, S), the sample's pixel central
        h = exact.shape[-1] // 2
        size = max(2 * h + 1, max(bank.sizes)) + 2  # every table's reach, one px of margin
        c = size // 2  # the sample's pixel
        x = torch.tensor([c + ox], dtype=torch.float64)
        y = torch.tensor([c + oy], dtype=torch.float64)
        acc = splat_arrays(
            x,
            y,
            torch.ones(1, 3),
            torch.tensor([z], dtype=torch.float64),
            torch.ones(1),
            bank,
            size,
            size,
            footprint=torch.zeros(1, 4),
        )
        img = acc[4, 0].double().numpy()  # the coverage: weight 1 x the splatted table
        e_img = ring_energies(img, c + ox, c + oy, width)
        full = np.zeros((size, size))
        full[c - h : c + h + 1, c - h : c + h + 1] = exact
        full_exact = full.copy()
        e_ex = ring_energies(full, c + ox, c + oy, width)
        full[c - h : c + h + 1, c - h : c + h + 1] = _floored(exact, PSF_FLOOR)
        e_fl = ring_energies(full, c + ox, c + oy, width)
        n = max(e_img.size, e_ex.size)
        e_img, e_ex, e_fl = (np.pad(e, (0, n - e.size)) for e in (e_img, e_ex, e_fl))
        scored = e_ex > RING_MIN_SHARE * e_ex.sum()
        out.append(
            {
                "t": t,
                "radius_px": float(lens.coc_radius_px(z, fb, film)),
                "width_px": width,
                "rel": np.abs(e_img - e_ex)[scored] / e_ex[scored],
                "rel_floored": np.abs(e_img - e_fl)[scored] / e_fl[scored],
                "share": e_ex[scored] / e_ex.sum(),
                "ring": np.flatnonzero(scored),
                "abs_total": float(np.abs(e_img - e_ex).max() / e_ex.sum()),
                "tables": len(bank.tables),
                "ee": encircled_energy_error(img, full_exact, c + ox, c + oy),
                "rim": rim_width(img, c + ox, c + oy, radius_px),
                "rim_exact": rim_width(full_exact, c + ox, c + oy, radius_px),
            }
        )
    return out


def _ring_figure(report, radius: float, ts, ring_px=None, max_step_px=DEFAULT_STEP_PX, target=True) -> None:
    res = isolated_highlight(radius, ts, ring_px, max_step_px=max_step_px)
    worst = max(res, key=lambda r: r["rel"].max())
    i = int(np.argmax(worst["rel"]))
    w = worst["width_px"]
    ring = int(worst["ring"][i])
    bank = "" if max_step_px == DEFAULT_STEP_PX else f", bank {max_step_px:g} px steps"
    floored = 100 * max(float(r["rel_floored"].max()) for r in res)
    of_total = 100 * max(r["abs_total"] for r in res)
    report.add(
        f"isolated highlight r = {radius:g} px, {w:g} px rings{bank}: worst ring energy error",
        100.0 * float(worst["rel"][i]),
        "%",
        target=RING_TARGET_PCT if target else None,
        note=f"ring {ring * w:g}-{(ring + 1) * w:g} px ({100 * worst['share'][i]:.2g} % of the energy) "
        f"at t = {worst['t']:g} (r = {worst['radius_px']:.3f} px); against the exact table with the "
        f"splat's floor {floored:.3g} %; worst ring error / total energy {of_total:.2g} %; t = "
        + ", ".join(f"{r['t']:g}" for r in res),
    )


def _disc_figures(report, radius: float, ts) -> None:
    """For a CoC over 25 px: the worst encircled-energy error and rim width over ``ts``."""
    res = isolated_highlight(radius, ts)
    ee = max(res, key=lambda r: r["ee"])
    rim = max(res, key=lambda r: r["rim"])
    report.add(
        f"isolated highlight r = {radius:g} px: worst encircled-energy error",
        100.0 * ee["ee"],
        "%",
        target=EE_TARGET_PCT,
        note=f"at t = {ee['t']:g}; {res[0]['tables']} tables over +-2.5 steps; "
        f"ring figure {100 * max(float(r['rel'].max()) for r in res):.2g} % (scored for r <= 25 px only)",
    )
    rim = max(res, key=lambda r: r["rim"] - r["rim_exact"])
    report.add(
        f"isolated highlight r = {radius:g} px: rim 10-90 % widening over the exact table",
        rim["rim"] - rim["rim_exact"],
        "px",
        target=rim_target_px(radius),
        note=f"at t = {rim['t']:g}: {rim['rim']:.2f} px against the exact table's own {rim['rim_exact']:.2f} "
        f"px (its Fresnel ripples and the pixels; {PROFILE_BIN_PX:g} px rings); target max(2, r / 40)",
    )


def _isolated(report, quick: bool) -> None:
    ts = (0.5,) if quick else (0.25, 0.5, 0.75)
    for radius in (10,) if quick else (10, 25):
        _ring_figure(report, radius, ts)
    for radius in (50,) if quick else (50, 100, 200):
        _disc_figures(report, radius, ts)
    if quick:
        return
    # r = 10 px: wider rings, and what spacing of the tables meets the target with 1 px rings
    _ring_figure(report, 10, ts, ring_px=2.0, target=False)
    _ring_figure(report, 10, ts, max_step_px=DEFAULT_STEP_PX / 2)


def run(report) -> None:
    if str(report.device) != "cpu":
        print("  (accuracy figures do not depend on the device; run on cpu)")
    _standin(report, report.quick)
    _wide_open(report, report.quick)
    _highlights(report, report.quick)
    _isolated(report, report.quick)
