"""Validate the focus processor against distribution ray tracing (docs/validation.md).

Ground truth: a small brute-force thin-lens ray tracer of an analytic scene (this file): for every pixel,
``spp`` rays from uniformly distributed points on the lens disk through the plane in focus, each with a
jittered position inside the pixel; the surfaces are unlit (their colour is their radiance, the same from
every point of the lens), so the only difference from a pinhole image is the lens. The focus processor
gets pinhole samples of the same scene (4 x 4 per pixel plus an overscan margin as wide as the largest
CoC) from the same intersection code, and each compositing mode and film convention is scored by PSNR over
the whole frame and over the edge band (:func:`edge_band`: the pixels within the setting's largest CoC
radius of a depth discontinuity of the pin-hole depth map), where the modes differ.

The focus processor's output is scored premultiplied by its alpha (what a compositor sees; this scene is
opaque, so the truth has alpha 1 everywhere) and, for comparison, straight (colour divided by alpha). The
script only uses options and result fields that every version of the processor has, so the same file
scores older checkouts too (``--out``/``--no-sheets`` keep their results apart); ``--gt-cache`` keeps the
ground truth on disk between such runs, and ``--tables BEFORE AFTER`` prints the comparison tables of two
results files.

The deep part (:func:`deep_part`, ``--part deep``) feeds the layered mode a flat RGBA + Z EXR of the pin-hole
image (through ``cinelens focus``'s file path) and pin-hole samples with 1, 2 and 4 layers (the surfaces
behind each first hit, :func:`surface_hits`), on the spheres scene and a textured-background one
(:data:`SCENES`), against a truth of ``--deep-spp`` rays per pixel; it writes ``results_deep.json``
(``--deep-tables`` prints its tables) and ``validation_deep_<scene>.png``.

Optional cross-check of the ground truth with Mitsuba 3 (``thinlens`` sensor, emissive shapes), when a
Python with ``mitsuba`` is given: ``--mitsuba-python /path/to/python`` (never a dependency of cinelens).

Usage: ``python docs/validation.py [--res 192] [--spp 256] [--out docs/validation] [--gt-cache FILE.npz]
[--no-sheets] [--part all|modes|deep] [--deep-spp 1024] [--deep-per-px 8]``; ``python docs/validation.py
--tables BEFORE.json AFTER.json``; ``python docs/validation.py --deep-tables RESULTS_DEEP.json``
"""

from __future__ import annotations

import argparse
import json
import math
import os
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
#: Surface ids of the pin-hole samples: the plane, then the spheres in the order of SPHERES.
PLANE_ID = 0
#: Neighbouring pixels of the pin-hole depth map whose depths differ by more than this fraction of the
#: larger are a depth discontinuity (an edge of the edge band, :func:`edge_band`).
EDGE_DEPTH_STEP = 0.02


#: The scenes. ``spheres`` (SPHERES's form), ``plane_z`` and ``plane``: the background's texture ("checker":
#: PLANE_COLOURS in 60 mm squares; "waves": smooth stripes a fill cannot guess, see :func:`_plane_colour`).
SCENES = {
    "spheres": dict(spheres=SPHERES, plane_z=PLANE_Z, plane="checker", focus=FOCUS_MM),
    # The deep comparison's textured scene: a background of fine smooth stripes (periods 5.8-8.5 px on the
    # film at 192 px; smooth, so 4 x 4 pin-hole samples resolve it where it is sharp) behind a striped
    # sphere at 500 mm and a small sphere at 380 mm whose silhouette overlaps the big one's (three surfaces
    # along some rays: the 4-layer input has up to 2 hidden samples there). Focused on the background
    # (blurred foreground over the texture) and on the big sphere (the reverse: the texture blurred
    # behind a sharp silhouette).
    "textured": dict(
        spheres=[
            ((18.0, -6.0, 500.0), 48.0, (0.85, 0.3, 0.15), (0.95, 0.85, 0.3)),
            ((-22.0, 20.0, 380.0), 16.0, (0.2, 0.35, 0.9), (0.75, 0.9, 1.0)),
        ],
        plane_z=PLANE_Z,
        plane="waves",
        focus=(500.0, 1500.0),
    ),
}
#: The "waves" background: per channel a sinusoid along x, y or the diagonal, period (mm on the plane).
WAVE_PERIODS_MM = (22.0, 26.0, 32.0)


def _plane_colour(p: torch.Tensor, plane: str, textured: bool) -> torch.Tensor:
    """The background's colour (N, 3) at its points ``p`` (N, 3), mm."""
    n = p.shape[0]
    if plane == "waves":
        if not textured:
            return torch.full((n, 3), 0.5, dtype=torch.float64)
        u = torch.stack([p[:, 0], p[:, 1], (p[:, 0] + p[:, 1]) / math.sqrt(2.0)], -1)
        per = torch.tensor(WAVE_PERIODS_MM, dtype=torch.float64)
        return 0.15 + 0.7 * (0.5 + 0.5 * torch.sin(2 * math.pi * u / per))
    chk = ((torch.floor(p[:, 0] / 60.0) + torch.floor(p[:, 1] / 60.0)) % 2) if textured else torch.zeros(n)
    ca, cb = (torch.tensor(c, dtype=torch.float64) for c in PLANE_COLOURS)
    return ca + (cb - ca) * chk[:, None].double()


