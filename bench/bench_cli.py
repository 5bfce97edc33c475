"""The command line's own overhead: start-up, imports and the PSF bank around one 512^2 ``cinelens focus``.

Every figure is the wall time of a fresh interpreter (``sys.executable -m cinelens ...`` or ``-c``), the
way a user or a farm runs the command: the median of a few runs, on a shared machine (read them as
upper bounds). The input is a synthetic flat EXR (R, G, B + Z in mm, written with OpenImageIO): a
sloping ground from 400 mm to 6 m under a background at 8 m, with a sphere at 900 mm; the lens is
50 mm at f/2.8 focused at 1.2 m on a 36 mm gate. The PSF cache is pointed (``CINELENS_CACHE_DIR``)
at an empty folder for the cold runs and left filled for the warm ones.

The focus pull: the PSF banks of shots/focus_pull.usda's 48 frames (55 mm f/5.6, 290 -> 980 mm) at the
same raster, through the sequence's in-process builder, with each ``reuse`` mode of
:func:`cinelens.focus.psf_bank.build_psf_bank` (no disk cache).

The breakdown comes from one instrumented process (the same ``cinelens focus`` through
:func:`cinelens.cli.main`, with the stages timed around it): interpreter, ``import torch`` alone,
the rest of the imports, reading, the PSF bank (built cold / loaded warm), the accumulation and the
EXR write. The start-up share is (interpreter + imports) / the whole command.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RES = 512
LENS = ["--focal-length", "50", "--f-stop", "2.8", "--focus", "1200", "--gate", "36", "--depth-units", "mm"]


def write_input(path: Path, res: int = RES) -> Path:
    """The synthetic flat EXR (R, G, B, Z in mm) at ``res x res``; returns ``path``."""
    import numpy as np

    from cinelens.image.io import write_exr

    v, u = np.mgrid[0:res, 0:res].astype(np.float64) / res
    z = np.full((res, res), 8000.0)
    ground = v > 0.45
    z[ground] = 400.0 / np.clip((v[ground] - 0.45) / 0.55, 400.0 / 6000.0, 1.0)
    rho2 = ((u - 0.5) ** 2 + (v - 0.55) ** 2) / 0.15**2
    sph = rho2 < 1
    z[sph] = 900.0 - 120.0 * np.sqrt(1 - rho2[sph])
    chk = ((np.floor(u * 24) + np.floor(v * 24)) % 2).astype(np.float64)
    rgb = np.stack([0.2 + 0.6 * chk, 0.3 + 0.2 * u, 0.5 - 0.3 * v], -1)
    rgb[sph] = [0.8, 0.35, 0.1]
    rgb[(u * 40 % 1 < 0.08) & (v < 0.3)] = 6.0  # a few highlights
    write_exr(path, {"R,G,B": rgb.astype(np.float32), "Z": z.astype(np.float32)})
    return path


def _env(cache: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT), CINELENS_CACHE_DIR=str(cache))
    env.setdefault("OMP_NUM_THREADS", "2")
    return env


def wall(args: list[str], env: dict, runs: int = 3, prepare=None) -> float:
    """Median wall time of ``python args`` over ``runs`` fresh processes, s (``prepare()`` before each)."""
    times = []
    for _ in range(runs):
        if prepare is not None:
            prepare()
        t0 = time.perf_counter()
        subprocess.run([sys.executable, *args], env=env, check=True, capture_output=True)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


#: The instrumented process: the real ``cinelens focus`` through cinelens.cli.main, stages timed.
_PROBE = r"""
import json, sys, time
t = {"start": time.perf_counter()}
import torch
t["torch"] = time.perf_counter()
import cinelens.cli
t["cli"] = time.perf_counter()
import cinelens.render.focus_banks as banks
import cinelens.render.focus_files as files
import cinelens.render.focus_input as inputs
import cinelens.render.focus_sequence
import cinelens.image.io as io
t["focus_imports"] = time.perf_counter()
spent = {"bank": 0.0, "write": 0.0, "read": 0.0}
def timed(name, fn):
    def wrapper(*a, **k):
        t0 = time.perf_counter()
        try:
            return fn(*a, **k)
        finally:
            spent[name] += time.perf_counter() - t0
    return wrapper
banks.build_bank = timed("bank", banks.build_bank)
files.write_exr = timed("write", files.write_exr)
files.write_png = timed("write", files.write_png)
inputs.read_exr_parts = timed("read", inputs.read_exr_parts)
t0 = time.perf_counter()
try:
    cinelens.cli.main(sys.argv[1:])
except SystemExit as e:
    assert not e.code, e.code
t["command"] = time.perf_counter() - t0
print(json.dumps({"torch": t["torch"] - t["start"], "cli": t["cli"] - t["torch"],
    "focus_imports": t["focus_imports"] - t["cli"], "command": t["command"], **spent}))
