"""Bad shots: one-line errors naming file (line:col), prim, attribute and frame; exit code 2.

The shot fuzzing is in tests/fuzz/test_fuzz_shots.py (bounded, each case in a limited child).
"""

from __future__ import annotations

import re
import warnings

import pytest
from typer.testing import CliRunner

from cinelens.cli.app import app
from cinelens.errors import ShotError
from cinelens.shot import read_shot
from tests._shot_util import SHOTS, write_text

HEADER = """#usda 1.0
(
    metersPerUnit = 0.01
    startTimeCode = 1
    endTimeCode = 10
)
"""

CAMERA = """
def Camera "Cam"
{{
    float focalLength = 50
    float horizontalAperture = 36
    float verticalAperture = 24
{body}
}}
"""

SETTINGS = """
def RenderSettings "Settings"
{{
    rel camera = </Cam>
    uniform int2 resolution = {res}
}}
"""

BALL = """
def Sphere "Ball"
{
    double radius = 2
    double3 xformOp:translate = (0, 0, -50)
    uniform token[] xformOpOrder = ["xformOp:translate"]
}
"""


def shot_text(body: str = "", res: str = "(64, 48)", extra: str = BALL) -> str:
    return HEADER + CAMERA.format(body=body) + SETTINGS.format(res=res) + extra


def _err(tmp_path, text: str, *, name: str = "shot.usda", frames=None) -> str:
    """The message of the ShotError that reading (and evaluating) the shot raises."""
    p = write_text(tmp_path / name, text)
    with pytest.raises(ShotError) as ei:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            shot = read_shot(p)
            for f in frames or shot.frames():
                shot.frame(f)
    msg = str(ei.value)
    assert "\n" not in msg
    return msg


def _cli(args):
    return CliRunner().invoke(app, args)


def _one_line_exit_2(res):
    assert res.exit_code == 2, res.output
    err = res.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("cinelens: error: "), res.stderr
    assert "Traceback" not in res.output + res.stderr
    return err[0]


# --------------------------------------------------------------------------------------- files
def test_missing_file(tmp_path):
    with pytest.raises(ShotError, match=r"nope\.usda: no such file"):
        read_shot(tmp_path / "nope.usda")
    line = _one_line_exit_2(_cli(["shot", "info", str(tmp_path / "nope.usda")]))
    assert "no such file" in line


def test_malformed_usda_names_line_and_column(tmp_path):
    text = shot_text("    float fStop = \n    float focusDistance = 100")
    msg = _err(tmp_path, text)
    m = re.search(r"shot\.usda:(\d+):(\d+): not a valid USD shot", msg)
    assert m and int(m.group(1)) in (13, 14), msg  # at or just after the dangling "="
    line = _one_line_exit_2(_cli(["shot", "info", str(tmp_path / "shot.usda")]))
    assert re.search(r"shot\.usda:\d+:\d+:", line)
    bad_value = shot_text('    float fStop = "wide open"')
    msg = _err(tmp_path, bad_value)
    assert re.search(r"shot\.usda:13:\d+: .*fStop", msg), msg


def test_not_a_usd_file(tmp_path):
    msg = _err(tmp_path, "this is not USD at all\n", name="notusd.usda")
    assert "notusd.usda" in msg and "not a valid USD shot" in msg


def test_missing_sublayer(tmp_path):
    text = HEADER.replace("(\n", "(\n    subLayers = [@./gone.usda@]\n", 1) + CAMERA.format(body="")
    msg = _err(tmp_path, text)
    assert "missing or broken layer" in msg and "gone.usda" in msg


def test_missing_texture_names_prim_attribute_and_path(tmp_path):
    extra = (
        BALL.replace(
            'def Sphere "Ball"\n{',
            'def Sphere "Ball" (prepend apiSchemas = ["MaterialBindingAPI"])\n{\n'
            "    rel material:binding = </Looks/M>",
        )
        + """
def Scope "Looks"
{
    def Material "M"
    {
        token outputs:surface.connect = </Looks/M/S.outputs:surface>
        def Shader "S"
        {
            uniform token info:id = "UsdPreviewSurface"
            color3f inputs:diffuseColor.connect = </Looks/M/T.outputs:rgb>
            token outputs:surface
        }
        def Shader "T"
        {
            uniform token info:id = "UsdUVTexture"
            asset inputs:file = @./textures/missing.png@
            float3 outputs:rgb
        }
    }
}
"""
    )
    msg = _err(tmp_path, shot_text(extra=extra))
    assert "</Looks/M/T.inputs:file>" in msg and "frame 1" in msg
    assert "@./textures/missing.png@ not found" in msg and str(tmp_path / "textures" / "missing.png") in msg
    res = _cli(["shot", "validate", str(tmp_path / "shot.usda")])
    assert res.exit_code == 2 and "missing.png" in res.stdout


