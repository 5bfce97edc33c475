"""The PSF disk cache: what an entry costs and saves, how large a shot leaves it, a first frame warm.

* Per resolution (the paper's scene lens, 55 mm f/5.6 at 290 mm, depths 270-1000 mm): the bank's cold
  build time, its entry on disk as the raw tables and as stored (floored and cropped as the splat uses
  them, ``build_psf_bank(floor=PSF_FLOOR)``), the load time, and the build seconds each stored MB saves.
* ``shots/focus_pull.usda``'s 48 frames at 1920 x 1080 (each frame's lens from the shot, the bank of the
  paper's depth range, as ``cinelens focus`` builds it in one process per frame): the cache's size after
  them with the default limit, and the bank stage's seconds per frame against an unbounded cache.
* A first frame in a process of its own with the bank on disk: ``cinelens focus`` on a 1080p flat EXR,
  whole-process wall time and its own reported focus time.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESOLUTIONS = [(512, 512), (1920, 1080), (3840, 2160)]
GATE_MM = 36.0


def _camera(width: int, height: int):
    from cinelens.camera import Camera, Filmback, Lens

    return Camera(Lens(55.0, 5.6, 290.0), Filmback(GATE_MM, GATE_MM * height / width, width, height))


def _entry_costs(report) -> None:
    from cinelens.focus import build_psf_bank
    from cinelens.focus.tables import PSF_FLOOR, floored

    for w, h in RESOLUTIONS:
        cam = _camera(w, h)
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            bank = build_psf_bank(cam.lens, cam.filmback, 270.0, 1000.0, cache=False)
            cold = time.perf_counter() - t0
            raw = sum(t.numel() * 4 for t in bank.tables)
            stored = sum(floored(t, PSF_FLOOR).numel() * 4 for t in bank.tables)
            del bank
            build_psf_bank(cam.lens, cam.filmback, 270.0, 1000.0, cache_dir=d, floor=PSF_FLOOR)
            t0 = time.perf_counter()
            again = build_psf_bank(cam.lens, cam.filmback, 270.0, 1000.0, cache_dir=d, floor=PSF_FLOOR)
            _ = [t.sum() for t in again.tables]  # every page read
            load = time.perf_counter() - t0
            on_disk = sum(p.stat().st_size for p in Path(d).iterdir())
        report.add(
            f"PSF bank {w}x{h}: cold build / load of the stored entry",
            cold,
            "s",
            note=f"load {load:.3f} s; {len(again.tables)} tables",
        )
        report.add(
            f"PSF bank {w}x{h}: entry as stored / as raw tables",
            on_disk / 1e6,
            "MB",
            note=f"raw tables {raw / 1e6:.0f} MB, floored {stored / 1e6:.1f} MB: "
            f"{raw / max(stored, 1):.0f}x smaller",
        )
        report.add(
            f"PSF bank {w}x{h}: build seconds saved per stored MB",
            (cold - load) / max(on_disk / 1e6, 1e-9),
            "s/MB",
            note=f"raw: {(cold - load) / max(raw / 1e6, 1e-9):.3g} s/MB",
        )


def _pull_lenses(width: int, height: int):
    from cinelens.shot import read_shot

    shot = read_shot(str(ROOT / "shots" / "focus_pull.usda"))
    out = []
    for f in shot.frames():
        cam = shot.camera_at(float(f)).camera
        out.append((cam.lens, _filmback(cam.filmback, width, height)))
    return out


def _filmback(fb, width: int, height: int):
    from cinelens.camera import Filmback

    return Filmback(fb.width_mm, fb.width_mm * height / width, width, height)


def _pull(report) -> None:
    from cinelens.cache_limit import CACHE_MAX_ENV, cache_limit
    from cinelens.focus.options import FocusOptions
    from cinelens.focus.processor import build_bank

    lenses = _pull_lenses(1920, 1080)
    variants = {"default limit": None, "unbounded": str(1 << 50)}
    seconds = dict.fromkeys(variants, 0.0)
    timed = 8  # frames built with both caches, alternately (the same machine load); the rest only bounded
    old = os.environ.pop(CACHE_MAX_ENV, None)
    try:
        with tempfile.TemporaryDirectory() as d:
            folders = {name: os.path.join(d, name.replace(" ", "_")) for name in variants}
            for n, (lens, fb) in enumerate(lenses):
                for name, limit in variants.items():
                    if name != "default limit" and n >= timed:
                        continue
                    os.environ.pop(CACHE_MAX_ENV, None)
                    if limit is not None:
                        os.environ[CACHE_MAX_ENV] = limit
                    t0 = time.perf_counter()
                    build_bank(lens, fb, 270.0, 1000.0, FocusOptions(cache_dir=folders[name]), "cpu")
                    if n < timed:
                        seconds[name] += time.perf_counter() - t0
            os.environ.pop(CACHE_MAX_ENV, None)
            size = sum(p.stat().st_size for p in Path(folders["default limit"]).iterdir())
            cap = cache_limit(folders["default limit"])
    finally:
        if old is not None:
            os.environ[CACHE_MAX_ENV] = old
    per_frame = {n: s / timed for n, s in seconds.items()}
    report.add(
        f"focus_pull {len(lenses)} frames at 1920x1080: cache size after, default limit",
        size / 1e9,
        "GB",
        target=2.0,
        note=f"limit here {cap / 1e9:.2f} GB; raw tables were ~0.6 GB a frame",
    )
    report.add(
        f"focus_pull frames 1-{timed} at 1920x1080: bank stage per frame, default limit / unbounded",
        per_frame["default limit"] / per_frame["unbounded"],
        "x",
        target=1.10,
        note=f"{per_frame['default limit']:.2f} vs {per_frame['unbounded']:.2f} s a frame (each frame's "
        "bank built: its focus differs), alternating",
    )


def _first_frame(report) -> None:
    import numpy as np
    import OpenImageIO as oiio

    from bench.bench_production import paper_scene_image

    with tempfile.TemporaryDirectory() as d:
        rgb, z = paper_scene_image(1920, 1080)
        img = np.concatenate([rgb, np.ones_like(z)[..., None], z[..., None]], -1).astype(np.float32)
        src = os.path.join(d, "in.exr")
        spec = oiio.ImageSpec(1920, 1080, 5, oiio.FLOAT)
        spec.channelnames = ("R", "G", "B", "A", "Z")
        out = oiio.ImageOutput.create(src)
        out.open(src, spec)
        out.write_image(img)
        out.close()
        env = dict(os.environ, CINELENS_CACHE_DIR=os.path.join(d, "cache"))
        env.pop("PYTHONDONTWRITEBYTECODE", None)  # a user's installed cinelens has its bytecode
        cmd = [sys.executable, "-m", "cinelens", "focus", src, "-o", os.path.join(d, "o.exr")]
        cmd += ["-F", "55", "-n", "5.6", "-U", "290", "--gate", "36", "--overwrite", "--depth-units", "mm"]
        runs = []
        for _ in range(3):  # the first builds the bank (and the bytecode)
            t0 = time.perf_counter()
            p = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
            wall = time.perf_counter() - t0
            m = re.search(r"PSF tables, ([0-9.]+) s", p.stdout + p.stderr)
            runs.append((wall, float(m.group(1)) if m else float("nan")))
    wall, own = min(runs[1:])
    report.add(
        "cinelens focus, one 1080p frame f/5.6 in its own process, bank on disk: whole process",
        wall,
        "s",
        target=4.0,
        note=f"cold (bank built) {runs[0][0]:.1f} s; best of 2",
    )
    report.add(
        "cinelens focus, one 1080p frame in its own process: reported focus time", own, "s", target=2.5
    )


def run(report) -> None:
    _entry_costs(report)
    _pull(report)
    _first_frame(report)
