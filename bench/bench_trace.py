"""Tracer benchmarks: the paper's scene at 512x512 and 1920x1080, a 1M-triangle mesh, deep EXR I/O."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent


def _best(fn, repeat=2):
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def sphere_mesh(radius: float, rings: int):
    """A UV sphere of 2 * (rings - 1) * 2 rings triangles (object units)."""
    from cinelens.scene.types import MeshData

    th = np.linspace(0, np.pi, rings)
    ph = np.linspace(0, 2 * np.pi, 2 * rings, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    pts = np.stack([np.sin(T) * np.sin(P), np.cos(T), np.sin(T) * np.cos(P)], -1).reshape(-1, 3) * radius
    idx = np.arange(rings * 2 * rings).reshape(rings, 2 * rings)
    a, b = idx[:-1], np.roll(idx, -1, axis=1)[:-1]
    c, d = idx[1:], np.roll(idx, -1, axis=1)[1:]
    tris = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)])
    return MeshData(pts, tris)


def run(report) -> None:
    from cinelens.samples.deepexr import read_deep_exr, write_deep_exr
    from cinelens.scene.types import Material, Primitive
    from cinelens.trace import Tracer, paper_frame
    from cinelens.trace.paper import translate

    dev = report.device
    quick = report.quick
    n = 128 if quick else 512
    frame = paper_frame(n)
    Tracer(paper_frame(32), device=dev).run()  # warm-up (imports, texture files)
    secs, res = _best(lambda: Tracer(frame, device=dev).run(), 1 if quick else 2)
    report.add(
        f"paper scene {n}x{n}: samples (adaptive AA, 2 levels, threshold 25)",
        len(res.samples),
        "",
        note="paper: about 350 000 at 512x512",
    )
    report.add(f"paper scene {n}x{n}: samples per level", "/".join(str(c) for c in res.counts), "")
    report.add(
        f"paper scene {n}x{n}: time per frame (shadows, 1 reflection bounce)",
        secs,
        "s",
        target=5.0,
        note="best of 2; 2 shared cores",
    )

    w, h = (480, 270) if quick else (1920, 1080)
    secs, res_hd = _best(lambda: Tracer(paper_frame(w, h), device=dev).run(), 1)
    report.add(f"paper scene {w}x{h}: time per frame", secs, "s", note=f"{len(res_hd.samples)} samples")

    shot = ROOT / "shots" / "potmesil1981.usda"
    if shot.exists():
        from cinelens.shot import read_shot
        from cinelens.trace import scale_frame

        fr = read_shot(shot).frame(12)
        if quick:
            fr = scale_frame(fr, 0.25)
        secs, r = _best(lambda: Tracer(fr, device=dev).run(), 1)
        report.add(
            "shots/potmesil1981.usda frame 12: time per frame",
            secs,
            "s",
            note=f"{len(r.samples)} samples, cube as a USD mesh through Embree",
        )

    rings = 180 if quick else 708
    mesh = sphere_mesh(80.0, rings)
    ntri = len(mesh.triangles)
    mframe = paper_frame(n)
    mframe.scene.primitives = [
        Primitive(0, "/World/Mesh", "mesh", {}, translate(0.0, 0.0, -550.0), Material(), mesh=mesh),
        mframe.scene.primitives[2],
    ]
    t0 = time.perf_counter()
    tr = Tracer(mframe, device=dev)
    build = time.perf_counter() - t0
    report.add(f"mesh of {ntri} triangles: Embree BVH build", build, "s")
    xs = torch.arange(n + 1, dtype=torch.float64)
    yy, xx = torch.meshgrid(xs, xs, indexing="ij")
    o, d = tr.camera.pinhole_rays(xx.flatten(), yy.flatten())
    o, d = o.float().to(tr.device), d.float().to(tr.device)
    old_threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as Tracer.run does (TraceSettings.threads)
    secs, hits = _best(lambda: tr.intersect(o, d), 2)
    torch.set_num_threads(old_threads)
    report.add(
        f"mesh of {ntri} triangles: intersection of {o.shape[0]} primary rays",
        secs,
        "s",
        target=1.0,
        note=f"{int((hits.prim == 0).sum())} rays hit the mesh",
    )
    secs, _ = _best(lambda: tr.run(), 1)
    report.add(f"mesh of {ntri} triangles: full frame {n}x{n}", secs, "s")

    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "s.exr"
        secs, _ = _best(lambda: write_deep_exr(p, res.samples), 1)
        report.add(
            f"deep EXR write ({len(res.samples)} samples, 13 channels)",
            secs,
            "s",
            note=f"{p.stat().st_size / 1e6:.1f} MB",
        )
        secs, back = _best(lambda: read_deep_exr(p), 1)
        report.add(
            "deep EXR read",
            secs,
            "s",
            note="bit-exact" if torch.equal(back.rgb, res.samples.rgb.cpu()) else "MISMATCH",
        )
