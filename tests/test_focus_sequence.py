"""``cinelens focus`` on a sequence: a Blender-style multi-part EXR sequence and a USD camera's focus pull.

The frames are written with OpenImageIO the way Blender 5 writes them (part 0 ``ViewLayer.Combined.*``,
part 1 ``ViewLayer.Depth.Z`` in metres, 1e10 where no geometry is seen), the camera with pxr
(``focusDistance`` time samples on a metre stage); the command runs through its typer entry point.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest
from typer.testing import CliRunner

from cinelens.cli.app import app
from cinelens.image import read_exr

runner = CliRunner()
W, H = 64, 48
FRAMES = (1001, 1002, 1003, 1004)
NEAR_M, FAR_M, SKY_M = 1.0, 8.0, 1e10
SKY_ROWS = 6


def blender_frame(path: Path, frame: int = 1001) -> Path:
    """A Blender 5 default multi-part EXR: a checkerboard, near on the left, far on the right, sky on top."""
    y, x = np.mgrid[0:H, 0:W]
    check = ((x // 4 + y // 4) % 2).astype(np.float32)
    rgba = np.stack([0.1 + 0.8 * check, 0.2 + 0.6 * check, np.full_like(check, 0.5), np.ones_like(check)], -1)
    rgba[..., 2] += 0.001 * (frame - 1000)  # frames differ a little, as a sequence's do
    z = np.where(x < W // 2, NEAR_M, FAR_M).astype(np.float32)
    z[:SKY_ROWS] = SKY_M
    specs = []
    for name, chans in (("ViewLayer.Combined", "RGBA"), ("ViewLayer.Depth", "Z")):
        s = oiio.ImageSpec(W, H, len(chans), oiio.FLOAT)
        s.channelnames = tuple(f"{name}.{c}" for c in chans)
        s.attribute("oiio:subimagename", name)
        s.attribute("compression", "zip")
        specs.append(s)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), specs)
    assert out.write_image(np.ascontiguousarray(rgba))
    assert out.open(str(path), specs[1], "AppendSubimage")
    assert out.write_image(np.ascontiguousarray(z[..., None]))
    out.close()
    return path


def focus_pull_camera(path: Path) -> Path:
    """A metre stage with a 100 mm f/1.4 camera whose focus is pulled from 1 m (1001) to 8 m (1004)."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.LinearUnits.meters)
    stage.SetStartTimeCode(FRAMES[0])
    stage.SetEndTimeCode(FRAMES[-1])
    stage.SetTimeCodesPerSecond(24)
    stage.SetFramesPerSecond(24)
    UsdGeom.Xform.Define(stage, "/World")
    cam = UsdGeom.Camera.Define(stage, "/World/Camera")
    cam.CreateFocalLengthAttr(1.0)  # tenths of a metre: 100 mm
    cam.CreateHorizontalApertureAttr(0.36)  # 36 mm
    cam.CreateVerticalApertureAttr(0.27)  # 27 mm: the image's 4:3
    cam.CreateFStopAttr(1.4)
    focus = cam.CreateFocusDistanceAttr()  # scene units: metres
    focus.Set(NEAR_M, FRAMES[0])
    focus.Set(FAR_M, FRAMES[-1])
    stage.GetRootLayer().Save()
    return path


@pytest.fixture
def sequence(tmp_path) -> tuple[Path, Path]:
    for f in FRAMES:
        blender_frame(tmp_path / f"beauty.{f:04d}.exr", f)
    return tmp_path, focus_pull_camera(tmp_path / "shot.usda")


def _run(*args):
    return runner.invoke(app, ["focus", *map(str, args)])


def _sharpness(img: np.ndarray, cols: slice) -> float:
    """Mean absolute horizontal gradient of the red channel below the sky: high when in focus."""
    r = img[SKY_ROWS + 4 :, cols, 0]
    return float(np.abs(np.diff(r, axis=1)).mean())