def surface_hits(o: torch.Tensor, d: torch.Tensor, textured: bool = True, scene: str = "spheres"):
    """Every surface of ``SCENES[scene]`` along rays (N, 3) that a lens point can see, front to back:
    ``(t, colour, sid)``, the ray parameters (S, N) float64 (inf: no hit), colours (S, N, 3) float64 and
    surface ids (S, N) int32 (:data:`PLANE_ID` for the plane, ``1 + k`` for the k-th sphere), S the number
    of surfaces, sorted by t along the first axis.

    A sphere is seen at its entry point only (its far side faces away from every lens point outside it,
    as the tracer's continued rays skip a closed object's exit)."""
    sc = SCENES[scene]
    n = o.shape[0]
    ts, cols, ids = [], [], []
    tp = (sc["plane_z"] - o[:, 2]) / d[:, 2]
    ts.append(torch.where(tp > 0, tp, torch.full_like(tp, math.inf)))
    cols.append(_plane_colour(o + tp[:, None] * d, sc["plane"], textured))
    ids.append(torch.full((n,), PLANE_ID, dtype=torch.int32))
    for k, (c, r, col_a, col_b) in enumerate(sc["spheres"]):
        c = torch.tensor(c, dtype=torch.float64)
        oc = o - c
        b = (oc * d).sum(-1)
        disc = b * b - ((oc * oc).sum(-1) - r * r)
        t = -b - torch.sqrt(disc.clamp(min=0))
        ok = (disc > 0) & (t > 0)
        ts.append(torch.where(ok, t, torch.full_like(t, math.inf)))
        q = o + t[:, None] * d - c
        stripe = (
            ((torch.floor((q[:, 1] + r) / (r / 4))) % 2) if textured else torch.zeros(n, dtype=torch.float64)
        )
        ca, cb = torch.tensor(col_a, dtype=torch.float64), torch.tensor(col_b, dtype=torch.float64)
        cols.append(ca + (cb - ca) * stripe[:, None])
        ids.append(torch.full((n,), 1 + k, dtype=torch.int32))
    t = torch.stack(ts)  # (S, N)
    col = torch.stack(cols)  # (S, N, 3)
    sid = torch.stack(ids)  # (S, N)
    t, order = torch.sort(t, dim=0, stable=True)
    col = torch.gather(col, 0, order[..., None].expand(-1, -1, 3))
    sid = torch.gather(sid, 0, order)
    return t, col, sid


def shade_and_depth(
    o: torch.Tensor,
    d: torch.Tensor,
    textured: bool = True,
    with_id: bool = False,
    scene: str = "spheres",
    layer: int = 0,
):
    """The ``layer``-th surface (0: the first hit) along rays (N, 3): colour (N, 3) and depth z (N,),
    float64 (inf where the ray meets fewer surfaces); with ``with_id`` also the surface id (N,) int32
    (:data:`PLANE_ID` for the plane, ``1 + k`` for the scene's k-th sphere)."""
    t, col, sid = surface_hits(o, d, textured, scene)
    if layer >= t.shape[0]:
        t_k = torch.full_like(t[0], math.inf)
        col_k, sid_k = torch.zeros_like(col[0]), torch.full_like(sid[0], -1)
    else:
        t_k, col_k, sid_k = t[layer], col[layer], sid[layer]
    hit = torch.isfinite(t_k)
    colour = torch.where(hit[:, None], col_k, torch.zeros_like(col_k))
    depth = o[:, 2] + t_k * d[:, 2]
    return (colour, depth, sid_k) if with_id else (colour, depth)


def film_to_dir(x_px, y_px, res, proj_mm):
    """Pinhole direction through raster (x, y) with the film at ``proj_mm`` behind the lens."""
    X = (x_px / res - 0.5) * GATE_MM
    Y = (0.5 - y_px / res) * GATE_MM
    return torch.stack([X, Y, torch.full_like(X, proj_mm)], -1)


def ground_truth(
    res: int,
    focus_mm: float,
    film: str,
    spp: int,
    seed: int = 0,
    textured=True,
    scene: str = "spheres",
) -> np.ndarray:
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
        c, _ = shade_and_depth(L, d, textured, scene=scene)
        out += c
    return (out / spp).reshape(res, res, 3).numpy()


