"""A first day's rough edges, through the real command line: short lens flags on ``focus``, every bad
flag named as the flag, ``-q`` on the filters."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from cinelens.image import write_exr


@pytest.fixture
def beauty(tmp_path):
    write_exr(
        tmp_path / "in.exr",
        {"R,G,B": np.full((8, 12, 3), 0.25, np.float32), "Z": np.full((8, 12), 900.0, np.float32)},
    )
    return tmp_path / "in.exr"


def _run(cinelens_exe, *args):
    return subprocess.run([*cinelens_exe, *map(str, args)], capture_output=True, text=True, timeout=300)


def test_focus_takes_the_short_lens_flags_of_dof_and_psf(cinelens_exe, beauty):
    out = beauty.parent / "o.exr"
    p = _run(cinelens_exe, "focus", beauty, "-o", out, "-F", "50", "-n", "4", "-U", "1000", "--gate", "36")
    assert p.returncode == 0, p.stderr
    assert out.is_file()


@pytest.mark.parametrize(
    ("args", "flag"),
    [
        (["--psf", "bogus"], "--psf: invalid value 'bogus'"),  # before the missing lens
        (
            ["--focal-length", "50", "--f-stop", "4", "--focus", "30", "--gate", "36"],
            "--focus: invalid value '30'",
        ),
    ],
)
def test_focus_names_the_flag_of_a_bad_value(cinelens_exe, beauty, args, flag):
    p = _run(cinelens_exe, "focus", beauty, "-o", beauty.parent / "o.exr", *args)
    assert p.returncode == 2
    assert flag in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr


def test_fade_says_what_color_wants(cinelens_exe, beauty):
    p = _run(
        cinelens_exe,
        "filter",
        "fade",
        beauty,
        "-o",
        beauty.parent / "o.exr",
        "--level",
        "0.5",
        "--color",
        "red",
    )
    assert p.returncode == 2
    assert "--color: invalid value 'red': expected one number or three numbers R,G,B" in p.stderr, p.stderr


@pytest.mark.parametrize(
    "command",
    [["star"], ["diffraction", "--size", "31"], ["fade", "--level", "0.5"], ["distort", "--k1", "-0.1"]],
)
def test_filters_are_quiet_with_q(cinelens_exe, beauty, command):
    out = beauty.parent / "o.exr"
    p = _run(cinelens_exe, "filter", command[0], beauty, "-o", out, *command[1:], "-q")
    assert p.returncode == 0, p.stderr
    assert p.stdout == "" and out.is_file()


def test_validate_of_a_missing_shot_is_the_one_error_line_every_command_gives(cinelens_exe, tmp_path):
    p = _run(cinelens_exe, "shot", "validate", tmp_path / "nosuch.usda")
    assert p.returncode == 2
    assert p.stdout == ""
    assert p.stderr.strip().splitlines() == [f"cinelens: error: {tmp_path / 'nosuch.usda'}: no such file"]
    j = _run(cinelens_exe, "shot", "validate", tmp_path / "nosuch.usda", "--json")  # still an object
    assert j.returncode == 2 and "no such file" in j.stdout and '"ok": false' in j.stdout
