"""Whole-shot rendering: ``shots/focus_pull.usda`` at 512x512, 48 frames, serial and on 2 workers.

Runs the real command (``python -m cinelens shot render ... --json``) so the figures include
everything a user waits for: reading the shot, tracing, focusing, filtering, writing, the contact
sheet and the preview.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SHOT = ROOT / "shots" / "focus_pull.usda"


def _render(out: Path, resolution: str, frames: str, workers: int, device: str) -> dict:
    cmd = [
        sys.executable,
        "-m",
        "cinelens",
        "shot",
        "render",
        str(SHOT),
        "-o",
        str(out),
        "--resolution",
        resolution,
        "--frames",
        frames,
        "--overwrite",
        "--json",
        "--device",
        device,
    ]
    if workers:
        cmd += ["--workers", str(workers)]
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if p.returncode != 0:
        raise RuntimeError(f"render failed ({p.returncode}): {p.stderr[-2000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def run(report) -> None:
    resolution, frames = ("128x128", "1-4") if report.quick else ("512x512", "1-48")
    n = 4 if report.quick else 48
    with tempfile.TemporaryDirectory() as tmp:
        serial = _render(Path(tmp) / "serial", resolution, frames, 0, report.device)
        report.add(
            f"focus_pull {resolution} x {n} frames, serial: wall time",
            serial["seconds"],
            "s",
            target=None if report.quick else 180.0,
            note="target < 3 minutes",
        )
        stages = serial["stage_seconds"]
        for stage in ("shot", "trace", "focus", "filters", "write"):
            if stage in stages:
                report.add(f"  stage {stage}: per frame", stages[stage] / n, "s")
        samples = [f["samples"] for f in serial["frames"] if f["status"] == "rendered"]
        report.add("  samples per frame (mean)", sum(samples) / max(1, len(samples)), "")
        farm = _render(Path(tmp) / "farm", resolution, frames, 2, report.device)
        report.add(f"focus_pull {resolution} x {n} frames, --workers 2: wall time", farm["seconds"], "s")
        report.add(
            "  speed-up of --workers 2 over serial",
            serial["seconds"] / farm["seconds"],
            "x",
            note="2 cores; each worker single-threaded",
        )