def pinhole_samples(
    res: int, margin_px: int, textured=True, per_px: int = 4, scene: str = "spheres", layers: int = 1
):
    """``per_px`` x ``per_px`` pinhole samples per pixel over the frame plus a margin, as a SampleBuffer.

    With ``layers`` > 1 also the surfaces behind each sample's first hit, up to ``layers - 1`` of them
    (``SampleBuffer.layer`` 1, 2, ...), each with the film position, weight and default footprint of its
    ray's first hit, as the tracer's hidden samples: every one is kept (the tracer keeps only those a lens
    can uncover; the others lie under an opaque nearer layer and add nothing). The buffer holds the first
    hits, then layer 1, layer 2, ...
    """
    from cinelens.samples.buffer import SampleBuffer

    step = 1.0 / per_px
    s = torch.arange(-margin_px, res + margin_px, step, dtype=torch.float64) + step / 2
    Y, X = torch.meshgrid(s, s, indexing="ij")
    X, Y = X.flatten(), Y.flatten()
    d = film_to_dir(X, Y, res, F_MM)
    d = d / torch.linalg.norm(d, dim=-1, keepdim=True)
    o = torch.zeros_like(d)
    xy = torch.stack([X, Y], 1)
    parts = []
    for k in range(layers):
        c, z, sid = shade_and_depth(o, d, textured, with_id=True, scene=scene, layer=k)
        keep = torch.isfinite(z) if k else torch.ones_like(z, dtype=torch.bool)
        parts.append((xy[keep], c[keep], z[keep], sid[keep], torch.full((int(keep.sum()),), k)))
    xy, c, z, sid, lay = (torch.cat(v) for v in zip(*parts, strict=True))
    return SampleBuffer(
        xy.float(),
        c.float(),
        z.float(),
        sid,
        res,
        res,
        weight=torch.full((len(z),), step * step),
        layer=lay.to(torch.int32),
    )


