"""Production resolutions: the focus stage per frame from 512² to 4K, steady state, default (layered) mode.

The input is a flat RGB + Z image of the paper's scene (a sphere at 290-310 mm in front of a checkered
cube at 520-600 mm before a wall at 980 mm), one sample per pixel as ``cinelens focus`` reads a
renderer's EXR, at 55 mm f/5.6 focused at 290 mm on a 36 mm wide gate: the CoC grows with the width
(the wall's is 139 px across at 1920 wide). Each size runs one frame first (the bank is built and kept
in the process, as a sequence keeps it), then its best of a few frames is the steady state. Peak memory
is the process's resident high-water mark over those frames (input and bank included); at 4K the target
figure is that of a process of its own (input, bank from the disk cache, two frames), as a user's
``cinelens focus`` of a 4K sequence runs. Also: the four
lens settings of the paper's Table 1 at 512² against Blender's Defocus node on the same input (its times
measured on this machine when these targets were set), the 1080p frame at every full stop from f/1.4 to
f/22, and frame 1
of ``shots/highlights.usda`` traced at 1920 x 1080.
"""

from __future__ import annotations

import math
import time

import numpy as np
import torch

from bench.bench_focus import _hwm_mb, _Peak
from cinelens.camera import Camera, Filmback, Lens

GATE_MM = 36.0
SIZES = [(512, 512), (1024, 1024), (1920, 1080), (2048, 2048), (3840, 2160)]
#: Blender's Defocus node at 512² on the same input, seconds (steady state, in-process).
BLENDER_512 = {(290.0, 5.6): 1.47, (550.0, 5.6): 0.38, (980.0, 11.0): 0.19, (2000.0, 22.0): 0.09}


