"""Validate ``cinelens focus`` on flat input against an independent renderer (docs/validation.md, "Against
an independent renderer (Mitsuba 3)").

Ground truth from Mitsuba 3, a renderer cinelens did not write: every scene of :data:`SCENES` (emissive
shapes seen by a ``path`` integrator with ``max_depth = 1``, so each ray returns the radiance of its first
hit: noise-free but for the lens and pixel sampling) through Mitsuba's ``thinlens`` sensor at every setting
(:data:`F_STOPS` x the scene's focus distances), with the lens family of docs/validation.py (its ``F_MM`` and
``GATE_MM``; the sensor's field of view is the fixed-fov film's: film at F). The input that cinelens gets is
what a user would give it: the same scene through Mitsuba's ``perspective`` (pin-hole) sensor as a flat
RGBA + Z EXR -- RGB and A box-filtered at ``--input-spp`` samples per pixel, Z the camera-space depth z (mm)
of the ray through the pixel centre (one ray, from the sensor's own ``sample_ray``), ``inf`` with A = 0
where nothing is hit.

Each setting is scored (PSNR of docs/validation.py's :func:`~validation.psnr`: linear RGB clipped to [0, 1],
peak 1; and the same of sRGB-encoded values) over the whole frame and over the edge band
(:func:`validation.edge_band` of the input's depth, radius the setting's largest CoC over the visible
depths, at least :data:`MIN_BAND_PX`) for four images, all premultiplied (the truth's RGB as Mitsuba gives
it): the unblurred input itself, Blender's compositor Defocus node on the same flat EXR (its lens matched
to the fixed-fov film; ``--blender-python`` and ``--blender-tool``), ``cinelens focus`` (the command line,
run in process) with its mixed-pixel split and without it (the flat reader's ``split_edges`` off).

Mitsuba and Blender run in environments of their own, never dependencies of cinelens: ``--mitsuba-python``
is a Python with the ``mitsuba`` wheel (this file runs itself there with ``--worker``: that part needs only
numpy and mitsuba), ``--blender-python`` one with ``bpy``, ``numpy`` and ``OpenEXR``, ``--blender-tool`` the
Defocus-node script (the repository's tools README gives it). The inputs and truths are kept beside this
file's results as compressed arrays (``<geometry>.npz``, float16 colour, float32 depth) and reused while
the scene, resolution and sample counts are unchanged, so a run without ``--mitsuba-python`` only
re-scores; without ``--blender-python`` the Defocus node's scores are taken from the previous results of
the same inputs and truths (else left empty; ``--work DIR`` keeps its outputs between runs).

Usage: ``python docs/validation_renderers.py [--mitsuba-python PY] [--blender-python PY --blender-tool
TOOL] [--res 192] [--spp 2048] [--input-spp 256] [--out docs/validation/renderers] [--work DIR]``;
``python docs/validation_renderers.py --tables [RESULTS.json]`` prints the tables of a results file.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
DOCS = Path(__file__).resolve().parent

#: f-numbers of every setting: large blur (f/2.8, f/5.6) and small blur (f/11, f/22).
F_STOPS = (2.8, 5.6, 11.0, 22.0)
#: The smallest radius of the edge band, px (at f/22 the largest CoC radius is below a pixel).
MIN_BAND_PX = 1.5
#: Mitsuba's variant (``llvm_ad_rgb`` needs libLLVM >= 16; ``--variant scalar_rgb`` works without it).
VARIANT = "llvm_ad_rgb"
#: Samples per pixel of one Mitsuba render pass (a truth is ``--spp / PASS_SPP`` passes of other seeds).
PASS_SPP = 256
#: Mantissa bits (of float16's 10) the stored truths keep: 7 bits (a relative step of 0.8 %) put the rounding
#: error near 59 dB over the frame, about the truths' own Monte-Carlo noise, and keep the arrays small (8
#: bits: 65 dB, 1.3 x the size; the scores move by at most 0.3 dB between the two).
TRUTH_MANTISSA_BITS = 7
#: Mantissa bits (of float32's 23) the stored depths keep: a relative step of 6e-5 (0.04 mm at 600 mm).
DEPTH_MANTISSA_BITS = 14
#: The far depth given to the Defocus node where nothing is hit (mm; Blender's own renders write 1e10 m).
DEFOCUS_SKY_MM = 1e10

# -- scenes (mm, camera space: the camera at the origin looking along +z, y up; Mitsuba's look_at frame
#    mirrors x in the image, which is the same for the input and the truth) ---------------------------------

#: Textures: ("rgb", colour), ("checker", colour0, colour1, (u cells, v cells)) on the shape's UVs, or
#: ("wall", gain): :func:`wall_texture` over a square plane.
WALL = ("wall", 1.0)
#: The geometries: shapes (kind, parameters, texture). "plane": a square facing the camera at depth z of
#: half-side ``half``; "sphere": centre, radius (its poles along x, so the checker's rings face the
#: camera side-on); "cylinder": the axis's ends and the radius.
GEOMETRIES = {
    # A textured wall behind two textured spheres, the near one overlapping the far one's silhouette.
    "textured": [
        ("plane", dict(z=1500.0, half=1600.0), WALL),
        (
            "sphere",
            dict(c=(40.0, -20.0, 450.0), r=55.0),
            ("checker", (0.9, 0.3, 0.1), (1.0, 0.85, 0.25), (16, 8)),
        ),
        (
            "sphere",
            dict(c=(-75.0, 45.0, 600.0), r=42.0),
            ("checker", (0.15, 0.55, 0.2), (0.85, 0.95, 0.85), (12, 6)),
        ),
    ],
    # Two textured spheres against nothing (alpha 0, depth inf), the far one partly behind the near one.
    "sky": [
        (
            "sphere",
            dict(c=(-25.0, 15.0, 600.0), r=70.0),
            ("checker", (0.2, 0.35, 0.9), (0.8, 0.9, 1.0), (16, 8)),
        ),
        (
            "sphere",
            dict(c=(70.0, -60.0, 900.0), r=45.0),
            ("checker", (0.9, 0.75, 0.2), (0.5, 0.2, 0.1), (12, 6)),
        ),
    ],
    # Cylinders 1, 1.5 and 2 px wide at 500 mm (vertical, horizontal, slanted) in front of the wall.
    "thin": [
        ("plane", dict(z=1500.0, half=1600.0), WALL),
        (
            "cylinder",
            dict(p0=(-45.0, -220.0, 500.0), p1=(-45.0, 220.0, 500.0), r=0.625),
            ("rgb", (0.95, 0.9, 0.5)),
        ),
        (
            "cylinder",
            dict(p0=(35.0, -220.0, 500.0), p1=(35.0, 220.0, 500.0), r=1.25),
            ("rgb", (0.2, 0.85, 1.0)),
        ),
        (
            "cylinder",
            dict(p0=(-220.0, 62.0, 500.0), p1=(220.0, 62.0, 500.0), r=0.9375),
            ("rgb", (1.0, 0.45, 0.6)),
        ),
        (
            "cylinder",
            dict(p0=(-200.0, -170.0, 530.0), p1=(200.0, 130.0, 470.0), r=0.9),
            ("rgb", (0.1, 0.1, 0.12)),
        ),
    ],
    # A dark sphere at 600 mm with small emitters 20-50x the wall's mean radiance (0.30) by its silhouette: in
    # front of it (at 520-560 mm, just outside and inside the silhouette) and behind it (at 1450 mm, one
    # hidden behind the silhouette in the pin-hole view, the others just outside).
    "highlights": [
        ("plane", dict(z=1500.0, half=1600.0), ("wall", 0.6)),
        ("sphere", dict(c=(0.0, 0.0, 600.0), r=60.0), ("rgb", (0.12, 0.1, 0.08))),
        *[
            (
                "sphere",
                dict(c=(t * z * math.cos(math.radians(a)), t * z * math.sin(math.radians(a)), z), r=r),
                ("rgb", rad),
            )
            for (a, t, z, r, rad) in (
                (30.0, 0.105, 560.0, 2.0, (8.0, 7.5, 6.0)),
                (150.0, 0.11, 560.0, 2.0, (6.0, 7.5, 8.0)),
                (260.0, 0.09, 520.0, 2.0, (8.0, 8.0, 8.0)),
                (0.0, 0.097, 1450.0, 5.0, (15.0, 13.0, 9.0)),
                (70.0, 0.104, 1450.0, 5.0, (9.0, 13.0, 15.0)),
                (200.0, 0.112, 1450.0, 5.0, (15.0, 15.0, 15.0)),
                (300.0, 0.125, 1450.0, 5.0, (15.0, 9.0, 12.0)),
            )
        ],
    ],
}
#: The scenes: a geometry and its focus distances (mm). "fg-blur": a textured background in focus behind a
#: blurred foreground (and focused beyond it); "bg-blur": the reverse, focused on the near sphere and on the
#: far one (the near one then blurred in front of a sharp silhouette); "sky": focused on the near sphere and
#: far behind both; "thin": on the cylinders and on the wall; "highlights": on the sphere and on the wall.
SCENES = {
    "fg-blur": ("textured", (1500.0, 2500.0)),
    "bg-blur": ("textured", (450.0, 600.0)),
    "sky": ("sky", (600.0, 2000.0)),
    "thin": ("thin", (500.0, 1500.0)),
    "highlights": ("highlights", (600.0, 1500.0)),
}
#: The four images scored at every setting.
METHODS = ("input", "defocus node", "cinelens split", "cinelens no split")
#: An extra column, outside the targets: cinelens (with the split) given the nearest surface in each pixel
#: as its Z instead of the centre ray's (:func:`mitsuba_worker`).
NEAREST = "cinelens split, nearest z"


def wall_texture(n: int = 1024, gain: float = 1.0) -> np.ndarray:
    """The wall's texture (n, n, 3) float32: 48 x 48 checker cells of two colours, smooth diagonal stripes
    and fine stripes along the first axis (period 1/160 of the side: about 5 px on the film at 1500 mm)."""
    u = (np.arange(n) + 0.5) / n
    U, V = np.meshgrid(u, u, indexing="xy")
    chk = ((np.floor(U * 48) + np.floor(V * 48)) % 2)[..., None]
    diag = 0.5 + 0.5 * np.sin(2 * np.pi * (37 * U + 23 * V))[..., None]
    fine = 0.5 + 0.5 * np.sin(2 * np.pi * 160 * U)[..., None]
    ca, cb = np.array([0.1, 0.2, 0.55]), np.array([0.75, 0.8, 0.7])
    rgb = ca + (cb - ca) * chk
    rgb = rgb * (0.75 + 0.25 * diag) + 0.15 * fine * np.array([0.9, 0.5, 0.2])
    return (gain * rgb).astype(np.float32)


def scene_key(geometry: str, res: int, spp: int, input_spp: int, f_mm: float, gate_mm: float) -> str:
    """What a geometry's cached inputs and truths depend on (a hash of it names the cache's content)."""
    focus = sorted({u for g, us in SCENES.values() if g == geometry for u in us})
    text = json.dumps(
        [
            geometry,
            GEOMETRIES[geometry],
            focus,
            F_STOPS,
            res,
            spp,
            input_spp,
            f_mm,
            gate_mm,
            PASS_SPP,
            MIN_BAND_PX,
            wall_texture(64).sum().round(4).item(),
        ]
    )
    return hashlib.sha256(text.encode()).hexdigest()[:16]


# -- the Mitsuba side (runs in the Mitsuba environment: numpy and mitsuba only) ----------------------------


def _mi_texture(mi, tex):
    """A texture of :data:`GEOMETRIES` as a Mitsuba radiance texture."""
    if tex[0] == "rgb":
        return {"type": "rgb", "value": list(tex[1])}
    if tex[0] == "checker":
        _, c0, c1, (su, sv) = tex
        return {
            "type": "checkerboard",
            "color0": {"type": "rgb", "value": list(c0)},
            "color1": {"type": "rgb", "value": list(c1)},
            "to_uv": mi.ScalarTransform4f().scale([su / 2.0, sv / 2.0, 1.0]),
        }
    return {
        "type": "bitmap",
        "bitmap": mi.Bitmap(wall_texture(1024, tex[1])),
        "raw": True,
        "filter_type": "bilinear",
        "wrap_mode": "clamp",
    }


def _mi_shapes(mi, geometry: str) -> dict:
    """The shapes of ``GEOMETRIES[geometry]`` as Mitsuba scene entries: emitters with a black BSDF."""
    T = mi.ScalarTransform4f
    black = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}}
    out = {}
    for k, (kind, p, tex) in enumerate(GEOMETRIES[geometry]):
        em = {"type": "area", "radiance": _mi_texture(mi, tex)}
        if kind == "plane":
            s = {
                "type": "rectangle",
                "to_world": T()
                .translate([0, 0, p["z"]])
                .scale([p["half"], p["half"], 1.0])
                .rotate([1, 0, 0], 180),
            }
        elif kind == "sphere":
            s = {
                "type": "sphere",
                "to_world": T().translate(list(p["c"])).rotate([0, 1, 0], 90).scale(p["r"]),
            }
        else:
            s = {"type": "cylinder", "p0": list(p["p0"]), "p1": list(p["p1"]), "radius": p["r"]}
        out[f"shape{k}"] = {**s, "emitter": em, "bsdf": black}
    return out


def mitsuba_worker(job_path: str) -> None:
    """Render one geometry's input and truths (the job: a JSON file) into an .npz (float32)."""
    import drjit as dr
    import mitsuba as mi

    job = json.loads(Path(job_path).read_text())
    mi.set_variant(job["variant"])
    T = mi.ScalarTransform4f
    res, f_mm, gate = job["res"], job["f_mm"], job["gate_mm"]
    fov = 2 * math.degrees(math.atan(gate / 2 / f_mm))  # the fixed-fov film: the gate at F

    def sensor(kind, spp, jitter=True, **extra):
        return {
            "type": kind,
            "fov": fov,
            "fov_axis": "x",
            "near_clip": 1.0,
            "far_clip": 1e7,
            "to_world": T().look_at(origin=[0, 0, 0], target=[0, 0, 1], up=[0, 1, 0]),
            "sampler": {"type": "stratified", "sample_count": spp, "jitter": jitter},
            "film": {
                "type": "hdrfilm",
                "width": res,
                "height": res,
                "rfilter": {"type": "box"},
                "pixel_format": "rgba",
                "component_format": "float32",
            },
            **extra,
        }

    settings = job["settings"]  # [[focus_mm, f_number], ...]
    scene_dict = {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": 1},
        "sensor_input": sensor("perspective", PASS_SPP),
        "sensor_centre": sensor("perspective", 1, jitter=False),
    }
    for k, (U, N) in enumerate(settings):
        scene_dict[f"sensor_{k:02d}"] = sensor(
            "thinlens", PASS_SPP, aperture_radius=f_mm / N / 2, focus_distance=U
        )
    scene_dict.update(_mi_shapes(mi, job["geometry"]))
    scene = mi.load_dict(scene_dict)
    sensors = {s.id(): i for i, s in enumerate(scene.sensors())}
    out = {}
    t0 = time.time()

    def render(name, spp, seed):
        img = mi.render(scene, sensor=sensors[name], spp=spp, seed=seed)
        return np.array(img, dtype=np.float32)

    n_in = max(1, job["input_spp"] // PASS_SPP)
    img = np.mean([render("sensor_input", min(PASS_SPP, job["input_spp"]), 1000 + i) for i in range(n_in)], 0)
    out["input_rgb"], out["input_alpha"] = img[..., :3], img[..., 3]
    # Depth: the ray through each pixel centre from the perspective sensor's own sample_ray (the film
    # position (x + 0.5, y + 0.5) / res, the raster order of its film), first hit's t and camera-space z.
    cam = scene.sensors()[sensors["sensor_centre"]]
    idx = dr.arange(mi.UInt32, res * res)
    pos = mi.Point2f(mi.Float(idx % res) + 0.5, mi.Float(idx // res) + 0.5) / res
    ray, _ = cam.sample_ray(0.0, 0.5, pos, mi.Point2f(0.5, 0.5))
    si = scene.ray_intersect(ray)
    hit = np.array(si.is_valid()).reshape(res, res)
    t = np.array(si.t, dtype=np.float64).reshape(res, res)
    pz = np.array(si.p.z, dtype=np.float64).reshape(res, res)
    dz = np.array(ray.d.z, dtype=np.float64).reshape(res, res)
    out["depth_z"] = np.where(hit, pz, np.inf).astype(np.float32)
    # The nearest surface among a 4 x 4 grid of rays in each pixel (another convention some renderers
    # use for Z): scored as an extra column, to tell the centre ray's misses from cinelens's own errors.
    nearest = np.full((res, res), np.inf)
    for j in range(16):
        oy, ox = divmod(j, 4)
        p2 = mi.Point2f(mi.Float(idx % res) + (ox + 0.5) / 4, mi.Float(idx // res) + (oy + 0.5) / 4) / res
        r2, _ = cam.sample_ray(0.0, 0.5, p2, mi.Point2f(0.5, 0.5))
        s2 = scene.ray_intersect(r2)
        h2 = np.array(s2.is_valid()).reshape(res, res)
        z2 = np.array(s2.p.z, dtype=np.float64).reshape(res, res)
        nearest = np.minimum(nearest, np.where(h2, z2, np.inf))
    out["depth_z_nearest"] = nearest.astype(np.float32)
    out["depth_t"] = np.where(hit, t, np.inf).astype(np.float32)
    out["ray_dz"] = dz.astype(np.float32)
    # What Mitsuba's aov integrator calls depth, through the same pixel-centre rays (1 spp, no jitter).
    aov = mi.load_dict({"type": "aov", "aovs": "dd:depth"})
    a = np.array(mi.render(scene, integrator=aov, sensor=sensors["sensor_centre"], spp=1), dtype=np.float64)
    out["aov_depth"] = a[..., -1].astype(np.float32)
    print(f"input: {time.time() - t0:.1f} s", flush=True)
    n_pass = max(1, job["spp"] // PASS_SPP)
    for k in range(len(settings)):
        passes = [render(f"sensor_{k:02d}", PASS_SPP, 7919 * k + i) for i in range(n_pass)]
        h = max(1, n_pass // 2)
        out[f"truth_{k:02d}"] = np.mean(passes, 0)
        out[f"half_a_{k:02d}"] = np.mean(passes[:h], 0)[..., :3]
        out[f"half_b_{k:02d}"] = np.mean(passes[h:], 0)[..., :3] if n_pass > 1 else passes[0][..., :3]
        print(f"truth {settings[k]}: {time.time() - t0:.1f} s", flush=True)
    out["versions"] = np.array(
        json.dumps({"mitsuba": mi.__version__, "drjit": dr.__version__, "variant": job["variant"]})
    )
    np.savez(job["out"], **out)


# -- the cinelens side -------------------------------------------------------------------------------------


def _settings(geometry: str) -> list[tuple[float, float]]:
    """Every (focus mm, f-number) rendered for a geometry, in a fixed order."""
    focus = sorted({u for g, us in SCENES.values() if g == geometry for u in us})
    return [(u, n) for u in focus for n in F_STOPS]


def geometry_data(geometry: str, args, f_mm: float, gate_mm: float) -> dict:
    """A geometry's input and truths: from ``<out>/<geometry>.npz`` when its key matches, else rendered by
    Mitsuba (``--mitsuba-python``) and stored there (:func:`pack`: the input's colour and alpha float16,
    the truths float16 with :data:`TRUTH_MANTISSA_BITS`, depths float32 with :data:`DEPTH_MANTISSA_BITS`;
    of the two half-sample truths only their PSNR, the truth's noise estimate)."""
    import validation

    out = Path(args.out)
    path = out / f"{geometry}.npz"
    key = scene_key(geometry, args.res, args.spp, args.input_spp, f_mm, gate_mm)
    if path.is_file():
        with np.load(path) as z:
            if str(z["key"]) == key:
                print(f"{geometry}: inputs and truths from {path}", flush=True)
                return {k: unpack(z[k]) if z[k].dtype == np.uint8 else z[k] for k in z.files}
    if not args.mitsuba_python:
        raise SystemExit(f"{path}: missing or made for other settings; give --mitsuba-python to render it")
    settings = _settings(geometry)
    with tempfile.TemporaryDirectory() as tmp:
        job = Path(tmp) / "job.json"
        raw = Path(tmp) / "raw.npz"
        job.write_text(
            json.dumps(
                dict(
                    geometry=geometry,
                    res=args.res,
                    spp=args.spp,
                    input_spp=args.input_spp,
                    f_mm=f_mm,
                    gate_mm=gate_mm,
                    settings=settings,
                    variant=args.variant,
                    out=str(raw),
                )
            )
        )
        t0 = time.time()
        p = subprocess.run(
            [args.mitsuba_python, str(Path(__file__).resolve()), "--worker", str(job)],
            text=True,
            timeout=3600,
        )
        if p.returncode != 0:
            raise SystemExit(f"mitsuba failed on {geometry} (exit {p.returncode})")
        with np.load(raw) as z:
            r = {k: z[k] for k in z.files}
        seconds = time.time() - t0
    store = {
        "key": np.array(key),
        "versions": r["versions"],
        "seconds": np.array(seconds),
        "settings": np.array(settings),
        "input_rgb": pack(r["input_rgb"], np.float16, 10),
        "input_alpha": pack(r["input_alpha"], np.float16, 10),
        "depth_z": pack(r["depth_z"], np.float32, DEPTH_MANTISSA_BITS),
        "depth_z_nearest": pack(r["depth_z_nearest"], np.float32, DEPTH_MANTISSA_BITS),
        "convention": np.array(json.dumps(depth_convention(r))),
    }
    noise, noise_edge = [], []
    for k, (u, n) in enumerate(settings):
        a, b = r[f"half_a_{k:02d}"].astype(np.float64), r[f"half_b_{k:02d}"].astype(np.float64)
        # Two independent halves differ by twice the variance of one, four times that of their mean:
        # the mean's PSNR against the noise-free image is the halves' PSNR + 6.02 dB.
        z = unpack(store["depth_z"]).astype(np.float64)
        band = setting_band(z, u, n, f_mm, gate_mm, args.res)[0]
        noise.append(validation.psnr(a, b) + 10 * math.log10(4))
        noise_edge.append(validation.psnr(a, b, band) + 10 * math.log10(4))
        store[f"truth_{k:02d}"] = pack(r[f"truth_{k:02d}"][..., :3], np.float16, TRUTH_MANTISSA_BITS)
    store["truth_noise_psnr"] = np.array(noise)
    store["truth_noise_edge_psnr"] = np.array(noise_edge)
    out.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, **store)
    os.replace(tmp, path)
    with np.load(path) as z:
        return {k: unpack(z[k]) if z[k].dtype == np.uint8 else z[k] for k in z.files}


def round_bits(a: np.ndarray, dtype, bits: int) -> np.ndarray:
    """``a`` as ``dtype`` (float16: 10 mantissa bits, float32: 23) rounded to nearest at ``bits`` of them,
    as its unsigned-integer view (relative step 2^-bits; the rounding error's RMS is 2^-bits / sqrt(12) of
    the value; inf stays inf). Fewer bits compress better."""
    utype, full = (np.uint16, 10) if np.dtype(dtype) == np.float16 else (np.uint32, 23)
    u = np.ascontiguousarray(np.asarray(a, np.float32).astype(dtype)).view(utype)
    drop = full - bits
    if drop > 0:
        u = ((u.astype(np.uint64) + (1 << (drop - 1))) >> drop << drop).astype(utype)
    return u


def pack(a: np.ndarray, dtype, bits: int) -> np.ndarray:
    """``a`` as ``dtype`` (float16 or float32) with its mantissa rounded to ``bits`` (:func:`round_bits`),
    split into byte planes (uint8, (bytes, *shape), most significant first): the planes of the exponent
    and the high mantissa bits compress far better apart from the noisy low ones."""
    u = round_bits(a, dtype, bits)
    n = u.dtype.itemsize
    return np.stack([((u >> (8 * (n - 1 - i))) & 255).astype(np.uint8) for i in range(n)])


def unpack(planes: np.ndarray) -> np.ndarray:
    """The array that :func:`pack` made (float16 from 2 planes, float32 from 4)."""
    n = planes.shape[0]
    utype, ftype = (np.uint16, np.float16) if n == 2 else (np.uint32, np.float32)
    u = np.zeros(planes.shape[1:], utype)
    for i in range(n):
        u |= planes[i].astype(utype) << utype(8 * (n - 1 - i))
    return u.view(ftype)


def depth_convention(r: dict) -> dict:
    """How Mitsuba's depths compare, from the worker's arrays: its aov integrator's ``depth`` against the
    distance t along the pixel-centre ray and against camera z (largest relative differences), the
    largest t / z, the pixels where the box-filtered alpha and the centre ray's hit disagree by more than
    a half (a misaligned depth map would show here), and the mixed (0 < A < 1) pixels, all and those
    whose centre ray missed (Z = inf)."""
    z, t, aov = (r[k].astype(np.float64) for k in ("depth_z", "depth_t", "aov_depth"))
    hit = np.isfinite(z)
    alpha = r["input_alpha"].astype(np.float64)
    mixed = (alpha > 0.002) & (alpha < 0.998)
    return {
        "aov_vs_t_max_rel": float(np.max(np.abs(aov[hit] - t[hit]) / t[hit])),
        "aov_vs_z_max_rel": float(np.max(np.abs(aov[hit] - z[hit]) / z[hit])),
        "t_over_z_max": float(np.max(t[hit] / z[hit])),
        "alpha_vs_centre_hit_px": int(np.sum(np.abs(alpha - hit) > 0.5)),
        "mixed_px": int(np.sum(mixed)),
        "mixed_px_centre_missed": int(np.sum(mixed & ~hit)),
    }


def run_cinelens(src: Path, dst: Path, f_mm: float, n: float, u: float, gate_mm: float, split: bool):
    """``cinelens focus`` on ``src`` in this process (the command line's own parsing and file path), with
    or without the flat reader's mixed-pixel split: premultiplied RGB (H, W, 3) float64 and alpha."""
    import functools

    import cinelens.render.focus_input as focus_input
    from cinelens.cli import app
    from cinelens.image import read_exr

    original = focus_input.samples_from_image
    if not split:  # the split has no switch on the command line: the reader's default, turned off
        focus_input.samples_from_image = functools.partial(original, split_edges=False)
    try:
        app(
            args=[
                "focus",
                str(src),
                "-o",
                str(dst),
                "-F",
                f"{f_mm:g}",
                "-n",
                f"{n:g}",
                "-U",
                f"{u:g}",
                "--gate",
                f"{gate_mm:g}",
                "--depth-units",
                "mm",
                "--no-preview",
                "-q",
                "--overwrite",
            ]
        )
    except SystemExit as e:
        if e.code not in (0, None):
            raise RuntimeError(f"cinelens focus failed on {src} (exit {e.code})") from None
    finally:
        focus_input.samples_from_image = original
    img = read_exr(dst)
    px = img.pixels.astype(np.float64)
    ch = list(img.channels)
    rgb = np.stack([px[..., ch.index(c)] for c in "RGB"], -1)
    alpha = px[..., ch.index("A")] if "A" in ch else np.ones(rgb.shape[:2])
    if not img.metadata.get("alpha_premultiplied", True):
        rgb = rgb * alpha[..., None]
    return rgb, alpha


def run_defocus(args, src: Path, dst: Path, f_mm: float, n: float, u: float, gate_mm: float):
    """Blender's Defocus node on ``src`` (the tools' script, its lens matched to the fixed-fov film): RGB
    (H, W, 3) float64 and the tool's record (version, blur_max, seconds)."""
    from cinelens.image import read_exr

    rec_path = dst.with_suffix(".json")
    if not (dst.is_file() and rec_path.is_file()):
        env = {**os.environ, "FOCAL": f"{f_mm:g}"}
        env.pop("RAW", None)
        rec_path.unlink(missing_ok=True)
        p = subprocess.run(
            [
                args.blender_python,
                args.blender_tool,
                str(src),
                str(dst),
                "--focus",
                f"{u:g}",
                "--fnum",
                f"{n:g}",
                "--gate",
                f"{gate_mm:g}",
                "--json",
                str(rec_path),
            ],
            env=env,
            capture_output=True,
            text=True,
            timeout=900,
        )
        if p.returncode != 0 or not dst.is_file():
            raise RuntimeError(f"the Defocus node failed on {src}: {p.stderr[-2000:]}")
    rec = json.loads(rec_path.read_text().splitlines()[-1])
    img = read_exr(dst)
    ch = list(img.channels)
    rgb = np.stack([img.pixels[..., ch.index(c)] for c in "RGB"], -1).astype(np.float64)
    return rgb, rec


def encode_srgb(x: np.ndarray) -> np.ndarray:
    """Linear values clipped to [0, 1] -> sRGB-encoded values in [0, 1]."""
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def score(img: np.ndarray, truth: np.ndarray, band: np.ndarray) -> dict:
    """PSNR (dB) of ``img`` against ``truth`` over the frame and the edge band, linear and sRGB-encoded."""
    import validation

    s_img, s_truth = encode_srgb(img), encode_srgb(truth)
    return {
        "frame": validation.psnr(img, truth),
        "edge": validation.psnr(img, truth, band),
        "frame_srgb": validation.psnr(s_img, s_truth),
        "edge_srgb": validation.psnr(s_img, s_truth, band),
    }


def coc_px(z: np.ndarray, u: float, f_mm: float, n: float, gate_mm: float, res: int) -> np.ndarray:
    """CoC diameter (px) on the fixed-fov film, (F/n) F |1/U - 1/z| (inf depths: 1/z = 0)."""
    inv = np.where(np.isfinite(z), 1.0 / np.where(np.isfinite(z), z, 1.0), 0.0)
    return (f_mm / n) * f_mm * np.abs(1.0 / u - inv) / (gate_mm / res)


def setting_band(z: np.ndarray, u: float, n: float, f_mm: float, gate_mm: float, res: int):
    """The edge band of a setting: ``(band (H, W) bool, radius px, largest CoC diameter px)``, the band
    :func:`validation.edge_band` of the input's depth ``z`` (mm, inf where nothing is hit: put far away,
    as ``inf - inf`` is no step) with the largest CoC radius over the visible depths, at least
    :data:`MIN_BAND_PX`."""
    import validation

    hit = np.isfinite(z)
    coc_max = float(coc_px(z[hit], u, f_mm, n, gate_mm, res).max())
    r_band = max(coc_max / 2, MIN_BAND_PX)
    return validation.edge_band(np.where(hit, z, 1e12), r_band), r_band, coc_max


def targets(row: dict, suffix: str = "") -> dict:
    """The targets at one setting (PSNR rounded to 0.1 dB, as the tables show them): the split
    >= the Defocus node + 2 dB, the split >= no split, the split (and no split) >= the unblurred input,
    over the frame and in the edge band."""
    m = row["methods"]
    out = {}
    for where in ("frame", "edge"):
        key = where + suffix
        v = {name: (round(m[name][key], 1) if m.get(name) else None) for name in METHODS}
        d = v["defocus node"]
        out[f"split >= defocus + 2 ({where})"] = None if d is None else v["cinelens split"] >= d + 2.0
        out[f"split >= no split ({where})"] = v["cinelens split"] >= v["cinelens no split"]
        out[f"split >= input ({where})"] = v["cinelens split"] >= v["input"]
        out[f"no split >= input ({where})"] = v["cinelens no split"] >= v["input"]
    return out


def tables(result: dict) -> str:
    """Markdown: one table per scene (rows: its settings; the methods x frame / edge band, dB), then the
    targets' tally."""
    lines = []
    short = {
        "input": "input",
        "defocus node": "Defocus",
        "cinelens split": "split",
        "cinelens no split": "no split",
        NEAREST: "split, nearest z",
    }
    cols = (*METHODS, NEAREST)
    for scene in SCENES:
        rows = [r for r in result["rows"] if r["scene"] == scene]
        if not rows:
            continue
        geometry = rows[0]["geometry"]
        lines += [f"**{scene}** (`{geometry}`; PSNR frame / edge band, dB):", ""]
        head = " | ".join(short[m] for m in cols)
        lines += [
            f"| focus (mm) | f/ | band (px, %) | max CoC (px) | truth noise | {head} | split − Defocus |",
            "|" + " --- |" * (6 + len(cols)),
        ]
        for r in rows:
            m = r["methods"]
            cells = [f"{m[n]['frame']:.1f} / {m[n]['edge']:.1f}" if m.get(n) else "—" for n in cols]
            s, d = m["cinelens split"], m.get("defocus node")
            gain = f"{s['frame'] - d['frame']:+.1f} / {s['edge'] - d['edge']:+.1f}" if d else "—"
            band = f"{r['band_radius_px']:.1f}, {100 * r['band_fraction']:.0f}"
            noise = f"{r['truth_noise_psnr']:.1f} / {r['truth_noise_edge_psnr']:.1f}"
            lines.append(
                f"| {r['focus_mm']:g} | {r['f_number']:g} | {band} | {r['coc_max_px']:.1f} | {noise} | "
                + " | ".join(cells)
                + f" | {gain} |"
            )
        lines.append("")
    lines += ["Targets (settings where each holds, of all; PSNR rounded to 0.1 dB):", ""]
    lines += [
        "| target | linear, frame | linear, edge band | sRGB, frame | sRGB, edge band |",
        "| --- | --- | --- | --- | --- |",
    ]
    names = ["split >= defocus + 2", "split >= no split", "split >= input", "no split >= input"]
    for n in names:
        cells = []
        for suffix in ("", "_srgb"):
            for where in ("frame", "edge"):
                vals = [r["targets" + suffix][f"{n} ({where})"] for r in result["rows"]]
                vals = [v for v in vals if v is not None]
                cells.append(f"{sum(vals)}/{len(vals)}" if vals else "—")
        lines.append(f"| {n.replace('>=', '≥')} | " + " | ".join(cells) + " |")
    lines += ["", "Mean and worst per column (linear PSNR, dB, over all settings):", ""]
    lines += [
        "| | " + " | ".join(f"{short[m]} frame | {short[m]} edge" for m in cols) + " |",
        "|" + " --- |" * (1 + 2 * len(cols)),
    ]
    for stat, fn in (("mean", np.mean), ("worst", np.min)):
        cells = []
        for m in cols:
            for where in ("frame", "edge"):
                v = [r["methods"][m][where] for r in result["rows"] if r["methods"].get(m)]
                cells.append(f"{fn(v):.1f}" if v else "—")
        lines.append(f"| {stat} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def failures(result: dict, suffix: str = "") -> dict:
    """For each target, the settings where it fails (scene focus f/N)."""
    out = {}
    for r in result["rows"]:
        for name, ok in r["targets" + suffix].items():
            if ok is False:
                out.setdefault(name, []).append(f"{r['scene']} {r['focus_mm']:g} f/{r['f_number']:g}")
    return out


def worst_edge_figure(result: dict, images: dict, bands: dict, out: Path, row: dict, name: str, what: str):
    """A setting's 64 x 64 crop around the largest local error of ``cinelens split`` in its edge band, side
    by side (truth, input, Defocus node, split, no split, |split - truth| x4), as ``<name>.png`` (``what``
    heads its title); returns where it is."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cinelens.image import to_display

    k = (row["scene"], row["focus_mm"], row["f_number"])
    truth, band = images[k]["truth"], bands[k]
    err = ((np.clip(images[k]["cinelens split"], 0, 1) - np.clip(truth, 0, 1)) ** 2).sum(-1) * band
    c = 64
    h, w = err.shape
    # The 64 x 64 window with the largest error sum (integral image).
    ii = np.pad(err, ((1, 0), (1, 0))).cumsum(0).cumsum(1)
    win = ii[c:, c:] - ii[:-c, c:] - ii[c:, :-c] + ii[:-c, :-c]
    y0, x0 = np.unravel_index(int(np.argmax(win)), win.shape)
    sl = (slice(y0, y0 + c), slice(x0, x0 + c))
    cols = ["truth", "input", "defocus node", "cinelens split", "cinelens no split", "|split - truth| x4"]
    fig, axes = plt.subplots(1, len(cols), figsize=(2.3 * len(cols), 2.7))
    for ax, col in zip(axes, cols, strict=True):
        if col.startswith("|"):
            e = np.abs(np.clip(images[k]["cinelens split"], 0, 1) - np.clip(truth, 0, 1)).max(-1)
            ax.imshow(np.clip(4 * e[sl], 0, 1), cmap="magma", vmin=0, vmax=1, interpolation="nearest")
            label = col
        elif col in images[k]:
            ax.imshow(to_display(images[k][col][sl]), interpolation="nearest")
            label = col
            if col != "truth":
                s = row["methods"][col]
                label += f"\n{s['frame']:.1f} / {s['edge']:.1f} dB"
        else:
            ax.set_facecolor("0.5")
            label = col + "\n(not run)"
        ax.contour(band[sl], levels=[0.5], colors="magenta", linewidths=0.5)
        ax.set_title(label, fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(
        f"{what}: {row['scene']}, focus {row['focus_mm']:g} mm, f/{row['f_number']:g} "
        f"(crop x {x0}-{x0 + c}, y {y0}-{y0 + c}; magenta: the band's border)",
        fontsize=9,
    )
    fig.savefig(out / f"{name}.png", dpi=90, bbox_inches="tight")
    plt.close(fig)
    return {
        "scene": row["scene"],
        "focus_mm": row["focus_mm"],
        "f_number": row["f_number"],
        "crop_x": [int(x0), int(x0 + c)],
        "crop_y": [int(y0), int(y0 + c)],
    }


def overview_figure(result: dict, images: dict, out: Path) -> None:
    """The truth of every scene at f/2.8 at both of its focus distances (columns: scenes), as
    ``overview.png`` (a 128-colour palette image: it only shows what the scenes are)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    from cinelens.image import to_display

    scenes = [sc for sc in SCENES if any(r["scene"] == sc for r in result["rows"])]
    fig, axes = plt.subplots(2, len(scenes), figsize=(2.0 * len(scenes), 4.3), squeeze=False)
    for j, sc in enumerate(scenes):
        for i, u in enumerate(SCENES[sc][1]):
            ax = axes[i, j]
            k = (sc, u, F_STOPS[0])
            if k in images:
                ax.imshow(to_display(images[k]["truth"]))
            ax.set_title(f"{sc}, focus {u:g} mm", fontsize=8)
            ax.set_xticks([])
            ax.set_yticks([])
    fig.suptitle(f"the scenes: Mitsuba's thinlens truth at f/{F_STOPS[0]:g}", fontsize=9)
    fig.savefig(out / "overview.png", dpi=72, bbox_inches="tight")
    plt.close(fig)
    with Image.open(out / "overview.png") as im:
        im.convert("RGB").quantize(128).save(out / "overview.png", optimize=True)


def _commit() -> str | None:
    """The checkout's commit (short hash, "+" when the working tree differs), or None outside git."""
    import validation

    return validation._commit()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument(
        "--mitsuba-python", default=None, help="a Python with the mitsuba wheel (renders the truths)"
    )
    ap.add_argument(
        "--variant", default=VARIANT, help="Mitsuba variant (scalar_rgb: no libLLVM needed, slower)"
    )
    ap.add_argument("--blender-python", default=None, help="a Python with bpy, numpy and OpenEXR")
    ap.add_argument("--blender-tool", default=None, help="the Defocus-node script (blender_defocus.py)")
    ap.add_argument("--res", type=int, default=192)
    ap.add_argument("--spp", type=int, default=2048, help="samples per pixel of each truth")
    ap.add_argument("--input-spp", type=int, default=256, help="samples per pixel of the pin-hole input")
    ap.add_argument("--out", default=str(DOCS / "validation" / "renderers"))
    ap.add_argument("--work", default=None, help="keep the EXRs (and the Defocus node's outputs) here")
    ap.add_argument("--scenes", default=",".join(SCENES), help="comma-separated subset of the scenes")
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument(
        "--tables",
        nargs="?",
        const="",
        default=None,
        metavar="RESULTS",
        help="print the tables of a results file (default: the one in --out)",
    )
    args = ap.parse_args()
    if args.worker:
        mitsuba_worker(args.worker)
        return
    out = Path(args.out)
    if args.tables is not None:
        print(tables(json.loads(Path(args.tables or out / "results.json").read_text())))
        return
    if bool(args.blender_python) != bool(args.blender_tool):
        ap.error("--blender-python and --blender-tool go together")
    sys.path.insert(0, str(DOCS))
    import torch
    import validation

    from cinelens.image import write_exr

    torch.set_num_threads(1)  # as docs/validation.py: the processor's own default
    f_mm, gate_mm, res = validation.F_MM, validation.GATE_MM, args.res
    out.mkdir(parents=True, exist_ok=True)
    work_ctx = tempfile.TemporaryDirectory() if args.work is None else None
    work = Path(args.work) if args.work else Path(work_ctx.name)
    work.mkdir(parents=True, exist_ok=True)
    t_all = time.time()
    chosen = [s for s in args.scenes.split(",") if s]
    rows, images, bands, geo_info = [], {}, {}, {}
    previous = {}
    if not args.blender_python and (out / "results.json").is_file():
        for r in json.loads((out / "results.json").read_text()).get("rows", []):
            previous[(r["scene"], r["focus_mm"], r["f_number"])] = {**r, "key": r.get("key")}
    for geometry in dict.fromkeys(SCENES[s][0] for s in chosen):
        data = geometry_data(geometry, args, f_mm, gate_mm)
        data_key = str(data["key"])
        settings = [tuple(map(float, s)) for s in data["settings"]]
        rgb = data["input_rgb"].astype(np.float32)
        alpha = data["input_alpha"].astype(np.float32)
        z = data["depth_z"].astype(np.float64)
        hit = np.isfinite(z)
        conv = {
            **json.loads(str(data["convention"])),
            "alpha_min": float(alpha.min()),
            "alpha_max": float(alpha.max()),
            "render_seconds": float(data["seconds"]),
        }
        geo_info[geometry] = {"versions": json.loads(str(data["versions"])), **conv}
        print(geometry, geo_info[geometry], flush=True)
        src = work / f"{geometry}.exr"
        write_exr(src, {"R,G,B": rgb, "A": alpha, "Z": z.astype(np.float32)})
        src_nearest = work / f"{geometry}-nearest.exr"
        write_exr(src_nearest, {"R,G,B": rgb, "A": alpha, "Z": data["depth_z_nearest"].astype(np.float32)})
        src_defocus = work / f"{geometry}-defocus-in.exr"
        write_exr(src_defocus, {"R,G,B": rgb, "Z": np.where(hit, z, DEFOCUS_SKY_MM).astype(np.float32)})
        for k, (U, N) in enumerate(settings):
            scenes = [s for s in chosen if SCENES[s][0] == geometry and U in SCENES[s][1]]
            if not scenes:
                continue
            truth = data[f"truth_{k:02d}"].astype(np.float64)[..., :3]
            band, r_band, coc_max = setting_band(z, U, N, f_mm, gate_mm, res)
            noise_edge = float(data["truth_noise_edge_psnr"][k])
            imgs = {"truth": truth, "input": rgb.astype(np.float64)}
            seconds = {}
            alphas = {}
            for split in (True, False):
                name = "cinelens split" if split else "cinelens no split"
                t0 = time.time()
                imgs[name], alphas[name] = run_cinelens(
                    src, work / f"{geometry}-{U:g}-{N:g}-{int(split)}.exr", f_mm, N, U, gate_mm, split
                )
                seconds[name] = time.time() - t0
            t0 = time.time()
            dst = work / f"{geometry}-{U:g}-{N:g}-nearest.exr"
            imgs[NEAREST], _ = run_cinelens(src_nearest, dst, f_mm, N, U, gate_mm, True)
            seconds[NEAREST] = time.time() - t0
            rec = None
            if args.blender_python:
                t0 = time.time()
                imgs["defocus node"], rec = run_defocus(
                    args, src_defocus, work / f"{geometry}-{U:g}-{N:g}-defocus.exr", f_mm, N, U, gate_mm
                )
                seconds["defocus node"] = time.time() - t0
            split_diff = float(np.abs(imgs["cinelens split"] - imgs["cinelens no split"]).max())
            for scene in scenes:
                row = {
                    "scene": scene,
                    "geometry": geometry,
                    "focus_mm": U,
                    "f_number": N,
                    "coc_max_px": coc_max,
                    "band_radius_px": r_band,
                    "band_fraction": float(band.mean()),
                    "truth_noise_psnr": float(data["truth_noise_psnr"][k]),
                    "truth_noise_edge_psnr": noise_edge,
                    "split_vs_no_split_max_abs": split_diff,
                    # cinelens's smallest alpha where the input is opaque (A = 1): below 1 where the sky's
                    # transparency reaches an opaque pixel (rightly only where its surface is blurred).
                    "split_alpha_min_at_opaque_input": float(alphas["cinelens split"][alpha >= 0.999].min()),
                    "methods": {
                        m: (score(imgs[m], truth, band) if m in imgs else None) for m in (*METHODS, NEAREST)
                    },
                    "seconds": seconds,
                    "defocus_node": None
                    if rec is None
                    else {k2: rec.get(k2) for k2 in ("tool", "node_lens", "node_fstop", "blur_max")},
                }
                old = previous.get((scene, U, N))
                if rec is None and old and old["methods"].get("defocus node") and old["key"] == data_key:
                    # The Defocus node's scores depend only on the input and the truth: kept from the
                    # previous results of the same data when it is not run.
                    row["methods"]["defocus node"] = old["methods"]["defocus node"]
                    row["defocus_node"] = {**(old.get("defocus_node") or {}), "from": "previous results"}
                row["key"] = data_key
                row["targets"] = targets(row)
                row["targets_srgb"] = targets(row, "_srgb")
                rows.append(row)
                images[(scene, U, N)] = imgs
                bands[(scene, U, N)] = band
                m = row["methods"]
                print(
                    f"{scene:10s} {U:6g} f/{N:<4g} band {r_band:4.1f}px "
                    + "  ".join(f"{n}: {m[n]['frame']:.1f}/{m[n]['edge']:.1f}" for n in METHODS if m.get(n)),
                    flush=True,
                )
    rows.sort(key=lambda r: (list(SCENES).index(r["scene"]), r["focus_mm"], r["f_number"]))
    result = {
        "res": res,
        "spp": args.spp,
        "input_spp": args.input_spp,
        "f_mm": f_mm,
        "gate_mm": gate_mm,
        "film": "fixed-fov",
        "commit": _commit(),
        "variant": args.variant,
        "scored": "premultiplied RGB; frame/edge: docs/validation.py's psnr (linear, clipped to [0, 1]); "
        "*_srgb: the same of sRGB-encoded values",
        "edge_band": f"validation.edge_band of the input's depth z, radius max(largest CoC radius over the "
        f"visible depths, {MIN_BAND_PX} px)",
        "geometries": geo_info,
        "rows": rows,
        "seconds": time.time() - t_all,
    }
    if not rows:
        raise SystemExit("no settings scored")
    if all(r["split_vs_no_split_max_abs"] == 0 for r in rows):
        print("warning: the split made no difference anywhere: the switch did not take effect", flush=True)
    result["failures"] = failures(result)
    result["failures_srgb"] = failures(result, "_srgb")
    if not args.no_figures:
        split_edge = lambda r: r["methods"]["cinelens split"]["edge"]  # noqa: E731
        below_input = lambda r: split_edge(r) - r["methods"]["input"]["edge"]  # noqa: E731
        result["worst_edge"] = worst_edge_figure(
            result,
            images,
            bands,
            out,
            min(rows, key=split_edge),
            "worst_edge",
            "lowest edge band of cinelens",
        )
        result["worst_vs_input"] = worst_edge_figure(
            result,
            images,
            bands,
            out,
            min(rows, key=below_input),
            "worst_vs_input",
            "edge band of cinelens furthest below the input",
        )
        overview_figure(result, images, out)
    tmp = out / "results.json.tmp"
    tmp.write_text(json.dumps(result, indent=1))
    os.replace(tmp, out / "results.json")
    print(tables(result))
    if work_ctx is not None:
        work_ctx.cleanup()


if __name__ == "__main__":
    main()
