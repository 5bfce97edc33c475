"""Validate the focus processor against distribution ray tracing (docs/validation.md).

Ground truth: a small brute-force thin-lens ray tracer of an analytic scene (this file): for every pixel,
``spp`` rays from uniformly distributed points on the lens disk through the plane in focus, each with a
jittered position inside the pixel; the surfaces are unlit (their colour is their radiance, the same from
every point of the lens), so the only difference from a pinhole image is the lens. The focus processor
gets pinhole samples of the same scene (4 x 4 per pixel plus an overscan margin as wide as the largest
CoC) from the same intersection code, and each compositing mode and film convention is scored by PSNR.

Optional cross-check of the ground truth with Mitsuba 3 (``thinlens`` sensor, emissive shapes), when a
Python with ``mitsuba`` is given: ``--mitsuba-python /path/to/python`` (never a dependency of cinelens).

Usage: ``python docs/validation.py [--res 192] [--spp 256] [--out docs/validation]``
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

F_MM, N_STOP, GATE_MM = 50.0, 2.8, 24.0
#: The scene, camera space (x right, y up, +z the viewing direction, depth = z), mm.
SPHERES = [  # centre, radius, colour A, colour B (stripes)
    ((45.0, -25.0, 350.0), 22.0, (0.9, 0.25, 0.1), (1.0, 0.9, 0.2)),
    ((-40.0, 12.0, 600.0), 70.0, (0.15, 0.6, 0.2), (0.9, 0.95, 0.9)),
]
PLANE_Z = 1500.0
PLANE_COLOURS = ((0.1, 0.2, 0.6), (0.8, 0.85, 0.95))
FOCUS_MM = (350.0, 600.0, 1500.0)


def shade_and_depth(o: torch.Tensor, d: torch.Tensor, textured: bool = True):
    """First hit of rays (N, 3) with the scene: colour (N, 3) and depth z (N,), float64."""
    n = o.shape[0]
    t_best = torch.full((n,), math.inf, dtype=torch.float64)
    colour = torch.zeros(n, 3, dtype=torch.float64)
    tp = (PLANE_Z - o[:, 2]) / d[:, 2]
    hit = tp > 0
    t_best = torch.where(hit, tp, t_best)
    p = o + tp[:, None] * d
    chk = ((torch.floor(p[:, 0] / 60.0) + torch.floor(p[:, 1] / 60.0)) % 2) if textured else torch.zeros(n)
    ca, cb = (torch.tensor(c, dtype=torch.float64) for c in PLANE_COLOURS)
    colour = torch.where(hit[:, None], ca + (cb - ca) * chk[:, None].double(), colour)
    for c, r, col_a, col_b in SPHERES:
        c = torch.tensor(c, dtype=torch.float64)
        oc = o - c
        b = (oc * d).sum(-1)
        disc = b * b - ((oc * oc).sum(-1) - r * r)
        ok = disc > 0
        t = -b - torch.sqrt(disc.clamp(min=0))
        ok &= (t > 0) & (t < t_best)
        t_best = torch.where(ok, t, t_best)
        q = o + t[:, None] * d - c
        stripe = (
            ((torch.floor((q[:, 1] + r) / (r / 4))) % 2) if textured else torch.zeros(n, dtype=torch.float64)
        )
        ca, cb = torch.tensor(col_a, dtype=torch.float64), torch.tensor(col_b, dtype=torch.float64)
        colour = torch.where(ok[:, None], ca + (cb - ca) * stripe[:, None], colour)
    depth = o[:, 2] + t_best * d[:, 2]
    return colour, depth


def film_to_dir(x_px, y_px, res, proj_mm):
    """Pinhole direction through raster (x, y) with the film at ``proj_mm`` behind the lens."""
    X = (x_px / res - 0.5) * GATE_MM
    Y = (0.5 - y_px / res) * GATE_MM
    return torch.stack([X, Y, torch.full_like(X, proj_mm)], -1)


def ground_truth(res: int, focus_mm: float, film: str, spp: int, seed: int = 0, textured=True) -> np.ndarray:
    """Thin-lens distribution ray tracing: (res, res, 3) float64, the mean of ``spp`` rays per pixel."""
    g = torch.Generator().manual_seed(seed)
    V = F_MM * focus_mm / (focus_mm - F_MM)  # P&C 1981, eq. (1)
    proj = F_MM if film == "fixed-fov" else V  # where the film sits
    R = F_MM / N_STOP / 2
    out = torch.zeros(res * res, 3, dtype=torch.float64)
    ys, xs = torch.meshgrid(
        torch.arange(res, dtype=torch.float64), torch.arange(res, dtype=torch.float64), indexing="ij"
    )
    xs, ys = xs.flatten(), ys.flatten()
    side = int(round(math.sqrt(spp)))
    for k in range(spp):  # stratified lens samples (side x side cells), jittered pixel positions
        a, b = divmod(k, side)
        u1 = (a + torch.rand(res * res, generator=g, dtype=torch.float64)) / side
        u2 = (b + torch.rand(res * res, generator=g, dtype=torch.float64)) / side
        jx = torch.rand(res * res, generator=g, dtype=torch.float64)
        jy = torch.rand(res * res, generator=g, dtype=torch.float64)
        d0 = film_to_dir(xs + jx, ys + jy, res, proj)
        P = d0 * (focus_mm / proj)  # the point of the plane in focus this film point sees
        rr, ph = R * torch.sqrt(u1), 2 * math.pi * u2
        L = torch.stack([rr * torch.cos(ph), rr * torch.sin(ph), torch.zeros_like(rr)], -1)
        d = P - L
        d = d / torch.linalg.norm(d, dim=-1, keepdim=True)
        c, _ = shade_and_depth(L, d, textured)
        out += c
    return (out / spp).reshape(res, res, 3).numpy()


def pinhole_samples(res: int, margin_px: int, textured=True, per_px: int = 4):
    """``per_px`` x ``per_px`` pinhole samples per pixel over the frame plus a margin, as a SampleBuffer."""
    from cinelens.samples.buffer import SampleBuffer

    step = 1.0 / per_px
    s = torch.arange(-margin_px, res + margin_px, step, dtype=torch.float64) + step / 2
    Y, X = torch.meshgrid(s, s, indexing="ij")
    X, Y = X.flatten(), Y.flatten()
    d = film_to_dir(X, Y, res, F_MM)
    d = d / torch.linalg.norm(d, dim=-1, keepdim=True)
    c, z = shade_and_depth(torch.zeros_like(d), d, textured)
    return SampleBuffer(
        torch.stack([X, Y], 1).float(),
        c.float(),
        z.float(),
        torch.zeros(len(X), dtype=torch.int32),
        res,
        res,
        weight=torch.full((len(X),), step * step),
    )


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((np.clip(a, 0, 1) - np.clip(b, 0, 1)) ** 2))
    return 10 * math.log10(1.0 / max(mse, 1e-12))


VARIANTS = {  # name -> FocusOptions fields
    "paper, 1/z²": dict(mode="paper", depth_attenuation=True),
    "paper, no 1/z²": dict(mode="paper", depth_attenuation=False),
    "paper, unnormalised": dict(mode="paper", depth_attenuation=False, normalise=False),
    "layered": dict(mode="layered"),
}


def mitsuba_render(python: str, res: int, focus_mm: float, spp: int, out: Path) -> np.ndarray | None:
    """The same (untextured) scene through Mitsuba 3's thinlens sensor, in a separate interpreter."""
    spheres = [{"c": list(c), "r": r, "col": list(ca)} for c, r, ca, _ in SPHERES]
    script = f"""
import mitsuba as mi, numpy as np
mi.set_variant('scalar_rgb')
T = mi.ScalarTransform4f
F, n, gate, U, res = {F_MM}, {N_STOP}, {GATE_MM}, {focus_mm}, {res}
fov = 2 * np.degrees(np.arctan(gate / 2 / F))
scene = {{'type': 'scene', 'integrator': {{'type': 'path', 'max_depth': 1}},
  'sensor': {{'type': 'thinlens', 'fov': fov, 'fov_axis': 'x', 'aperture_radius': F / n / 2,
    'focus_distance': U, 'near_clip': 1.0, 'far_clip': 1e5,
    'to_world': T().look_at(origin=[0, 0, 0], target=[0, 0, 1], up=[0, 1, 0]),
    'sampler': {{'type': 'stratified', 'sample_count': {spp}}},
    'film': {{'type': 'hdrfilm', 'width': res, 'height': res, 'rfilter': {{'type': 'box'}},
              'pixel_format': 'rgb'}}}},
  'plane': {{'type': 'rectangle',
    'to_world': T().translate([0, 0, {PLANE_Z}]).scale(1e5).rotate([1, 0, 0], 180),
    'emitter': {{'type': 'area', 'radiance': {{'type': 'rgb', 'value': {list(PLANE_COLOURS[0])}}}}},
    'bsdf': {{'type': 'diffuse', 'reflectance': {{'type': 'rgb', 'value': [0, 0, 0]}}}}}}}}
for k, s in enumerate({spheres}):
    scene['s%d' % k] = {{'type': 'sphere', 'center': s['c'], 'radius': s['r'],
        'emitter': {{'type': 'area', 'radiance': {{'type': 'rgb', 'value': s['col']}}}},
        'bsdf': {{'type': 'diffuse', 'reflectance': {{'type': 'rgb', 'value': [0, 0, 0]}}}}}}
img = np.array(mi.render(mi.load_dict(scene)))[..., :3]
np.save({str(out)!r}, img)
"""
    p = subprocess.run([python, "-c", script], capture_output=True, text=True, timeout=1800)
    if p.returncode != 0:
        print("mitsuba failed:", p.stderr[-2000:])
        return None
    img = np.load(out)
    out.unlink()
    return img


