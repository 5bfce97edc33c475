"""The frame farm: frames per minute in one process, and on a real dask farm of 1 and 2 workers.

``shots/focus_pull.usda``, 8 frames at 256 x 256, through the real CLI. The farm is a ``dask scheduler`` and
``dask worker`` processes (one thread each) started in a temporary folder of their own, the client in
another with relative paths, as on a farm over shared storage. Each worker first renders the frames once
(its imports and PSF banks warm, as they are on a farm that has been running), then the timed run
renders them again with ``--overwrite``; the time is the command's own (its JSON ``seconds``: from its
first frame sent to its last frame read back, without the client's start). In one process the same.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from tests._farm_util import Farm

ROOT = Path(__file__).resolve().parent.parent
FRAMES, RES = "1-8", "256x256"


def _render(cwd: Path, *extra: str) -> float:
    """Seconds for the shot's frames (the command's own timing), after a warm-up run."""
    args = [sys.executable, "-m", "cinelens", "shot", "render", "shots/focus_pull.usda", "--frames", FRAMES]
    args += ["-r", RES, "-o", "out", "--overwrite", "--json", *extra]
    for _ in range(2):  # warm-up, then the timed run
        p = subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=1200)
        if p.returncode != 0:
            raise RuntimeError(p.stderr[-2000:])
    return float(json.loads(p.stdout.strip().splitlines()[-1])["seconds"])


def run(report) -> None:
    n = 8
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        client = d / "client"
        shutil.copytree(ROOT / "shots", client / "shots")
        os.environ.setdefault("DASK_TEMPORARY_DIRECTORY", str(d / "dask"))
        serial = _render(client)
        name = f"shot render, {n} frames {RES}, one process"
        report.add(name, 60 * n / serial, "frames/min", better="higher", note=f"{serial:.1f} s")
        per = {}
        for workers in (1, 2):
            folder = d / f"farm{workers}"
            folder.mkdir()
            farm = Farm(folder).scheduler()
            try:
                for _ in range(workers):
                    farm.worker()
                farm.wait_for_workers(workers)
                per[workers] = _render(client, "--scheduler", farm.address)
            finally:
                farm.close()
            report.add(
                f"shot render, {n} frames {RES}, dask farm of {workers} worker(s)",
                60 * n / per[workers],
                "frames/min",
                better="higher",
                note=f"{per[workers]:.1f} s",
            )
        report.add(
            "farm: 2 workers / 1 worker (this machine has 2 cores)",
            per[1] / per[2],
            "x",
            target=1.5,
            better="higher",
        )
        report.add("farm of 1 worker / one process", serial / per[1], "x", note="the farm's own overhead")