def psnr(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> float:
    """PSNR (dB, peak 1) of images (H, W, 3) clipped to [0, 1], over the pixels of ``mask`` (H, W) bool
    (all when None)."""
    err = (np.clip(a, 0, 1) - np.clip(b, 0, 1)) ** 2
    mse = float(np.mean(err if mask is None else err[mask]))
    return 10 * math.log10(1.0 / max(mse, 1e-12))


def pinhole_depth(res: int, proj_mm: float, scene: str = "spheres") -> np.ndarray:
    """Depth z (mm) of the pin-hole ray through every pixel centre, film at ``proj_mm``: (res, res)."""
    s = torch.arange(res, dtype=torch.float64) + 0.5
    Y, X = torch.meshgrid(s, s, indexing="ij")
    d = film_to_dir(X.flatten(), Y.flatten(), res, proj_mm)
    d = d / torch.linalg.norm(d, dim=-1, keepdim=True)
    _, z = shade_and_depth(torch.zeros_like(d), d, textured=False, scene=scene)
    return z.reshape(res, res).numpy()


def edge_band(depth: np.ndarray, radius_px: float) -> np.ndarray:
    """The edge band (H, W) bool of a depth map (H, W), mm.

    Both pixels of every 4-neighbour pair whose depths differ by more than :data:`EDGE_DEPTH_STEP` of the
    larger are edge pixels; the band is every pixel whose centre lies within ``radius_px`` (Euclidean, px)
    of an edge pixel's centre.
    """
    z = torch.as_tensor(depth, dtype=torch.float64)
    edge = torch.zeros_like(z, dtype=torch.bool)
    for za, zb, ea, eb in (
        (z[:, :-1], z[:, 1:], edge[:, :-1], edge[:, 1:]),
        (z[:-1, :], z[1:, :], edge[:-1, :], edge[1:, :]),
    ):
        step = (za - zb).abs() > EDGE_DEPTH_STEP * torch.maximum(za, zb)
        ea |= step  # views into edge
        eb |= step
    r = int(math.floor(radius_px))
    off = torch.arange(-r, r + 1, dtype=torch.float64)
    disk = ((off[:, None] ** 2 + off[None, :] ** 2) <= radius_px**2).double()
    hit = torch.nn.functional.conv2d(edge.double()[None, None], disk[None, None], padding=r)[0, 0]
    return (hit > 0.5).numpy()


def premultiplied_and_straight(result) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A FocusResult as (premultiplied RGB, straight RGB, alpha): (H, W, 3), (H, W, 3), (H, W) float64.

    Its ``alpha_premultiplied`` metadata says which the processor returned (earlier versions returned
    normalised modes straight); straight colour is premultiplied / alpha where alpha > 0, else 0.
    """
    rgb = result.rgb[0].permute(1, 2, 0).numpy().astype(np.float64)
    alpha = result.alpha[0, 0].numpy().astype(np.float64)
    if result.metadata.get("alpha_premultiplied", False):
        pre = rgb
        straight = np.where(alpha[..., None] > 0, rgb / np.maximum(alpha, 1e-30)[..., None], 0.0)
    else:
        pre, straight = rgb * alpha[..., None], rgb
    return pre, straight, alpha


#: Mode columns: name -> FocusOptions fields, all given explicitly (versions differ in their defaults).
VARIANTS = {
    "paper, 1/z²": dict(mode="paper", depth_attenuation=True),
    "paper, no 1/z²": dict(mode="paper", depth_attenuation=False),
    "paper, unnormalised": dict(mode="paper", depth_attenuation=False, normalise=False),
    "layered, 1/z²": dict(mode="layered", depth_attenuation=True),
    "layered, no 1/z²": dict(mode="layered", depth_attenuation=False),
    # What the layered mode's fill behind nearer layers (hole_fill, continuation) is worth.
    "layered, no fill": dict(mode="layered", depth_attenuation=False, hole_fill=False),
}
#: The columns of the figures (the layered column is the version's default, see :func:`default_columns`).
SHEET_VARIANTS = ("paper, 1/z²", "paper, no 1/z²", "paper, unnormalised", "layered")


def default_columns() -> dict[str, str]:
    """Which column is each mode's default in the processor being run: {"paper": name, "layered": name}."""
    from cinelens.focus import FocusOptions

    att = "1/z²" if FocusOptions().depth_attenuation else "no 1/z²"
    return {"paper": f"paper, {att}", "layered": f"layered, {att}"}


def _scene_key(res: int, spp: int, scene: str = "spheres") -> str:
    """What the ground truth depends on (the cache is reused only for the same key)."""
    if scene == "spheres":  # the key the cache had before there were other scenes
        return json.dumps([res, spp, F_MM, N_STOP, GATE_MM, SPHERES, PLANE_Z, PLANE_COLOURS, FOCUS_MM])
    return json.dumps([res, spp, F_MM, N_STOP, GATE_MM, scene, SCENES[scene], WAVE_PERIODS_MM])


def _cache_path(path: Path | None, scene: str, part: str) -> Path | None:
    """The ground-truth cache of a scene and part: ``path`` for the modes' comparison, ``<stem>-deep-<scene>
    .npz`` beside it for the deep one (its truth has more rays per pixel)."""
    if path is None or part == "modes":
        return path
    return path.with_name(f"{path.stem}-{part}-{scene}.npz")


def cached_ground_truth(
    path: Path | None, res: int, spp: int, scene: str = "spheres", part: str = "modes"
) -> dict[str, np.ndarray]:
    """The ground-truth images {"film focus": (res, res, 3)} of every setting of ``SCENES[scene]``, from
    ``path`` (.npz; the deep part's beside it, :func:`_cache_path`) when it holds the same scene,
    resolution and spp, else rendered (and written there, atomically)."""
    key = _scene_key(res, spp, scene)
    path = _cache_path(path, scene, part)
    if path is not None and path.is_file():
        with np.load(path) as z:
            if str(z["key"]) == key:
                print(f"ground truth from {path}", flush=True)
                return {k: z[k] for k in z.files if k != "key"}
    gts, t0 = {}, time.time()
    for film in ("fixed-fov", "paper"):
        for U in SCENES[scene]["focus"]:
            gts[f"{film} {U:g}"] = ground_truth(res, U, film, spp, scene=scene)
            print(f"ground truth {scene} {film} {U:g} mm: {time.time() - t0:.1f} s", flush=True)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez(tmp, key=np.array(key), **gts)
        os.replace(tmp, path)
    return gts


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


def band_overlay(image: np.ndarray, band: np.ndarray) -> np.ndarray:
    """The display image (H, W, 3) uint8 of ``image`` with the edge band ``band`` (H, W) tinted magenta."""
    from cinelens.image import to_display

    shown = to_display(image).astype(np.float64)
    shown[band] = 0.45 * shown[band] + 0.55 * np.array([255.0, 0.0, 255.0])
    return shown.astype(np.uint8)


def _sheets(images: dict, bands: dict, defaults: dict, out: Path) -> None:
    """One labelled sheet per film convention: rows = focus distances, columns = truth, its edge band and
    the variants (premultiplied), each titled with its frame / edge-band PSNR."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cinelens.image import to_display

    cols = ["ground truth", "edge band", *SHEET_VARIANTS]
    for film in ("fixed-fov", "paper"):
        fig, axes = plt.subplots(len(FOCUS_MM), len(cols), figsize=(2.6 * len(cols), 2.75 * len(FOCUS_MM)))
        for r, U in enumerate(FOCUS_MM):
            gt = images[(film, U, "ground truth")]
            band = bands[(film, U)]
            for c, name in enumerate(cols):
                ax = axes[r, c]
                if name == "ground truth":
                    ax.imshow(to_display(gt))
                    label = name
                elif name == "edge band":
                    ax.imshow(band_overlay(gt, band))
                    label = f"edge band ({100 * band.mean():.0f} % of the frame)"
                else:
                    key = defaults["layered"] if name == "layered" else name
                    img = images[(film, U, key)]
                    ax.imshow(to_display(img))
                    label = f"{key}: {psnr(img, gt):.1f} / {psnr(img, gt, band):.1f} dB"
                ax.set_title(f"{label}\nfocus {U:g} mm", fontsize=8)
                ax.set_xticks([])
                ax.set_yticks([])
        fig.suptitle(
            f"film {film}: distribution ray tracing vs the focus processor (f/{N_STOP:g}, {F_MM:g} mm); "
            "PSNR frame / edge band",
            fontsize=10,
        )
        fig.savefig(out / f"validation_{film}.png", dpi=90, bbox_inches="tight")
        plt.close(fig)


#: The deep comparison's inputs (:func:`deep_part`): the pin-hole image as a flat RGBA + Z file, and pin-hole
#: samples with 1 (first hits), 2 and 4 layers; "no fill": the 4 layers without the layered mode's
#: continuation of farther layers under nearer ones (``hole_fill=False``: with every surface behind every
#: sample at hand there is nothing to guess).
DEEP_INPUTS = (
    "flat",
    "deep 1",
    "deep 2",
    "deep 4",
    "deep 4, no fill",
    "deep 2, 8 sectors",
    "deep 2, auto sectors",
)


def write_flat_exr(path: Path, res: int, scene: str, per_px: int = 4) -> None:
    """The pin-hole image as a compositor gets it from another renderer: a flat EXR of R, G, B (the
    ``per_px`` x ``per_px`` pin-hole samples of each pixel box-filtered), A = 1 and Z (mm, the depth of
    the ray through the pixel centre, one sample: depth is not filtered)."""
    from cinelens.image import write_exr

    buf = pinhole_samples(res, 0, per_px=per_px, scene=scene)
    n = per_px * res
    rgb = buf.rgb.reshape(n, n, 3).numpy().reshape(res, per_px, res, per_px, 3).mean(axis=(1, 3))
    rgba = np.concatenate([rgb, np.ones((res, res, 1), np.float32)], -1)
    write_exr(path, {"R,G,B,A": rgba, "Z": pinhole_depth(res, F_MM, scene).astype(np.float32)})


def focus_flat(src: Path, dst: Path, focus_mm: float, film: str) -> tuple[np.ndarray, float]:
    """``src`` through ``cinelens focus``'s file path in process (``focus_file``: the flat reader, its
    border extension and mixed-pixel split, ``mode="layered"``): premultiplied RGB (H, W, 3) float64 and
    the focus stage's seconds."""
    from cinelens.image import read_exr
    from cinelens.render import FocusJob, focus_file

    job = FocusJob(
        focal_length_mm=F_MM,
        f_number=N_STOP,
        focus_distance_mm=focus_mm,
        gate=f"{GATE_MM:g}",
        depth_units="mm",
        mode="layered",
        film=film,
        depth_attenuation=False,
        preview=False,
    )
    outcome = focus_file(src, dst, job)
    if outcome.status != "done":
        raise RuntimeError(f"{src}: {outcome.error}")
    img = read_exr(dst).pixels.astype(np.float64)
    return img[..., :3], float(outcome.seconds.get("focus", math.nan))