# --------------------------------------------------------------------------------------- camera
def test_no_camera(tmp_path):
    msg = _err(tmp_path, HEADER + BALL)
    assert msg.endswith("no camera: the shot has no UsdGeom.Camera prim")


def test_ambiguous_camera_lists_them(tmp_path):
    text = HEADER + CAMERA.format(body="") + CAMERA.format(body="").replace('"Cam"', '"Other"') + BALL
    msg = _err(tmp_path, text)
    assert "ambiguous camera" in msg and "/Cam" in msg and "/Other" in msg and "--camera" in msg
    ok = write_text(tmp_path / "shot.usda", text)
    assert read_shot(ok, camera="/Other").camera_path == "/Other"
    msg2 = _one_line_exit_2(_cli(["shot", "info", str(ok), "--camera", "/Ball"]))
    assert "--camera /Ball: not a Camera prim" in msg2 and "/Cam, /Other" in msg2


def test_settings_camera_not_a_camera(tmp_path):
    text = shot_text().replace("rel camera = </Cam>", "rel camera = </Ball>")
    msg = _err(tmp_path, text)
    assert "</Settings.camera>" in msg and "camera </Ball> is not a Camera prim" in msg


def test_focus_inside_focal_length_names_attribute_and_frame(tmp_path):
    body = "    float fStop = 2.8\n    float focusDistance.timeSamples = { 1: 100, 4: 4, 10: 100 }"
    msg = _err(tmp_path, shot_text(body))
    assert "</Cam.focusDistance> at frame 4:" in msg
    assert "focus distance 40 mm is at or inside the focal length 50 mm" in msg
    # at exactly the focal length too
    msg = _err(tmp_path, shot_text("    float fStop = 2.8\n    float focusDistance = 5"))
    assert "50 mm is at or inside the focal length 50 mm" in msg


def test_negative_f_stop_and_focal_length(tmp_path):
    msg = _err(
        tmp_path, shot_text("    float fStop.timeSamples = { 1: 4, 3: -1 }\n    float focusDistance = 100")
    )
    assert "</Cam.fStop> at frame 3" in msg and "invalid f-stop -1" in msg
    msg = _err(tmp_path, shot_text().replace("float focalLength = 50", "float focalLength = -35"))
    assert "</Cam.focalLength> at frame 1" in msg and "invalid focal length -35 mm" in msg


def test_shutter_close_before_open(tmp_path):
    msg = _err(tmp_path, shot_text("    double shutter:open = 0.25\n    double shutter:close = -0.25"))
    assert "</Cam.shutter:close> at frame 1" in msg and "before shutter:open 0.25" in msg


def test_resolution_over_limit(tmp_path):
    msg = _err(tmp_path, shot_text(res="(20000, 1080)"))
    assert "</Settings.resolution>" in msg and "width 20000 px is outside 1..16384" in msg
    line = _one_line_exit_2(_cli(["shot", "info", str(tmp_path / "shot.usda")]))
    assert "16384" in line


def test_focus_target_not_a_prim(tmp_path):
    msg = _err(tmp_path, shot_text("    float fStop = 2\n    rel cinelens:focusTarget = </Nobody>"))
    assert "</Cam.cinelens:focusTarget> at frame 1: target </Nobody> is not a prim" in msg
    msg = _err(tmp_path, shot_text("    float fStop = 2\n    rel cinelens:focusTarget = </Ball.radius>"))
    assert "target </Ball.radius> is not a prim" in msg


def test_focus_target_inside_focal_length(tmp_path):
    extra = BALL.replace("(0, 0, -50)", "(0, 0, -4)")
    msg = _err(
        tmp_path, shot_text("    float fStop = 2\n    rel cinelens:focusTarget = </Ball>", extra=extra)
    )
    assert "focus target </Ball> is 40 mm from the lens, at or inside the focal length 50 mm" in msg


def test_bad_cinelens_attribute(tmp_path):
    msg = _err(
        tmp_path,
        shot_text("    custom float cinelens:fade:amount.timeSamples = { 1: 0, 10: 2 }"),
        frames=[1, 10],
    )
    assert "</Cam.cinelens:fade:amount> at frame 10: invalid value 2.0: expected 0..1" in msg
    msg = _err(tmp_path, shot_text('    custom token cinelens:psf:model = "bokeh"'))
    assert "expected one of lommel, disk, gaussian, polygon" in msg
    msg = _err(tmp_path, shot_text('    custom string cinelens:aperture:blades = "six"'))
    assert "</Cam.cinelens:aperture:blades>" in msg and "expected int" in msg


