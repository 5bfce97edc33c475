"""An output that is an input (the same path, a hard link or a symbolic link to it) is refused, through
the real command line: one error line, exit code 2, and the input's bytes untouched."""

from __future__ import annotations

import hashlib
import os
import subprocess

import numpy as np
import pytest

from cinelens.image import write_exr

LENS = ["--focal-length", "50", "--f-stop", "4", "--focus", "1000", "--gate", "36"]


@pytest.fixture
def beauty(tmp_path):
    """A flat RGB + Z EXR, with a hard link and a symbolic link to it."""
    img = np.full((12, 16, 3), 0.25, np.float32)
    path = tmp_path / "in.exr"
    write_exr(path, {"R,G,B": img, "Z": np.full((12, 16), 2000.0, np.float32)})
    os.link(path, tmp_path / "hard.exr")
    os.symlink(path, tmp_path / "soft.exr")
    return path


def _digest(path) -> str:
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


def _refused(cinelens_exe, args, protected, flag):
    before = {p: _digest(p) for p in protected}
    p = subprocess.run([*cinelens_exe, *map(str, args)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 2, (p.returncode, p.stdout, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and flag in lines[0] and "would overwrite it" in lines[0], p.stderr
    assert {q: _digest(q) for q in protected} == before


@pytest.mark.parametrize("name", ["in.exr", "hard.exr", "soft.exr"])
def test_focus_refuses_to_write_over_its_input(cinelens_exe, beauty, name):
    out = beauty.parent / name
    _refused(cinelens_exe, ["focus", beauty, "-o", out, *LENS], [beauty], "-o/--output")


def test_focus_refuses_a_preview_or_deep_output_over_its_input(cinelens_exe, beauty):
    other = beauty.parent / "out.exr"
    for flag in ("--preview", "--deep-out"):
        _refused(cinelens_exe, ["focus", beauty, "-o", other, flag, beauty, *LENS], [beauty], flag)
    assert not other.exists()


@pytest.mark.parametrize(
    "command",
    [
        ["filter", "star"],
        ["filter", "diffraction"],
        ["filter", "fade", "--level", "0.5"],
        ["filter", "distort", "--k1", "-0.1"],
    ],
)
def test_filters_refuse_to_write_over_their_input(cinelens_exe, beauty, command):
    out = beauty.parent / "soft.exr"  # a symbolic link to the input
    _refused(cinelens_exe, [*command[:2], beauty, "-o", out, *command[2:]], [beauty], "-o/--output")


def test_dissolve_refuses_an_output_frame_that_is_an_input_frame(cinelens_exe, tmp_path):
    for i in range(1, 4):
        write_exr(tmp_path / f"a.{i:04d}.exr", {"R,G,B": np.full((4, 6, 3), 1.0, np.float32)})
        write_exr(tmp_path / f"b.{i:04d}.exr", {"R,G,B": np.full((4, 6, 3), 4.0, np.float32)})
    inputs = sorted(tmp_path.glob("*.exr"))
    args = ["filter", "dissolve", tmp_path / "a.####.exr", tmp_path / "b.####.exr", "--overlap", "1"]
    _refused(cinelens_exe, [*args, "-o", tmp_path / "a.####.exr"], inputs, "-o/--output")
