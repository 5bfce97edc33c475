"""Frame EXRs as compositing tools read them: the standard OpenEXR attributes (checked with
``oiiotool --info -v`` and in the file's own header), Z in scene units, Nuke's forward motion
vectors on a moving sphere, and the preview GIF's timing."""

from __future__ import annotations

import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest
import torch
from PIL import Image
from typer.testing import CliRunner

from cinelens.cli.app import app
from cinelens.image import read_exr
from cinelens.image.cryptomatte import layer_key
from cinelens.image.exr_header import REC709_CHROMATICITIES, frames_per_second, standard_attributes
from cinelens.image.preview import animated_preview, gif_delays
from cinelens.shot import read_shot
from cinelens.trace import resize_frame
from tests.test_render import FOCUS_PULL, ROOT

MOTION = ROOT / "shots" / "motion.usda"
runner = CliRunner()


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    out = tmp_path_factory.mktemp("conventions")
    r = runner.invoke(
        app, ["shot", "render", str(FOCUS_PULL), "-o", str(out), "--frames", "1", "--resolution", "24x24"]
    )
    assert r.exit_code == 0, r.output
    return out / "focus_pull.0001.exr"


def _oiiotool() -> str | None:
    """The oiiotool of this Python environment (OpenImageIO's wheel installs it beside python)."""
    exe = Path(sys.executable).parent / "oiiotool"
    return str(exe) if exe.is_file() else shutil.which("oiiotool")


def test_oiiotool_shows_the_standard_attributes_and_the_cryptomatte(rendered):
    tool = _oiiotool()
    if tool is None:
        pytest.skip("oiiotool is not installed in this environment")
    info = subprocess.run(
        [tool, "--info", "-v", str(rendered)], capture_output=True, text=True, check=True
    ).stdout
    lines = {
        ln.split(": ", 1)[0].strip(): ln.split(": ", 1)[1].strip() for ln in info.splitlines() if ": " in ln
    }
    channels = lines["channel list"].split(", ")
    for c in (
        "Z",
        "depth.mm",
        "forward.u",
        "forward.v",
        "motion.x",
        "id",
        "CryptoObject00.R",
        "CryptoObject02.A",
    ):
        assert c in channels, c
    assert lines["framesPerSecond"] == "24/1 (24)"
    assert lines["chromaticities"] == "0.64, 0.33, 0.3, 0.6, 0.15, 0.06, 0.3127, 0.329"
    assert len(lines["worldToCamera"].split(", ")) == 16 and len(lines["worldToNDC"].split(", ")) == 16
    assert float(lines["screenWindowWidth"]) == pytest.approx(30.0 / 55.0, rel=1e-5)  # gate / focal length
    assert lines["screenWindowCenter"] == "0, 0" and lines["PixelAspectRatio"] == "1"
    key = f"cryptomatte/{layer_key()}"
    assert lines[f"{key}/name"] == '"CryptoObject"'
    assert lines[f"{key}/hash"] == '"MurmurHash3_32"'
    assert lines[f"{key}/conversion"] == '"uint32_to_float32"'
    assert '"/World/Geo/BrownSphere":' in lines[f"{key}/manifest"]
    assert lines["cinelens:depth_units"] == '"cm"'


def _exr_header(path: Path) -> dict[str, tuple[str, bytes]]:
    """The attributes of a single-part EXR's header, straight from the file: name -> (type, bytes)."""
    b = path.read_bytes()
    assert b[:4] == b"\x76\x2f\x31\x01"
    i, out = 8, {}
    while b[i] != 0:
        j = b.index(b"\0", i)
        k = b.index(b"\0", j + 1)
        (size,) = struct.unpack("<i", b[k + 1 : k + 5])
        out[b[i:j].decode()] = (b[j + 1 : k].decode(), b[k + 5 : k + 5 + size])
        i = k + 5 + size
    return out