def _deep_sheet(scene: str, rows: list, images: dict, bands: dict, out: Path) -> None:
    """One sheet per scene: rows = (film, focus), columns = truth, edge band, each input's result (titled
    frame / edge-band PSNR) and the error of the flat and 4-layer results (x4)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cinelens.image import to_display

    cols = ["ground truth", "edge band", *DEEP_INPUTS, "|flat - truth| x4", "|deep 4 - truth| x4"]
    keys = [(r["film"], r["focus_mm"]) for r in rows]
    fig, axes = plt.subplots(len(keys), len(cols), figsize=(2.4 * len(cols), 2.6 * len(keys)), squeeze=False)
    for r, (film, U) in enumerate(keys):
        gt = images[(scene, film, U, "ground truth")]
        band = bands[(scene, film, U)]
        for c, name in enumerate(cols):
            ax = axes[r, c]
            if name == "ground truth":
                ax.imshow(to_display(gt))
                label = name
            elif name == "edge band":
                ax.imshow(band_overlay(gt, band))
                label = f"edge band ({100 * band.mean():.0f} %)"
            elif name.startswith("|"):
                which = name[1:].split(" -")[0]
                err = np.abs(np.clip(images[(scene, film, U, which)], 0, 1) - np.clip(gt, 0, 1)).max(-1)
                ax.imshow(np.clip(4 * err, 0, 1), cmap="magma", vmin=0, vmax=1)
                label = name
            else:
                img = images[(scene, film, U, name)]
                ax.imshow(to_display(img))
                label = f"{name}: {psnr(img, gt):.1f} / {psnr(img, gt, band):.1f} dB"
            ax.set_title(f"{label}\n{film}, focus {U:g} mm", fontsize=8)
            ax.set_xticks([])
            ax.set_yticks([])
    fig.suptitle(
        f"scene {scene!r}: flat vs deep input to the layered mode, against distribution ray tracing "
        f"(f/{N_STOP:g}, {F_MM:g} mm); PSNR frame / edge band",
        fontsize=10,
    )
    fig.savefig(out / f"validation_deep_{scene}.png", dpi=64, bbox_inches="tight")
    plt.close(fig)


def deep_part(args, out: Path) -> dict:
    """Flat vs deep input to the layered mode, scored against the ground truth (docs/validation.md, "Deep
    input"): every scene of :data:`SCENES`, both films, each scene's focus distances; writes
    ``results_deep.json`` (and the sheets) into ``out`` and returns it."""
    import tempfile

    from cinelens.camera import Camera, Filmback, Lens
    from cinelens.focus import FocusProcessor
    from cinelens.optics import coc_diameter

    res, pitch = args.res, GATE_MM / args.res
    cache = Path(args.gt_cache) if args.gt_cache else None
    t_all = time.time()
    rows, images, bands = [], {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for scene in SCENES:
            gts = cached_ground_truth(cache, res, args.deep_spp, scene, "deep")
            flat_src = Path(tmp) / f"{scene}.exr"
            write_flat_exr(flat_src, res, scene, args.deep_per_px)
            bufs = {}
            for film in ("fixed-fov", "paper"):
                for U in SCENES[scene]["focus"]:
                    gt = gts[f"{film} {U:g}"]
                    V = F_MM * U / (U - F_MM)  # P&C 1981, eq. (1)
                    cmax = max(coc_diameter(z, U, F_MM, N_STOP, film=film) for z in (300.0, PLANE_Z)) / pitch
                    margin = int(math.ceil(cmax / 2 + 2))
                    depth = pinhole_depth(res, V if film == "paper" else F_MM, scene)
                    r_band = max(
                        coc_diameter(z, U, F_MM, N_STOP, film=film) for z in (depth.min(), depth.max())
                    )
                    r_band = r_band / pitch / 2
                    band = edge_band(depth, r_band)
                    bands[(scene, film, U)] = band
                    images[(scene, film, U, "ground truth")] = gt
                    cam = Camera(Lens(F_MM, N_STOP, U), Filmback(GATE_MM, GATE_MM, res, res))
                    row = {
                        "scene": scene,
                        "film": film,
                        "focus_mm": U,
                        "band_radius_px": r_band,
                        "band_fraction": float(band.mean()),
                        "inputs": {},
                    }
                    for name in args.deep_inputs or DEEP_INPUTS:
                        if name == "flat":
                            img, seconds = focus_flat(flat_src, Path(tmp) / "out.exr", U, film)
                            n = res * res
                            hidden = 0
                        else:
                            layers = int(name.split()[1].rstrip(","))
                            if (margin, layers) not in bufs:
                                bufs[(margin, layers)] = pinhole_samples(
                                    res, margin, per_px=args.deep_per_px, scene=scene, layers=layers
                                )
                            buf = bufs[(margin, layers)]
                            t1 = time.time()
                            result = FocusProcessor(
                                film=film,
                                mode="layered",
                                depth_attenuation=False,
                                hole_fill="no fill" not in name,
                                aperture_sectors=(
                                    8 if "8 sectors" in name else "auto" if "auto sectors" in name else 1
                                ),
                            )(buf, cam)
                            seconds = time.time() - t1
                            img = premultiplied_and_straight(result)[0]
                            n, hidden = len(buf), int((buf.layer > 0).sum())
                        images[(scene, film, U, name)] = img
                        row["inputs"][name] = {
                            "frame": psnr(img, gt),
                            "edge": psnr(img, gt, band),
                            "interior": psnr(img, gt, ~band),
                            "seconds": seconds,
                            "samples": n,
                            "hidden_samples": hidden,
                        }
                    rows.append(row)
                    print(json.dumps(row), flush=True)
    if not args.no_sheets:
        for scene in SCENES:
            _deep_sheet(scene, [r for r in rows if r["scene"] == scene], images, bands, out)
    result = {
        "res": res,
        "spp": args.deep_spp,
        "per_px": args.deep_per_px,
        "commit": _commit(),
        "mode": "layered, no 1/z²",
        "hidden_kept": "all",
        "scored": "premultiplied (frame, edge)",
        "rows": rows,
        "seconds": time.time() - t_all,
    }
    tmp = out / "results_deep.json.tmp"
    tmp.write_text(json.dumps(result, indent=1))
    os.replace(tmp, out / "results_deep.json")
    return result


def deep_tables(result: dict) -> str:
    """Markdown tables of a ``results_deep.json``: PSNR over the whole frame and over the edge band per
    input, and the focus processor's seconds."""
    lines = []
    for metric, title in (("frame", "whole frame"), ("edge", "edge band"), ("interior", "rest of the frame")):
        if metric not in next(iter(result["rows"][0]["inputs"].values())):
            continue
        lines += [f"PSNR over the {title}, dB (`layered`, no 1/z²):", ""]
        head = " | ".join(DEEP_INPUTS)
        gains = [n for n in ("deep 4", "deep 2, 8 sectors") if n in DEEP_INPUTS] if metric == "edge" else []
        extra = "".join(f" | {n} − flat" for n in gains)
        lines += [
            f"| scene | film | focus (mm) | {head}{extra} |",
            "|" + " --- |" * (3 + len(DEEP_INPUTS) + len(gains)),
        ]
        for r in result["rows"]:
            v = [r["inputs"][n][metric] if n in r["inputs"] else float("nan") for n in DEEP_INPUTS]
            cells = " | ".join(f"{x:.1f}" for x in v)
            gain = "".join(f" | {v[DEEP_INPUTS.index(n)] - v[0]:+.1f}" for n in gains)  # (nan without flat)
            lines.append(f"| {r['scene']} | {r['film']} | {r['focus_mm']:g} | {cells}{gain} |")
        lines.append("")
    lines += ["Samples (hidden) and focus seconds per input:", ""]
    lines += [
        f"| scene | film | focus (mm) | {' | '.join(DEEP_INPUTS)} |",
        "|" + " --- |" * (3 + len(DEEP_INPUTS)),
    ]
    for r in result["rows"]:
        cells = " | ".join(
            f"{v['samples']:,} ({v['hidden_samples']:,}), {v['seconds']:.1f} s"
            for v in (r["inputs"][n] for n in DEEP_INPUTS if n in r["inputs"])
        )
        lines.append(f"| {r['scene']} | {r['film']} | {r['focus_mm']:g} | {cells} |")
    return "\n".join(lines)


def _commit() -> str | None:
    """The checkout's commit (short hash, "+" when the working tree differs), or None outside git."""
    try:
        rev = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True)
        dirty = subprocess.run(
            ["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"], capture_output=True
        )
    except OSError:
        return None
    if rev.returncode != 0:
        return None
    return rev.stdout.decode().strip() + ("+" if dirty.stdout.strip() else "")