def test_error_names_the_sublayer_that_authored_the_value(tmp_path):
    write_text(tmp_path / "base.usda", HEADER + CAMERA.format(body="    float fStop = -2"))
    text = HEADER.replace("(\n", "(\n    subLayers = [@./base.usda@]\n", 1) + SETTINGS.format(res="(8, 8)")
    msg = _err(tmp_path, text)
    assert msg.startswith(str(tmp_path / "base.usda")) or msg.startswith("base.usda") or "base.usda:" in msg


def test_validate_lists_every_problem_and_exits_2(tmp_path):
    body = (
        "    float fStop = -1\n    double shutter:open = 1\n    double shutter:close = 0\n"
        "    custom float cinelens:fade:amount = 3\n    rel cinelens:focusTarget = </Nope>"
    )
    extra = BALL.replace("double radius = 2", "double radius = -2")
    p = write_text(tmp_path / "shot.usda", shot_text(body, extra=extra))
    res = _cli(["shot", "validate", str(p)])
    assert res.exit_code == 2
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("problem: ")]
    text = "\n".join(lines)
    for needle in (
        "</Cam.fStop> at frames 1-10",
        "</Cam.shutter:close> at frames 1-10",
        "</Cam.cinelens:fade:amount>",
        "</Cam.cinelens:focusTarget>",
        "</Ball.radius> at frames 1-10",
        # the focus the camera is left with (no target, no focusDistance), checked despite the bad f-stop
        "</Cam.focusDistance> at frames 1-10: focus distance 0 mm",
    ):
        assert needle in text, text
    assert len(lines) == 6
    assert "6 problems" in res.stderr
    ok = _cli(["shot", "validate", str(SHOTS / "potmesil1981.usda")])
    assert ok.exit_code == 0 and ok.stdout.startswith("ok: ")


def test_frames_option_errors(tmp_path):
    line = _one_line_exit_2(_cli(["shot", "info", str(SHOTS / "focus_pull.usda"), "--frames", "40-60"]))
    assert "--frames" in line and "1-48" in line
    line = _one_line_exit_2(_cli(["shot", "info", str(SHOTS / "focus_pull.usda"), "--frames", "ten"]))
    assert "--frames: invalid value 'ten'" in line


# --------------------------------------------------------------------------------------- textures, units
def test_validate_opens_textures_and_warns_on_unit_mismatch(tmp_path):
    import shutil

    shutil.copytree(SHOTS / "textures", tmp_path / "textures")
    (tmp_path / "textures" / "wrinkle.png").write_bytes(b"\x89PNG\r\n\x1a\n but not really a PNG")
    (tmp_path / "scene").mkdir()
    scene = (
        (SHOTS / "scene" / "potmesil_scene.usda")
        .read_text()
        .replace("metersPerUnit = 0.01", "metersPerUnit = 1")
    )
    write_text(tmp_path / "scene" / "potmesil_scene.usda", scene)
    write_text(tmp_path / "shot.usda", (SHOTS / "fade.usda").read_text())
    res = _cli(["shot", "validate", str(tmp_path / "shot.usda"), "--frames", "1"])
    assert res.exit_code == 2
    assert "wrinkle.png: texture cannot be read" in res.stdout
    assert "metersPerUnit 1 differs from the shot's 0.01" in res.stderr


def test_a_texture_cut_inside_its_header_is_one_line_with_no_libpng_text(tmp_path):
    """libpng prints its own message when a PNG's header is cut short (found by make fuzz: the texture
    truncated to 19 bytes); the native text is captured, and cinelens's line is all stderr holds."""
    import os
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    for sub in ("textures", "scene"):
        shutil.copytree(SHOTS / sub, tmp_path / sub)
    png = tmp_path / "textures" / "wrinkle.png"
    png.write_bytes(png.read_bytes()[:19])
    shutil.copy(SHOTS / "potmesil1981.usda", tmp_path / "shot.usda")
    exe = Path(sys.executable).with_name("cinelens")
    args = [str(exe), "trace", str(tmp_path / "shot.usda"), "-o", str(tmp_path / "out"), "--scale", "0.125"]
    env = dict(os.environ, CINELENS_CACHE_DIR=str(tmp_path / "cache"))
    res = subprocess.run([*args, "--aa-levels", "0"], capture_output=True, text=True, env=env, timeout=120)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cinelens: error: texture "), res.stderr
    assert "wrinkle.png: cannot read" in lines[0]