def test_the_file_carries_them_under_their_openexr_names_and_types(rendered):
    h = _exr_header(rendered)
    for name, kind in (
        ("worldToCamera", "m44f"),
        ("worldToNDC", "m44f"),
        ("framesPerSecond", "rational"),
        ("chromaticities", "chromaticities"),
        ("screenWindowWidth", "float"),
        ("screenWindowCenter", "v2f"),
        ("pixelAspectRatio", "float"),
        (f"cryptomatte/{layer_key()}/manifest", "string"),
    ):
        assert h[name][0] == kind, (name, h[name][0])
    assert struct.unpack("<iI", h["framesPerSecond"][1]) == (24, 1)
    np.testing.assert_allclose(struct.unpack("<8f", h["chromaticities"][1]), REC709_CHROMATICITIES, rtol=1e-6)


def _camera():
    frame = resize_frame(read_shot(FOCUS_PULL).frame(1.0), 24, 24)
    return frame.camera


def test_the_matrices_project_as_the_camera_does(rendered):
    cam = _camera()
    mpu = 10.0  # the shot is in centimetres
    spec = oiio.ImageInput.open(str(rendered))
    try:
        s = spec.spec()
        w2c = np.array(s.getattribute("worldToCamera"), np.float64).reshape(4, 4)
        w2n = np.array(s.getattribute("worldToNDC"), np.float64).reshape(4, 4)
    finally:
        spec.close()
    attrs = standard_attributes(cam, mm_per_unit=mpu, fps=24.0)
    np.testing.assert_allclose(w2c.ravel(), attrs["worldToCamera"].value, rtol=1e-6, atol=1e-6)
    rng = np.random.default_rng(3)
    # World points in front of the camera (mm), through the camera's own projection ...
    cam_pts = np.stack([rng.uniform(-60, 60, 50), rng.uniform(-40, 40, 50), -rng.uniform(200, 1500, 50)], -1)
    world_mm = (cam.world_from_camera @ np.c_[cam_pts, np.ones(50)].T).T[:, :3]
    x_px, y_px, depth_mm = (t.numpy() for t in cam.project(torch.as_tensor(world_mm)))
    # ... and through the header's row-vector matrices, in scene units.
    p = np.c_[world_mm / mpu, np.ones(50)]
    ndc = p @ w2n
    np.testing.assert_allclose(ndc[:, 0] / ndc[:, 3], x_px / 24, atol=1e-5)
    np.testing.assert_allclose(ndc[:, 1] / ndc[:, 3], y_px / 24, atol=1e-5)
    np.testing.assert_allclose(ndc[:, 2] / ndc[:, 3], mpu / depth_mm, rtol=1e-5)
    c = p @ w2c
    np.testing.assert_allclose(c[:, 2], depth_mm / mpu, rtol=1e-5)  # +z: the view direction
    np.testing.assert_allclose(c[:, :2], cam_pts[:, :2] / mpu, atol=1e-4)  # +x right, +y up
    origin = np.r_[cam.position_mm / mpu, 1.0] @ w2c
    np.testing.assert_allclose(origin[:3], 0.0, atol=1e-4)


def test_frame_rates_are_rationals():
    assert frames_per_second(24) == (24, 1)
    assert frames_per_second(23.976) == (24000, 1001)
    assert frames_per_second(29.97002997) == (30000, 1001)
    assert frames_per_second(12.5) == (25, 2)


def test_z_is_in_scene_units_beside_depth_in_mm(rendered):
    img = read_exr(rendered)
    assert img.metadata["depth_units"] == "cm" and img.metadata["mm_per_unit"] == 10.0
    np.testing.assert_allclose(img.channel("Z") * 10.0, img.channel("depth.mm"), rtol=1e-6)
    # The sphere is about 290 mm away: 29 cm in Z.
    by_path = {v: int(k) for k, v in img.metadata["id_to_path"].items()}
    sphere = img.channel("id") == by_path["/World/Geo/BrownSphere"]
    assert 25 < float(np.median(img.channel("Z")[sphere])) < 29