def _sheets(images: dict, out: Path) -> None:
    """One labelled sheet per film convention: rows = focus distances, columns = truth and variants."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cinelens.image import to_display

    cols = ["ground truth", *VARIANTS]
    for film in ("fixed-fov", "paper"):
        fig, axes = plt.subplots(len(FOCUS_MM), len(cols), figsize=(2.6 * len(cols), 2.75 * len(FOCUS_MM)))
        for r, U in enumerate(FOCUS_MM):
            gt = images[(film, U, "ground truth")]
            for c, name in enumerate(cols):
                img = images[(film, U, name)]
                ax = axes[r, c]
                ax.imshow(to_display(img))
                label = name if name == "ground truth" else f"{name}: {psnr(img, gt):.1f} dB"
                ax.set_title(f"{label}\nfocus {U:g} mm", fontsize=8)
                ax.set_xticks([])
                ax.set_yticks([])
        fig.suptitle(
            f"film {film}: distribution ray tracing vs the focus processor (f/{N_STOP:g}, {F_MM:g} mm)",
            fontsize=10,
        )
        fig.savefig(out / f"validation_{film}.png", dpi=90, bbox_inches="tight")
        plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=192)
    ap.add_argument("--spp", type=int, default=256)
    ap.add_argument("--out", default=str(ROOT / "docs" / "validation"))
    ap.add_argument("--mitsuba-python", default=None)
    args = ap.parse_args()
    from cinelens.camera import Camera, Filmback, Lens
    from cinelens.focus import FocusProcessor
    from cinelens.image import write_png
    from cinelens.optics import coc_diameter

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    res = args.res
    pitch = GATE_MM / res
    rows = []
    images = {}
    t_all = time.time()
    for film in ("fixed-fov", "paper"):
        for U in FOCUS_MM:
            t0 = time.time()
            gt = ground_truth(res, U, film, args.spp)
            t_gt = time.time() - t0
            m = (F_MM * U / (U - F_MM)) / F_MM if film == "paper" else 1.0
            cmax = max(coc_diameter(z, U, F_MM, N_STOP, film=film) for z in (300.0, PLANE_Z)) / pitch
            margin = int(math.ceil(cmax / 2 + 2))
            buf = pinhole_samples(res, margin)
            cam = Camera(Lens(F_MM, N_STOP, U), Filmback(GATE_MM, GATE_MM, res, res))
            pin = pinhole_samples(res, 0)
            pin_img = (
                pin.rgb.reshape(4 * res, 4 * res, 3).numpy().reshape(res, 4, res, 4, 3).mean(axis=(1, 3))
            )
            row = {
                "film": film,
                "focus_mm": U,
                "pinhole": psnr(pin_img, gt) if m == 1 else None,
                "gt_seconds": t_gt,
            }
            images[(film, U, "ground truth")] = gt
            for name, kw in VARIANTS.items():
                t1 = time.time()
                res_img = FocusProcessor(film=film, **kw)(buf, cam)
                img = res_img.rgb[0].permute(1, 2, 0).numpy().astype(np.float64)
                row[name] = psnr(img, gt)
                row[name + " s"] = time.time() - t1
                images[(film, U, name)] = img
            rows.append(row)
            print(json.dumps(row), flush=True)
    _sheets(images, out)
    result = {"res": res, "spp": args.spp, "rows": rows, "seconds": time.time() - t_all}
    if args.mitsuba_python:
        mts = {}
        for U in FOCUS_MM:
            mine = ground_truth(res, U, "fixed-fov", args.spp, textured=False)
            t0 = time.time()
            img = mitsuba_render(args.mitsuba_python, res, U, args.spp, out / f"mitsuba_{int(U)}.npy")
            if img is None:
                break
            flips = {"none": img, "x": img[:, ::-1], "y": img[::-1], "xy": img[::-1, ::-1]}
            best = max(flips, key=lambda k: psnr(flips[k], mine))
            mts[str(U)] = {
                "psnr_vs_own_gt": psnr(flips[best], mine),
                "flip": best,
                "seconds": time.time() - t0,
            }
            write_png(out / f"mitsuba_{int(U)}.png", flips[best])
            write_png(out / f"own_untextured_{int(U)}.png", mine)
            print("mitsuba", U, mts[str(U)], flush=True)
        result["mitsuba"] = mts
    elif (out / "results.json").is_file():  # keep an earlier Mitsuba cross-check
        old = json.loads((out / "results.json").read_text())
        if "mitsuba" in old:
            result["mitsuba"] = old["mitsuba"]
    (out / "results.json").write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