def paper_scene_image(width: int, height: int):
    """The paper's scene as a flat image: ``(rgb (H, W, 3) float32, depth (H, W) float32 mm)``."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    u, v = (u + 0.5) / width, (v + 0.5) / height
    depth = np.full((height, width), 980.0)
    rgb = np.stack([0.15 + 0.05 * np.sin(40 * u), 0.25 + 0.05 * np.sin(30 * v), 0.6 + 0 * u], -1)
    cube = (u > 0.40) & (u < 0.85) & (v > 0.30) & (v < 0.78)
    depth[cube] = (520.0 + 80.0 * (u - 0.40) / 0.45)[cube]
    chk = (np.floor(u * 16) + np.floor(v * 16)) % 2
    rgb[cube] = np.stack([0.2 + 0.6 * chk, 0.3 + 0 * u, 0.2 + 0.5 * (1 - chk)], -1)[cube]
    rho2 = ((u - 0.32) ** 2 + (v - 0.45) ** 2) / 0.12**2
    sph = rho2 < 1
    depth[sph] = (310.0 - 20.0 * np.sqrt(np.clip(1 - rho2, 0, None)))[sph]
    rgb[sph] = np.stack([0.45 + 0.1 * np.sin(90 * u), 0.25 + 0 * u, 0.1 + 0 * u], -1)[sph]
    return rgb.astype(np.float32), depth.astype(np.float32)


def _case(width: int, height: int, focus_mm: float = 290.0, f_number: float = 5.6, device="cpu"):
    """(samples, camera) of the flat paper-scene image at ``width x height``."""
    from cinelens.focus.image_input import samples_from_image

    cam = Camera(Lens(55.0, f_number, focus_mm), Filmback(GATE_MM, GATE_MM * height / width, width, height))
    rgb, depth = paper_scene_image(width, height)
    return samples_from_image(rgb, depth, camera=cam, device=device), cam


def _steady(samples, cam, repeat: int, device, **options) -> tuple[float, float, object]:
    """(best seconds per frame after a first frame, the first frame's seconds, the processor), with the
    default focus options but ``options`` (e.g. ``aperture_sectors=1``)."""
    from cinelens.focus import FocusProcessor
    from cinelens.render.focus_banks import cached_bank_builder

    proc = FocusProcessor(bank_builder=cached_bank_builder, **options)
    sync = torch.cuda.synchronize if str(device).startswith("cuda") else (lambda: None)
    t0 = time.perf_counter()
    proc(samples, cam)
    sync()
    first = time.perf_counter() - t0
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        proc(samples, cam)
        sync()
        best = min(best, time.perf_counter() - t0)
    return best, first, proc


def _tables(samples, cam) -> int:
    from cinelens.render.focus_banks import kept_banks

    banks = kept_banks()
    return len(banks[-1].tables) if banks else 0


def run(report) -> None:
    dev = report.device
    quick = report.quick
    sizes = [(128, 128), (256, 256)] if quick else SIZES
    times = {}
    for w, h in sizes:
        samples, cam = _case(w, h, device=dev)
        with _Peak(str(dev)) as pk:
            best, first, _ = _steady(samples, cam, 1 if w * h > 4e6 else (2 if w * h > 1e6 else 3), dev)
        times[(w, h)] = best
        target = {(512, 512): 0.25, (1920, 1080): 2.0, (3840, 2160): 8.0}.get((w, h))
        report.add(
            f"focus {w}x{h} paper scene f/5.6 @ 290 mm, layered, steady state",
            best,
            "s",
            target=target,
            note=f"first frame {first:.1f} s (bank built); {len(samples)} samples; "
            f"{_tables(samples, cam)} tables; peak RSS {pk.rss_mb / 1024:.2f} GB "
            f"(+{(pk.rss_mb - pk.base_mb) / 1024:.2f} GB over the input)",
        )
        if (w, h) in ((1920, 1080), (3840, 2160)):
            one, _, _ = _steady(samples, cam, 1 if w * h > 4e6 else 2, dev, aperture_sectors=1)
            report.add(
                f"focus {w}x{h} paper scene f/5.6 @ 290 mm, one aperture sector",
                one,
                "s",
                note=f"--aperture-sectors 1 (the default, automatic sectors: {best / one:.2f}x this)",
            )
        if (w, h) == (3840, 2160):
            own = _own_process_peak_gb(w, h, str(dev))
            report.add(
                "peak memory at 3840x2160 (its own process: input, bank and two frames)",
                own["peak_gb"],
                "GB",
                target=3.0,
                note=f"{own['input_gb']:.2f} GB before the focus stage (torch, the samples); in this "
                f"process, after the smaller sizes: {pk.rss_mb / 1024:.2f} GB "
                f"(+{(pk.rss_mb - pk.base_mb) / 1024:.2f} GB over the input)",
            )
        del samples
    if len(times) >= 3:
        n = np.array([w * h for w, h in times])
        t = np.array(list(times.values()))
        slope = float(np.polyfit(np.log(n), np.log(t), 1)[0])
        nlogn = float(np.log(n[-1] * np.log(n[-1]) / (n[0] * np.log(n[0]))) / np.log(n[-1] / n[0]))
        span = f"{sizes[0][0]}x{sizes[0][1]}..{sizes[-1][0]}x{sizes[-1][1]}"
        report.add(
            f"growth exponent of time with pixels, {span}",
            slope,
            "",
            target=nlogn,
            note="least-squares fit of log t on log N; target: N log N's exponent over the same range",
        )
    if (1024, 1024) in times and (3840, 2160) in times:
        n1, n2 = 1024 * 1024, 3840 * 2160
        report.add(
            "focus 3840x2160 / 1024x1024",
            times[(3840, 2160)] / times[(1024, 1024)],
            "x",
            target=n2 * math.log(n2) / (n1 * math.log(n1)),
            note="target: the N log N ratio",
        )
    _fstops(report, dev, quick)
    _table1(report, dev, quick)
    if not quick:
        _highlights(report, dev)


_OWN_PROCESS = r"""
import json, sys
from pathlib import Path
import torch
from bench.bench_production import _case, _steady
from bench.bench_focus import _hwm_mb
w, h, dev = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
samples, cam = _case(w, h, device=dev)
base = _hwm_mb()
_steady(samples, cam, 1, dev)
print(json.dumps({"peak_gb": _hwm_mb() / 1024, "input_gb": base / 1024}))
"""


def _own_process_peak_gb(w: int, h: int, dev: str) -> dict:
    """The peak resident memory of a process of its own that makes the ``w x h`` frame's samples and
    renders two frames of it (the bank from the disk cache, as a renderer's second shot finds it): how
    much memory a user's ``cinelens focus`` of a sequence at that size needs. (In the benchmark's process
    the smaller sizes' banks and the heap the focus stage keeps for its next frame stay resident.)"""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=str(root))
    out = subprocess.run(
        [sys.executable, "-c", _OWN_PROCESS, str(w), str(h), dev],
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


#: The f-stops of the 1080p sweep (every full stop from f/1.4 to f/22).
F_STOPS = (1.4, 2.0, 2.8, 4.0, 5.6, 8.0, 11.0, 16.0, 22.0)


def _fstops(report, dev, quick: bool) -> None:
    """The 1080p frame at every full stop from f/1.4 to f/22 (target 2 s each), and the widest against
    the narrowest (target 1.5x)."""
    w, h = (256, 144) if quick else (1920, 1080)
    got = {}
    for f in (2.0, 22.0) if quick else F_STOPS:
        samples, cam = _case(w, h, f_number=f, device=dev)
        got[f], first, _ = _steady(samples, cam, 1 if quick else 2, dev)
        one, _, _ = _steady(samples, cam, 1 if quick else 2, dev, aperture_sectors=1)
        report.add(
            f"focus {w}x{h} paper scene f/{f:g} @ 290 mm, steady state",
            got[f],
            "s",
            target=None if quick else 2.0,
            note=f"first frame {first:.1f} s (bank built); {_tables(samples, cam)} tables; one aperture "
            f"sector {one:.2f} s",
        )
    slow, fast = max(got.values()), min(got.values())
    report.add(
        f"focus {w}x{h}: slowest f-stop / fastest",
        slow / fast,
        "x",
        target=1.5,
        note=f"{slow:.2f} s (f/{max(got, key=got.get):g}) vs {fast:.2f} s (f/{min(got, key=got.get):g}); "
        f"f/2 / f/22 {got[2.0] / got[22.0]:.2f}x",
    )


def _table1(report, dev, quick: bool) -> None:
    res = 128 if quick else 512
    for (focus, f), blender in BLENDER_512.items():
        samples, cam = _case(res, res, focus_mm=focus, f_number=f, device=dev)
        best, _, _ = _steady(samples, cam, 1 if quick else 4, dev)
        report.add(
            f"focus {res}² at {focus:.0f} mm f/{f:g}, layered, steady state",
            best,
            "s",
            target=None if quick else min(blender, 0.25),
            note=f"Blender's Defocus node {blender:.2f} s on the same input; target: it, and 0.25 s at most",
        )


def _highlights(report, dev) -> None:
    from bench.bench_accuracy import _highlights_frame
    from cinelens.focus import FocusProcessor
    from cinelens.render.focus_banks import cached_bank_builder

    frame, samples, opts = _highlights_frame(1920)
    proc = FocusProcessor(opts, bank_builder=cached_bank_builder)
    proc(samples, frame.camera)
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        proc(samples, frame.camera)
        best = min(best, time.perf_counter() - t0)
    report.add(
        "focus highlights.usda frame 1 at 1920x1080, layered, steady state",
        best,
        "s",
        target=2.0,
        note=f"{len(samples)} traced samples (2 layers); peak RSS so far {_hwm_mb() / 1024:.2f} GB",
    )
