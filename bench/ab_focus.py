"""The focus stage's CPU time per 512² frame in this checkout and another one, run alternately.

Usage: ``python bench/ab_focus.py OTHER_CHECKOUT [case ...] [--rounds N]`` from this checkout's root, with
cases among ``paper`` (the paper-layout stand-in, mode paper), ``layered`` (the same, mode layered),
``paperfilm`` (mode paper on the paper film: the frame breathes), ``motion_static`` and ``motion``
(shots/motion.usda frame 24 traced at 512 px wide with first hits only, without and with its motion blur).

Each case is timed in a fresh process per checkout (``PYTHONPATH`` set to it), best of 3 in process CPU
seconds (steadier than wall time on a shared machine), the checkouts alternating ``N`` rounds, so both
see the same load. Prints one line per run. The timings of `make bench` are absolute; this is for
before / after comparisons of the same frames.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

CASES = ("paper", "layered", "paperfilm", "motion_static", "motion")

_CHILD = r"""
import dataclasses, json, os, sys, time
# An editable install's import hook would otherwise serve its own checkout whatever PYTHONPATH says.
sys.meta_path[:] = [f for f in sys.meta_path if "__editable__" not in getattr(f, "__module__", "")]
sys.path.insert(0, os.environ["PYTHONPATH"])
from pathlib import Path
import torch
from bench.bench_focus import paper_standin, paper_camera, _bank
from cinelens.camera import Shutter
from cinelens.focus import FocusProcessor
cases = sys.argv[1:]

def best(fn, n=3):
    b = float("inf")
    for _ in range(n):
        t0 = time.process_time(); fn(); b = min(b, time.process_time() - t0)
    return b

out = {}
if {"paper", "layered", "paperfilm"} & set(cases):
    buf = paper_standin(512); cam = paper_camera(512); bank = _bank(cam.lens, 512, buf)
    for m in ("paper", "layered"):
        if m in cases:
            p = FocusProcessor(mode=m, bank=bank); p(buf, cam)
            out[m] = best(lambda: p(buf, cam))
    if "paperfilm" in cases:
        b2 = _bank(cam.lens, 512, buf, film="paper")
        p = FocusProcessor(mode="paper", film="paper", bank=b2); p(buf, cam)
        out["paperfilm"] = best(lambda: p(buf, cam))
if {"motion", "motion_static"} & set(cases):
    from cinelens.render import load_shot
    from cinelens.trace import Tracer
    frame = load_shot(Path("shots/motion.usda")).frame(24.0)
    w = 512; fb = frame.camera.filmback; h = max(1, round(w * fb.height_px / fb.width_px))
    def cam(c):
        return dataclasses.replace(c, filmback=dataclasses.replace(c.filmback, width_px=w, height_px=h))
    frame = dataclasses.replace(frame, camera=cam(frame.camera), camera_open=cam(frame.camera_open),
                                camera_close=cam(frame.camera_close))
    try:  # first hits only, in checkouts whose tracer has hidden layers
        from cinelens.trace.settings import TraceSettings
        kw = {"layers": 1} if hasattr(TraceSettings(), "layers") else {}
    except ImportError:
        kw = {}
    samples = Tracer(frame, overscan_px=24, **kw).run().samples
    still = dataclasses.replace(frame.camera, shutter=Shutter(0.0, 0.0))
    p = FocusProcessor(mode="layered"); p(samples, still)
    if "motion_static" in cases:
        out["motion_static"] = best(lambda: p(samples, still))
    if "motion" in cases:
        p(samples, frame.camera)
        out["motion"] = best(lambda: p(samples, frame.camera), 2)
print(json.dumps({k: round(v, 3) for k, v in out.items()}))
"""


def _run(checkout: Path, cases: list[str]) -> dict:
    env = {**os.environ, "PYTHONPATH": str(checkout)}
    p = subprocess.run(
        [sys.executable, "-c", _CHILD, *cases], cwd=checkout, env=env, capture_output=True, text=True
    )
    if p.returncode:
        last = p.stderr.strip().splitlines()[-1] if p.stderr.strip() else f"exit {p.returncode}"
        raise SystemExit(f"{checkout}: {last}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def main(argv: list[str]) -> None:
    rounds = 2
    if "--rounds" in argv:
        k = argv.index("--rounds")
        rounds = int(argv[k + 1])
        argv = argv[:k] + argv[k + 2 :]
    if not argv:
        raise SystemExit(__doc__)
    other = Path(argv[0]).resolve()
    cases = argv[1:] or list(CASES)
    bad = [c for c in cases if c not in CASES]
    if bad:
        raise SystemExit(f"unknown case {bad[0]!r}: expected one of {', '.join(CASES)}")
    here = Path(__file__).resolve().parent.parent
    for _ in range(rounds):
        for name, root in (("this", here), ("other", other)):
            print(f"{name}: {_run(root, cases)}", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