def tables(before: dict, after: dict) -> str:
    """Markdown tables (frame PSNR, edge-band PSNR: "before → after" per mode) of two results files."""
    names = ["pin-hole", *VARIANTS]
    lines = []
    tags = {n: [] for n in names}
    for which, r in (("before", before), ("after", after)):
        for n in r.get("defaults", {}).values():
            tags[n].append(which)
    for metric, title in (("frame", "whole frame"), ("edge", "edge band")):
        lines += [f"PSNR over the {title}, dB, before → after:", ""]
        head = [n + (f" (default {' and '.join(tags[n])})" if tags[n] else "") for n in names]
        lines += ["| film | focus (mm) | " + " | ".join(head) + " |", "|" + " --- |" * (2 + len(names))]
        sums = {n: [[], []] for n in names}
        for rb, ra in zip(before["rows"], after["rows"], strict=True):
            assert (rb["film"], rb["focus_mm"]) == (ra["film"], ra["focus_mm"])
            cells = []
            for n in names:
                vb = rb["pinhole"] if n == "pin-hole" else rb["variants"][n]
                va = ra["pinhole"] if n == "pin-hole" else ra["variants"][n]
                if vb is None:
                    cells.append("—")
                    continue
                sums[n][0].append(vb[metric])
                sums[n][1].append(va[metric])
                same = n == "pin-hole"  # no focus processor: the same in every version
                cells.append(f"{va[metric]:.1f}" if same else f"{vb[metric]:.1f} → {va[metric]:.1f}")
            lines.append(f"| {ra['film']} | {ra['focus_mm']:g} | " + " | ".join(cells) + " |")
        mean = [
            f"{np.mean(b):.1f} → {np.mean(a):.1f}" if len(b) == len(before["rows"]) else ""
            for b, a in sums.values()
        ]  # the pin-hole column, fixed-fov only, has no mean
        lines += ["| **mean** | | " + " | ".join(mean) + " |", ""]
    lines += [
        "Before: straight (colour / alpha) → premultiplied (colour × alpha), frame / edge band, dB; it came "
        "straight from the normalised modes, premultiplied from the unnormalised one:",
        "",
    ]
    lines += ["| film | focus (mm) | " + " | ".join(VARIANTS) + " |", "|" + " --- |" * (2 + len(VARIANTS))]
    for rb in before["rows"]:
        cells = [
            f"{v['frame_straight']:.1f} / {v['edge_straight']:.1f} → {v['frame']:.1f} / {v['edge']:.1f}"
            for v in (rb["variants"][n] for n in VARIANTS)
        ]
        lines.append(f"| {rb['film']} | {rb['focus_mm']:g} | " + " | ".join(cells) + " |")
    lines += ["", "Smallest alpha in the frame over the settings, before → after:", ""]
    for n in VARIANTS:
        lo = [min(row["variants"][n]["alpha_min"] for row in r["rows"]) for r in (before, after)]
        lines.append(f"* {n}: {lo[0]:.3f} → {lo[1]:.3f}")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=192)
    ap.add_argument("--spp", type=int, default=256)
    ap.add_argument("--out", default=str(ROOT / "docs" / "validation"))
    ap.add_argument("--gt-cache", default=None, help="an .npz file to keep the ground truth in between runs")
    ap.add_argument("--no-sheets", action="store_true", help="do not write the figures")
    ap.add_argument("--mitsuba-python", default=None)
    ap.add_argument("--tables", nargs=2, metavar=("BEFORE", "AFTER"), help="print the tables of two results")
    ap.add_argument(
        "--part",
        choices=("all", "modes", "deep"),
        default="all",
        help="the modes' comparison (results.json), the deep-input one (results_deep.json) or both",
    )
    ap.add_argument("--deep-per-px", type=int, default=8, help="pin-hole samples per pixel side, deep part")
    ap.add_argument(
        "--deep-inputs",
        nargs="+",
        choices=DEEP_INPUTS,
        default=None,
        help="the deep part's inputs to score (default: all)",
    )
    ap.add_argument(
        "--deep-spp",
        type=int,
        default=1024,
        help="rays per pixel of the deep part's truth (256 rays leave it noisy at about 45 dB)",
    )
    ap.add_argument("--deep-tables", metavar="RESULTS_DEEP", help="print the tables of a results_deep.json")
    args = ap.parse_args()
    if args.tables:
        before, after = (json.loads(Path(f).read_text()) for f in args.tables)
        print(tables(before, after))
        return
    if args.deep_tables:
        print(deep_tables(json.loads(Path(args.deep_tables).read_text())))
        return
    # One thread, as the processor's own default: on a busy machine torch's intra-op threads wait on each
    # other (the tracer below took 7 x longer with 2 threads on a loaded 2-core machine).
    torch.set_num_threads(1)
    from cinelens.camera import Camera, Filmback, Lens
    from cinelens.focus import FocusProcessor
    from cinelens.image import write_png
    from cinelens.optics import coc_diameter

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.part == "deep":
        deep_part(args, out)
        return
    res = args.res
    pitch = GATE_MM / res
    rows = []
    images, bands = {}, {}
    defaults = default_columns()
    t_all = time.time()
    gts = cached_ground_truth(Path(args.gt_cache) if args.gt_cache else None, res, args.spp)
    t_gt = time.time() - t_all
    for film in ("fixed-fov", "paper"):
        for U in FOCUS_MM:
            gt = gts[f"{film} {U:g}"]
            V = F_MM * U / (U - F_MM)  # P&C 1981, eq. (1)
            m = V / F_MM if film == "paper" else 1.0
            cmax = max(coc_diameter(z, U, F_MM, N_STOP, film=film) for z in (300.0, PLANE_Z)) / pitch
            margin = int(math.ceil(cmax / 2 + 2))
            depth = pinhole_depth(res, V if film == "paper" else F_MM)  # the frame this film records
            r_band = max(coc_diameter(z, U, F_MM, N_STOP, film=film) for z in (depth.min(), depth.max()))
            r_band = r_band / pitch / 2
            band = edge_band(depth, r_band)
            bands[(film, U)] = band
            buf = pinhole_samples(res, margin)
            cam = Camera(Lens(F_MM, N_STOP, U), Filmback(GATE_MM, GATE_MM, res, res))
            row = {
                "film": film,
                "focus_mm": U,
                "band_radius_px": r_band,
                "band_fraction": float(band.mean()),
                "pinhole": None,
                "variants": {},
            }
            if m == 1:
                pin = pinhole_samples(res, 0)
                pin_img = (
                    pin.rgb.reshape(4 * res, 4 * res, 3).numpy().reshape(res, 4, res, 4, 3).mean(axis=(1, 3))
                )
                row["pinhole"] = {"frame": psnr(pin_img, gt), "edge": psnr(pin_img, gt, band)}
            images[(film, U, "ground truth")] = gt
            for name, kw in VARIANTS.items():
                t1 = time.time()
                result = FocusProcessor(film=film, **kw)(buf, cam)
                seconds = time.time() - t1
                pre, straight, alpha = premultiplied_and_straight(result)
                row["variants"][name] = {
                    "frame": psnr(pre, gt),
                    "edge": psnr(pre, gt, band),
                    "frame_straight": psnr(straight, gt),
                    "edge_straight": psnr(straight, gt, band),
                    "alpha_min": float(alpha.min()),
                    "seconds": seconds,
                }
                images[(film, U, name)] = pre
            rows.append(row)
            print(json.dumps(row), flush=True)
    if not args.no_sheets:
        _sheets(images, bands, defaults, out)
    result = {
        "res": res,
        "spp": args.spp,
        "commit": _commit(),
        "defaults": defaults,
        "edge_depth_step": EDGE_DEPTH_STEP,
        "scored": "premultiplied (frame, edge); straight (frame_straight, edge_straight)",
        "rows": rows,
        "ground_truth_seconds": t_gt,
        "seconds": time.time() - t_all,
    }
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
    tmp = out / "results.json.tmp"
    tmp.write_text(json.dumps(result, indent=1))
    os.replace(tmp, out / "results.json")
    if args.part == "all":
        deep_part(args, out)


if __name__ == "__main__":
    main()
