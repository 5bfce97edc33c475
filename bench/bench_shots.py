"""Whole shots at 1920 x 1080 as a user renders them, and what motion and the breathing film cost.

* ``cinelens shot render SHOT -f F -r 1920x1080 --json`` (the real command, a process of its own, the PSF
  bank cached on disk by a first run): seconds per frame with its stages (trace, focus, filters, write)
  and the process's peak memory, for focus_pull.usda frame 24, motion.usda frame 24 and highlights.usda
  frame 1 (target: 6 s a frame on average, 3 GB); with the default (automatic) aperture sectors and with
  one.
* motion.usda frame 24 at 1920 x 1080, traced once: the focus stage with its motion blur against the same
  samples without it (target 1.5x), steady state.
* The paper scene's flat frame at 1920 x 1080, f/5.6: the paper film (the frame breathes with the focus)
  against the fixed film (target 1.3x), steady state.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SHOTS = (("focus_pull", 24), ("motion", 24), ("highlights", 1))

_RUN = r"""
import json, resource, subprocess, sys
p = subprocess.run(sys.argv[1:], capture_output=True, text=True)
if p.returncode:
    sys.exit(p.stderr[-2000:])
out = json.loads(p.stdout.strip().splitlines()[-1])
out["peak_gb"] = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 2**20
print(json.dumps(out))
"""


def _render(shot: str, frame: int, res: str, out: Path, *extra: str) -> dict:
    """The command's JSON summary (a warm-up run first: the bank on disk), with its peak memory."""
    cmd = [sys.executable, "-m", "cinelens", "shot", "render", str(ROOT / "shots" / f"{shot}.usda")]
    cmd += ["-f", str(frame), "-r", res, "-o", str(out), "--overwrite", "--json", *extra]
    for _ in range(2):
        p = subprocess.run([sys.executable, "-c", _RUN, *cmd], capture_output=True, text=True, timeout=1800)
        if p.returncode:
            raise RuntimeError(p.stderr[-2000:])
    return json.loads(p.stdout.strip().splitlines()[-1])


def _shots(report, res: str) -> None:
    per = {}
    with tempfile.TemporaryDirectory() as d:
        for shot, frame in SHOTS:
            for label, extra in (("default", ()), ("one sector", ("--aperture-sectors", "1"))):
                got = _render(shot, frame, res, Path(d) / f"{shot}-{len(extra)}", *extra)
                st = got["stage_seconds"]
                total = sum(st.values())
                if label == "default":
                    per[shot] = (total, got["peak_gb"])
                report.add(
                    f"shot render {shot}.usda frame {frame} at {res}, {label}",
                    total,
                    "s",
                    note="trace {trace:.1f}, focus {focus:.1f}, filters {filters:.1f}, write {write:.1f} s; "
                    "peak {peak:.2f} GB".format(peak=got["peak_gb"], **st),
                )
    report.add(
        f"shot render at {res}: mean seconds per frame over the three shots (default)",
        sum(t for t, _ in per.values()) / len(per),
        "s",
        target=6.0,
    )
    report.add(
        f"shot render at {res}: largest peak memory (default)",
        max(m for _, m in per.values()),
        "GB",
        target=3.0,
    )


def _best(proc, samples, cam, repeat: int = 2) -> float:
    proc(samples, cam)
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        proc(samples, cam)
        best = min(best, time.perf_counter() - t0)
    return best


def _motion(report, width: int) -> None:
    from bench.bench_accuracy import traced_shot_frame
    from cinelens.focus import FocusOptions, FocusProcessor

    frame, samples, opts = traced_shot_frame("motion", 24.0, width)
    cam = frame.camera
    moving = _best(FocusProcessor(FocusOptions(**opts)), samples, cam)
    still = _best(FocusProcessor(FocusOptions(motion_blur=False, **opts)), samples, cam)
    report.add(
        f"motion.usda frame 24 at {width} px: focus with motion / without",
        moving / still,
        "x",
        target=1.5,
        note=f"{moving:.2f} s vs {still:.2f} s static, the same {len(samples)} traced samples",
    )


def _breathing(report, width: int, height: int) -> None:
    from bench.bench_production import _case
    from cinelens.focus import FocusOptions, FocusProcessor

    samples, cam = _case(width, height, 290.0, 5.6)
    # The two films in turn, best of three each (one after the other, a drift of the shared machine's
    # speed within the minute moved this ratio from 1.16 to 1.48 between two runs of the same code).
    procs = {film: FocusProcessor(FocusOptions(film=film)) for film in ("paper", "fixed-fov")}
    for proc in procs.values():
        proc(samples, cam)
    best = dict.fromkeys(procs, math.inf)
    for _ in range(3):
        for film, proc in procs.items():
            t0 = time.perf_counter()
            proc(samples, cam)
            best[film] = min(best[film], time.perf_counter() - t0)
    paper, fixed = best["paper"], best["fixed-fov"]
    report.add(
        f"paper scene {width}x{height} f/5.6: the paper film (breathing) / the fixed film",
        paper / fixed,
        "x",
        target=1.3,
        note=f"{paper:.2f} s vs {fixed:.2f} s, best of 3 each in turn",
    )


def run(report) -> None:
    if report.quick:
        _shots(report, "256x144")
        _motion(report, 256)
        _breathing(report, 256, 144)
        return
    _shots(report, "1920x1080")
    _motion(report, 1920)
    _breathing(report, 1920, 1080)
