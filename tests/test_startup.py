"""The command line's start-up: what ``--help`` and ``dof`` import, and what a warm PSF cache spares.

Each case runs a fresh interpreter (``python -X importtime`` lists every module a command imports, the
real entry point included), so nothing this test process has imported can hide an import.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
HEAVY = ("torch", "numpy", "OpenImageIO", "pxr", "scipy")


def _env(**extra) -> dict:
    env = dict(os.environ, **extra)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _imported(args: list[str], **env) -> tuple[set[str], subprocess.CompletedProcess]:
    """Top-level packages ``python -X importtime args`` imported, and the finished process."""
    out = subprocess.run(
        [sys.executable, "-X", "importtime", *args],
        capture_output=True,
        text=True,
        env=_env(**env),
        timeout=60,
    )
    names = set()
    for line in out.stderr.splitlines():
        if line.startswith("import time:") and line.count("|") == 2:
            names.add(line.rsplit("|", 1)[1].strip().split(".")[0])
    return names, out


@pytest.mark.parametrize(
    "argv",
    [
        ["--help"],
        ["dof", "--focal-length", "55", "--f-stop", "5.6,11", "--focus", "2000,290", "--criterion", "paper"],
        ["dof", "--focal-length", "55", "--f-stop", "5.6", "--focus", "2000", "--json"],
        ["focus", "--help"],
        ["psf", "--help"],
    ],
    ids=["help", "dof", "dof-json", "focus-help", "psf-help"],
)
def test_light_commands_import_no_heavy_package(argv):
    names, out = _imported(["-m", "cinelens", *argv])
    assert out.returncode == 0, out.stderr[-2000:]
    assert "cinelens" in names and "typer" in names  # the listing is real
    assert not names & set(HEAVY), f"cinelens {' '.join(argv)} imported {sorted(names & set(HEAVY))}"


def test_dof_still_computes_table_1_without_numpy():
    """The float path of the optics (no numpy loaded) gives the paper's Table 1 row."""
    names, out = _imported(
        ["-m", "cinelens", "dof", "--criterion", "paper", "-F", "55", "-n", "5.6", "-U", "2000", "--json"]
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert "numpy" not in names
    row = __import__("json").loads(out.stdout.strip().splitlines()[0])
    assert (
        round(row["near_mm"]) == 1662 and round(row["far_mm"]) == 2511 and round(row["hyperfocal_mm"]) == 9821
    )


def test_warm_psf_cache_loads_without_scipy(tmp_path):
    """scipy (a few tenths of a second to import) is needed to build PSF tables, not to load them."""
    code = (
        "import sys; from cinelens.camera import Filmback, Lens; from cinelens.focus import build_psf_bank; "
        "b = build_psf_bank(Lens(50.0, 2.8, 1000.0), Filmback(36.0, 24.0, 24, 16), 600.0, 3000.0, "
        f"cache_dir={str(tmp_path)!r}); print(len(b.tables), 'scipy' in sys.modules)"
    )
    cold = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=_env(), timeout=60
    )
    assert cold.returncode == 0, cold.stderr[-2000:]
    warm = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=_env(), timeout=60
    )
    assert warm.returncode == 0, warm.stderr[-2000:]
    n_cold, scipy_cold = cold.stdout.split()
    n_warm, scipy_warm = warm.stdout.split()
    assert scipy_cold == "True" and n_cold == n_warm  # the build did need it: the test can fail
    assert scipy_warm == "False"


def test_entry_point_ends_the_process_after_exit_handlers_and_keeps_the_exit_code():
    """``main()`` (a process of its own) runs the atexit handlers, flushes, and ends the process with
    the command's exit code, skipping the interpreter's teardown; ``main(argv)`` raises SystemExit."""
    code = (
        "import atexit, sys; from cinelens.cli import main\n"
        "atexit.register(lambda: print('handler ran', flush=True))\n"
        "try:\n    main(['--version'])\nexcept SystemExit as e:\n    print('raised', e.code)\n"
        "sys.argv = ['cinelens'] + sys.argv[1:]\n"
        "main()\n"
        "print('not reached')\n"
    )
    ok = subprocess.run(
        [sys.executable, "-c", code, "--version"], capture_output=True, text=True, env=_env(), timeout=60
    )
    assert ok.returncode == 0, ok.stderr
    assert ok.stdout.splitlines() == ["cinelens 0.1.0", "raised 0", "cinelens 0.1.0", "handler ran"]
    bad = subprocess.run(
        [sys.executable, "-c", code, "dof", "--f-stop", "x"],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=60,
    )
    assert bad.returncode == 2 and "not reached" not in bad.stdout and "handler ran" in bad.stdout
    assert bad.stderr.strip().splitlines()[-1].startswith("cinelens: error:")