"""


def probe(args: list[str], env: dict, prepare=None, runs: int = 3) -> dict:
    """Median of each stage of the instrumented process over ``runs`` runs, s."""
    rows = []
    for _ in range(runs):
        if prepare is not None:
            prepare()
        out = subprocess.run(
            [sys.executable, "-c", _PROBE, *args], env=env, check=True, capture_output=True, text=True
        )
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    return {k: statistics.median(r[k] for r in rows) for k in rows[0]}


def focus_pull_mm(frame: int) -> float:
    """shots/focus_pull.usda's focus distance, mm: 1/d = (1 - e)/29 + e/98 cm, e = smoothstep((f - 8)/32)."""
    x = min(max((frame - 8) / 32.0, 0.0), 1.0)
    e = x * x * (3.0 - 2.0 * x)
    return 10.0 / ((1.0 - e) / 29.0 + e / 98.0)


def pull_banks(res: int, mode: str, frames=range(1, 49)) -> tuple[float, int, int]:
    """The PSF banks of the focus pull's frames through the sequence's in-process builder (no disk
    cache): (seconds, tables reused, tables in all)."""
    from cinelens.camera import Filmback, Lens
    from cinelens.focus import FocusOptions
    from cinelens.render import focus_banks

    focus_banks.clear_banks()
    opts = FocusOptions(psf_options={"cache": False, "reuse": mode})
    fb = Filmback(30.0, 30.0, res, res)
    t0, reused, total = time.perf_counter(), 0, 0
    for f in frames:
        bank = focus_banks.cached_bank_builder(
            Lens(55.0, 5.6, focus_pull_mm(f)), fb, 290.0, 980.0, opts, "cpu"
        )
        reused += int(bank.params.get("reused_tables", 0))
        total += len(bank.tables)
    focus_banks.clear_banks()
    return time.perf_counter() - t0, reused, total


def run(report) -> None:
    runs = 2 if report.quick else 3
    with tempfile.TemporaryDirectory(prefix="cinelens-bench-cli-") as tmp:
        tmp = Path(tmp)
        cache = tmp / "psf"
        env = _env(cache)
        src = write_input(tmp / "beauty.exr", 128 if report.quick else RES)
        focus = ["-m", "cinelens", "focus", str(src), "-o", str(tmp / "out.exr"), "--overwrite", *LENS]

        def cold():
            for p in cache.glob("*"):
                p.unlink()

        interp = wall(["-c", "pass"], env, runs)
        torch_s = wall(["-c", "import torch"], env, runs)
        cli_s = wall(["-c", "import cinelens.cli"], env, runs)
        help_s = wall(["-m", "cinelens", "--help"], env, runs)
        dof_s = wall(
            ["-m", "cinelens", "dof", "--focal-length", "55", "--f-stop", "5.6", "--focus", "2000"], env, runs
        )
        focus_cold = wall(focus, env, runs, prepare=cold)
        focus_warm = wall(focus, env, runs)
        report.add("python -c pass", interp, "s", note="the interpreter alone")
        report.add("python -c 'import torch'", torch_s, "s", note="torch's own start-up: cannot be cut")
        report.add("python -c 'import cinelens.cli'", cli_s, "s", target=0.5, note="what --help needs")
        report.add("cinelens --help", help_s, "s", target=0.6)
        report.add("cinelens dof (Table 1 row)", dof_s, "s", target=0.6, note="no torch, no numpy")
        res = 128 if report.quick else RES
        report.add(f"cinelens focus {res}^2 flat EXR, cold PSF cache", focus_cold, "s")
        report.add(f"cinelens focus {res}^2 flat EXR, warm PSF cache", focus_warm, "s")

        pc = probe(focus[2:], env, prepare=cold, runs=runs)
        pw = probe(focus[2:], env, runs=runs)
        startup = interp + pw["torch"] + pw["cli"] + pw["focus_imports"]
        for name, p in (("cold", pc), ("warm", pw)):
            report.add(f"  {name}: bank (build / load from disk)", p["bank"], "s")
            report.add(f"  {name}: read the EXR", p["read"], "s")
            report.add(f"  {name}: write EXR + PNG preview", p["write"], "s")
            rest = p["command"] - p["bank"] - p["read"] - p["write"]
            report.add(f"  {name}: the rest of the command (the accumulation)", rest, "s")
        report.add("  imports: torch", pw["torch"], "s")
        report.add("  imports: cinelens.cli (after torch)", pw["cli"], "s")
        report.add("  imports: cinelens.render.focus_* + image.io (after both)", pw["focus_imports"], "s")
        for name, total in (("cold", focus_cold), ("warm", focus_warm)):
            report.add(
                f"start-up share of focus, {name} cache",
                100.0 * startup / total,
                "%",
                note=f"interpreter + imports {startup:.2f} s of {total:.2f} s",
            )
        pull_res = 128 if report.quick else RES
        for mode in ("off", "near", "reindex"):
            secs, reused, total = pull_banks(pull_res, mode)
            report.add(
                f"focus pull {pull_res}^2, 48 frames: PSF banks, reuse={mode}",
                secs / 48,
                "s/frame",
                note=f"{reused} of {total} tables reused (shots/focus_pull.usda's lens, depths 290-980 mm)",
            )
        own = pw["cli"] + pw["focus_imports"]
        report.add(
            "cinelens's own share of the imports", own, "s", note="imports beyond the interpreter and torch"
        )


if __name__ == "__main__":  # pragma: no cover - ``python -m bench --only cli`` is the way in
    from bench.__main__ import Report

    run(Report("cli", quick="--quick" in sys.argv))