def test_focus_pull_from_a_usd_camera_on_a_blender_sequence(sequence):
    d, shot = sequence
    r = _run(d / "beauty.####.exr", "--camera", f"{shot}:/World/Camera", "-o", d / "out" / "beauty.####.exr")
    assert r.exit_code == 0, r.output
    assert (
        "cinelens: using RGB ViewLayer.Combined.R,G,B and depth ViewLayer.Depth.Z (part 1) in m" in r.output
    )
    assert re.search(r"focus: 4 frames of .*beauty\.####\.exr \(4 done, 0 skipped, 0 failed\)", r.output)
    # the USD camera's focusDistance, linearly interpolated between its samples, in mm, per frame
    want = {1001: 1000.0, 1002: 3333.333, 1003: 5666.667, 1004: 8000.0}
    sharp = {}
    for f in FRAMES:
        img = read_exr(d / "out" / f"beauty.{f:04d}.exr")
        m = img.metadata
        assert m["frame"] == f and m["focus_distance_mm"] == pytest.approx(want[f], rel=1e-5)
        assert m["focal_length_mm"] == pytest.approx(100.0) and m["f_number"] == pytest.approx(1.4)
        assert m["gate_mm"] == pytest.approx([36.0, 27.0])
        assert m["lens_source"]["focus_distance_mm"] == "camera"
        assert m["channels"]["depth"] == "ViewLayer.Depth.Z" and m["channels"]["depth_part"] == 1
        assert np.isfinite(img.pixels).all() and (d / "out" / f"beauty.{f:04d}.png").is_file()
        sharp[f] = (
            _sharpness(img.pixels, slice(4, W // 2 - 8)),
            _sharpness(img.pixels, slice(W // 2 + 8, W - 4)),
        )
    src = read_exr(d / "beauty.1001.exr")  # part 0 only: the colour
    edge = _sharpness(src.pixels, slice(4, W // 2 - 8))
    # 1001: focused on the near (left) half, which stays as sharp as the source; the far half blurs
    assert sharp[1001][0] == pytest.approx(edge, rel=0.05) and sharp[1001][1] < 0.5 * edge
    # 1004: focused on the far half; the near half blurs
    assert sharp[1004][1] == pytest.approx(edge, rel=0.05) and sharp[1004][0] < 0.5 * edge
    # the pull in between: the near half gets softer frame by frame
    assert sharp[1001][0] > sharp[1002][0] > sharp[1003][0]


def test_resume_skips_frames_done_and_redoes_the_rest(sequence):
    d, shot = sequence
    args = [d / "beauty.%04d.exr", "--camera", shot, "-o", d / "o" / "b.%04d.exr", "--psf", "disk"]
    r = _run(*args)
    assert r.exit_code == 0, r.output
    stamps = {f: (d / "o" / f"b.{f}.exr").stat().st_mtime_ns for f in FRAMES}
    r = _run(*args)  # outputs exist: refused, nothing written
    assert r.exit_code == 2 and "exist: pass --resume" in r.output
    (d / "o" / "b.1003.exr").unlink()
    blender_frame(d / "beauty.1002.exr", 1002)  # an input frame re-rendered: its output is stale
    r = _run(*args, "--resume")
    assert r.exit_code == 0, r.output
    assert "(2 done, 2 skipped, 0 failed)" in r.output
    for f in (1001, 1004):
        assert (d / "o" / f"b.{f}.exr").stat().st_mtime_ns == stamps[f]
    assert (d / "o" / "b.1003.exr").is_file()
    assert (d / "o" / "b.1002.exr").stat().st_mtime_ns != stamps[1002]
    r = _run(*args, "--resume", "--f-stop", "2.8")  # another lens: every frame again
    assert r.exit_code == 0 and "(4 done, 0 skipped, 0 failed)" in r.output, r.output
    assert read_exr(d / "o" / "b.1001.exr").metadata["f_number"] == pytest.approx(2.8)


def test_frames_option_and_constant_lens(sequence):
    d, _ = sequence
    out = d / "c" / "beauty.####.exr"
    lens = ["--focal-length", "50", "--f-stop", "4", "--focus", "2000", "--psf", "disk", "--no-preview"]
    r = _run(d / "beauty.####.exr", "--frames", "1002-1003", *lens, "-o", out)
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in (d / "c").iterdir()) == ["beauty.1002.exr", "beauty.1003.exr"]
    m = read_exr(d / "c" / "beauty.1002.exr").metadata
    assert m["focus_distance_mm"] == 2000.0 and m["gate_mm"] == pytest.approx([36.0, 27.0])
    assert m["lens_source"] == {
        "focal_length_mm": "option",
        "f_number": "option",
        "focus_distance_mm": "option",
        "gate": "default",
    }
    # one lens for every frame, one depth range: the second frame reuses the first's PSF bank
    assert "PSF banks reused for 1 of 2 frames" in r.output
    r = _run(d / "beauty.####.exr", "--frames", "1009", *lens, "-o", out)
    assert r.exit_code == 2 and "beauty.1009.exr: no such file (--frames)" in r.output


def test_every_missing_lens_value_in_one_error(sequence):
    d, _ = sequence
    r = _run(d / "beauty.1001.exr", "-o", d / "one.exr")
    assert r.exit_code == 2
    line = r.output.strip().splitlines()[-1]
    assert line == (
        f"cinelens: error: {d / 'beauty.1001.exr'}: no lens values in the file's header for --focal-length, "
        "--f-stop, --focus: give them, or --camera SHOT.usda[:/path/to/Camera]"
    )
    assert not (d / "one.exr").exists()
    r = _run(d / "beauty.1001.exr", "-o", d / "one.exr", "--focal-length", "50")
    assert r.exit_code == 2 and "header for --f-stop, --focus: give them" in r.output


def test_a_failed_frame_does_not_stop_the_others(sequence):
    d, shot = sequence
    (d / "beauty.1003.exr").write_bytes(b"not an exr")
    r = _run(d / "beauty.####.exr", "--camera", shot, "--psf", "disk", "-o", d / "f" / "beauty.####.exr")
    assert r.exit_code == 2
    assert "cinelens: failed:" in r.output and "beauty.1003.exr" in r.output
    assert "1 of 4 frames failed: 1003" in r.output and "--frames 1003 --resume" in r.output
    assert sorted(p.name for p in (d / "f").glob("*.exr")) == [f"beauty.{f}.exr" for f in (1001, 1002, 1004)]


def test_pattern_errors(sequence):
    d, shot = sequence
    r = _run(d / "beauty.####.exr", "--camera", shot, "-o", d / "single.exr")
    assert r.exit_code == 2 and "-o/--output" in r.output and "pattern" in r.output
    r = _run(d / "beauty.####.exr", "--camera", shot, "-o", d / "x" / "n.####.png")
    assert (
        r.exit_code == 2
        and "-o/--output: invalid value" in r.output
        and "a pattern ending in .exr" in r.output
    )
    r = _run(d / "beauty.1001.exr", "--camera", shot, "-o", d / "x" / "n.####.exr")
    assert r.exit_code == 2 and "a file name (the input is one file, not a pattern)" in r.output
    r = _run(d / "nothing.####.exr", "--camera", shot, "-o", d / "x" / "n.####.exr")
    assert r.exit_code == 2 and "nothing.####.exr: no file matches the pattern" in r.output
    r = _run(d / "beauty.####.exr", "--camera", d / "nope.usda", "-o", d / "x" / "n.####.exr")
    assert r.exit_code == 2 and "--camera" in r.output and "no such file" in r.output
    (d / "empty.usda").write_text("#usda 1.0\n")
    r = _run(d / "beauty.####.exr", "--camera", d / "empty.usda", "-o", d / "x" / "n.####.exr")
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.exit_code == 2 and len(lines) == 1 and "empty.usda" in lines[0], r.output
    assert not list((d / "x").glob("*.exr"))


@pytest.mark.parametrize(
    "text,frame,path",
    [
        ("a/beauty.####.exr", 12, "a/beauty.0012.exr"),
        ("a/beauty.#.exr", 12, "a/beauty.12.exr"),
        ("a/beauty.%04d.exr", 1001, "a/beauty.1001.exr"),
        ("a/beauty_%d.exr", 7, "a/beauty_7.exr"),
        ("a/beauty.####.exr", 12345, "a/beauty.12345.exr"),
        ("a/beauty.####.exr", -3, "a/beauty.-0003.exr"),
        ("v#/beauty.##.exr", 5, "v#/beauty.05.exr"),  # only the file name is a pattern
    ],
)
def test_frame_patterns(text, frame, path):
    from cinelens.render.focus_sequence import FramePattern

    assert str(FramePattern.parse(text).path(frame)) == path


def test_frame_patterns_find_the_files_on_disk(tmp_path):
    from cinelens.render.focus_sequence import FramePattern

    for name in ("b.0001.exr", "b.0010.exr", "b.12345.exr", "b.001.exr", "b.0002.exr.tmp", "c.0003.exr"):
        (tmp_path / name).write_bytes(b"")
    assert FramePattern.parse(str(tmp_path / "b.####.exr")).existing() == [1, 10, 12345]
    assert FramePattern.parse(str(tmp_path / "b.%03d.exr")).existing() == [1, 10, 12345]
    assert FramePattern.parse(str(tmp_path / "nope" / "b.####.exr")).existing() == []
    assert FramePattern.parse(str(tmp_path / "b.exr")) is None


def test_one_file_of_a_sequence_reads_the_camera_at_the_frame_in_its_name(sequence):
    from cinelens.render.focus_lens import frame_in_name

    assert [frame_in_name(n) for n in ("b.1003.exr", "b_0012.exr", "b-7.exr", "b.exr", "b1003.exr")] == [
        1003,
        12,
        7,
        None,
        None,
    ]
    d, shot = sequence
    r = _run(d / "beauty.1004.exr", "--camera", shot, "--psf", "disk", "--no-preview", "-o", d / "one.exr")
    assert r.exit_code == 0, r.output
    m = read_exr(d / "one.exr").metadata
    assert m["frame"] == 1004 and m["focus_distance_mm"] == pytest.approx(8000.0)
    r = _run(
        d / "beauty.1004.exr", "--camera", shot, "--frames", "1002", "--psf", "disk", "-o", d / "two.exr"
    )
    assert r.exit_code == 0, r.output
    assert read_exr(d / "two.exr").metadata["focus_distance_mm"] == pytest.approx(3333.333, rel=1e-5)


def test_json_names_every_frame(sequence):
    import json

    d, shot = sequence
    r = _run(d / "beauty.####.exr", "--camera", shot, "--psf", "disk", "-o", d / "j" / "b.####.exr", "--json")
    assert r.exit_code == 0, r.output
    lines = [ln for ln in r.stdout.splitlines() if ln.strip()]
    assert len(lines) == 1
    doc = json.loads(lines[0])
    assert doc["command"] == "focus" and doc["done"] == list(FRAMES) and doc["failed"] == []
    assert [f["focus_distance_mm"] for f in doc["frames"]] == pytest.approx(
        [1000, 3333.333, 5666.667, 8000], rel=1e-5
    )
    assert doc["frames"][0]["outputs"]["exr"] == str(d / "j" / "b.1001.exr")
    assert doc["chosen"] == [
        "using RGB ViewLayer.Combined.R,G,B and depth ViewLayer.Depth.Z (part 1) in m (Blender writes metres)"
    ]


def test_focus_camera_reads_the_camera_only_and_says_nothing_of_its_scene(sequence):
    """A Blender-exported stage holds a DomeLight (not rendered by ``shot render``, which says so): ``focus
    --camera`` renders nothing of the stage, so it warns of nothing there."""
    import warnings

    from pxr import Usd, UsdLux

    from cinelens.shot import read_shot
    from cinelens.shot.reader import ShotWarning

    d, shot = sequence
    stage = Usd.Stage.Open(str(shot))
    UsdLux.DomeLight.Define(stage, "/World/Sky")
    stage.GetRootLayer().Save()
    with pytest.warns(ShotWarning, match="DomeLight"):  # what shot render says of it
        read_shot(shot)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r = _run(d / "beauty.1001.exr", "--camera", shot, "-o", d / "one.exr")
    assert r.exit_code == 0, r.output
    assert "DomeLight" not in r.output and "not rendered" not in r.output