def test_forward_vectors_point_where_the_sphere_goes_with_v_up(tmp_path):
    # motion.usda, with the sphere rising as it crosses: +x right and +y up in the world.
    shot = tmp_path / "rising.usda"
    shot.write_text(
        "#usda 1.0\n(\n"
        f"    subLayers = [@{MOTION.resolve().as_posix()}@]\n"
        "    startTimeCode = 1\n    endTimeCode = 48\n    metersPerUnit = 0.01\n)\n"
        'over "World"\n{\n    over "Geo"\n    {\n        over "BrownSphere"\n        {\n'
        "            double3 xformOp:translate.timeSamples = {\n"
        "                1: (-12, -14, -29),\n                48: (12, 10, -29),\n"
        "            }\n        }\n    }\n}\n"
    )
    r = runner.invoke(
        app, ["trace", str(shot), "--frame", "24", "--scale", "0.125", "-o", str(tmp_path), "--no-samples"]
    )
    assert r.exit_code == 0, r.output
    img = read_exr(tmp_path / "rising.0024.exr")
    by_path = {v: int(k) for k, v in img.metadata["id_to_path"].items()}
    sphere = img.channel("id") == by_path["/World/Geo/BrownSphere"]
    assert sphere.sum() > 20
    u, v = img.channel("forward.u")[sphere], img.channel("forward.v")[sphere]
    mx, my = img.channel("motion.x")[sphere], img.channel("motion.y")[sphere]
    assert np.median(u) > 0.5 and np.median(v) > 0.5  # right and up, as Nuke reads them
    assert np.median(my) < 0  # the raster's +y is down
    # px per frame: the shutter is 0.5 frames long.
    np.testing.assert_allclose(u, mx / 0.5, rtol=1e-6)
    np.testing.assert_allclose(v, -my / 0.5, rtol=1e-6)
    # The sphere's centre projected a frame apart gives the same speed (to perspective's spread).
    fr = read_shot(shot).frame(24.0)
    cam = resize_frame(fr, 64, 64).camera
    prim = next(p for p in fr.scene.primitives if p.path == "/World/Geo/BrownSphere")
    centre = prim.world_from_object[:3, 3]
    step = (prim.world_from_object_close[:3, 3] - prim.world_from_object_open[:3, 3]) / 0.5
    ends = torch.as_tensor(np.stack([centre, centre + step]))
    xs, ys, _ = cam.project(ends)
    assert float(np.median(v)) == pytest.approx(-float(ys[1] - ys[0]), rel=0.25)


def test_gif_delays_keep_the_shots_clock():
    d24 = gif_delays(48, 24.0)
    assert sum(d24[:24]) == 100 and sum(d24) == 200 and set(d24) == {4, 5}
    t = np.cumsum(d24)
    assert np.abs(t - 100.0 * np.arange(1, 49) / 24).max() <= 0.5  # never half a centisecond off
    assert gif_delays(25, 25.0) == [4] * 25
    assert sum(gif_delays(30, 30.0)) == 100
    assert min(gif_delays(10, 120.0)) == 2  # players treat delays under 2 cs as 10


def test_preview_gif_plays_24_frames_in_one_second(tmp_path):
    frames = []
    for k in range(24):
        a = np.zeros((8, 8, 3), np.uint8)
        a[..., 1] = 10 * k  # distinct frames: Pillow merges identical ones
        frames.append(tmp_path / f"f{k:02d}.png")
        Image.fromarray(a).save(frames[-1])
    gif = animated_preview(frames, tmp_path / "p.gif", fps=24.0)
    with Image.open(gif) as im:
        durations = []
        for i in range(im.n_frames):
            im.seek(i)
            durations.append(im.info["duration"])
    assert len(durations) == 24 and sum(durations) == 1000
    assert set(durations) == {40, 50}


def test_a_filtered_frame_keeps_the_cryptomatte_and_the_camera(rendered, tmp_path):
    from cinelens.image.cryptomatte import decode

    out = tmp_path / "star.exr"
    r = runner.invoke(
        app, ["filter", "star", str(rendered), "-o", str(out), "--points", "4", "--length", "6"]
    )
    assert r.exit_code == 0, r.output
    before, after = decode(rendered), decode(out)
    assert after.manifest == before.manifest
    assert np.array_equal(after.ids.view(np.uint32), before.ids.view(np.uint32))
    h = _exr_header(out)
    assert h["worldToNDC"] == _exr_header(rendered)["worldToNDC"]
    assert h["framesPerSecond"][0] == "rational" and h["chromaticities"][0] == "chromaticities"
