"""``cinelens focus`` on flat EXRs (beauty + depth from any renderer) and on samples deep EXRs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cinelens.cli.app import app
from cinelens.image import read_exr, write_exr

runner = CliRunner()
W, H = 48, 32
LENS = ["--focal-length", "50", "--f-stop", "2", "--focus", "3000", "--gate", "6x4", "--psf", "disk"]


def _beauty(tmp_path: Path, depth_m=None, name="beauty.exr", extra=None) -> Path:
    y, x = np.mgrid[0:H, 0:W]
    rgb = np.stack([x / W, y / H, np.full_like(x, 0.5, dtype=np.float64)], -1).astype(np.float32)
    z = np.where(x < W // 2, 3.0, 12.0).astype(np.float32) if depth_m is None else depth_m
    layers = {"R,G,B": rgb, "Z": z}
    layers.update(extra or {})
    return write_exr(tmp_path / name, layers)


def test_flat_exr_round_trip(tmp_path):
    src = _beauty(tmp_path)
    out = tmp_path / "out.exr"
    r = runner.invoke(app, ["focus", str(src), "--depth-units", "m", *LENS, "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert "focus: 48x32" in r.output
    img = read_exr(out)
    assert img.channels == ("R", "G", "B", "A") and img.pixels.shape == (H, W, 4)
    assert img.metadata["f_number"] == 2.0 and img.metadata["focus_distance_mm"] == 3000.0
    assert img.metadata["film"] == "fixed-fov" and img.metadata["mode"] == "layered"
    assert (tmp_path / "out.png").is_file()
    src_rgb = read_exr(src).layer("R", "G", "B")
    # in focus on the left (3 m): unchanged away from the depth edge; blurred on the right (12 m)
    np.testing.assert_allclose(img.pixels[:, 2:18, :3], src_rgb[:, 2:18], rtol=1e-5, atol=1e-6)
    assert np.abs(img.pixels[8:24, 30:46, 0] - src_rgb[8:24, 30:46, 0]).max() < 0.05
    assert not np.allclose(img.pixels[:, 26:, 1], src_rgb[:, 26:, 1], atol=1e-4)


def test_depth_units_scale_the_depths(tmp_path):
    z = np.full((H, W), 300.0, np.float32)  # 300 cm = the focus distance: everything in focus
    src = _beauty(tmp_path, depth_m=z)
    out = tmp_path / "o.exr"
    r = runner.invoke(app, ["focus", str(src), "--depth-units", "cm", *LENS, "-o", str(out), "--no-preview"])
    assert r.exit_code == 0, r.output
    np.testing.assert_allclose(read_exr(out).pixels[..., :3], read_exr(src).layer("R", "G", "B"), rtol=1e-6)
    assert not (tmp_path / "o.png").exists()


@pytest.mark.parametrize(
    "z_value,message",
    [
        (np.nan, r"3 of 1536 pixels have NaN depth in channel 'Z' \(first at x=5, y=2\)"),
        (-1.0, r"3 of 1536 pixels have negative or zero depth in channel 'Z' \(first at x=5, y=2\)"),
        (0.02, r"3 of 1536 pixels have a depth inside the focal length 50 mm .*\(first at x=5, y=2\)"),
    ],
)
def test_bad_depths_are_one_line_errors(tmp_path, z_value, message):
    import re

    z = np.full((H, W), 5.0, np.float32)
    z[2, 5] = z[7, 1] = z[9, 40] = z_value
    src = _beauty(tmp_path, depth_m=z)
    r = runner.invoke(app, ["focus", str(src), "--depth-units", "m", *LENS, "-o", str(tmp_path / "o.exr")])
    assert r.exit_code == 2
    errors = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(errors) == 1 and errors[0].startswith("cinelens: error:") and re.search(message, errors[0]), (
        r.output
    )
    assert not (tmp_path / "o.exr").exists()


def test_missing_channel_lists_what_is_there(tmp_path):
    src = _beauty(tmp_path)
    r = runner.invoke(
        app, ["focus", str(src), "--depth-channel", "depth.Z", *LENS, "-o", str(tmp_path / "o.exr")]
    )
    assert r.exit_code == 2
    assert "no channel 'depth.Z' (--depth-channel); the image has: R, G, B, Z" in r.output


def test_bad_options(tmp_path):
    src = _beauty(tmp_path)
    base = ["focus", str(src), "-o", str(tmp_path / "o.exr"), "--depth-units", "m"]
    r = runner.invoke(app, [*base, *LENS[:-4], "--gate", "36x36"])
    assert r.exit_code == 2 and "aspect ratio" in r.output
    r = runner.invoke(app, [*base, *LENS, "--film", "dolly"])
    assert r.exit_code == 2 and "--film: invalid value 'dolly'" in r.output
    r = runner.invoke(app, [*base, "--f-stop", "2", "--focus", "3000"])
    assert r.exit_code == 2 and "--focal-length" in r.output
    r = runner.invoke(app, [*base, *LENS, "--depth-units", "furlong"])
    assert r.exit_code == 2 and "--depth-units" in r.output


def test_motion_channels_blur_along_the_vectors(tmp_path):
    z = np.full((H, W), 3.0, np.float32)  # in focus: only motion blur
    mx = np.full((H, W), 8.0, np.float32)
    my = np.zeros((H, W), np.float32)
    src = _beauty(tmp_path, depth_m=z, extra={"MX": mx, "MY": my})
    out = tmp_path / "m.exr"
    r = runner.invoke(
        app,
        [
            "focus",
            str(src),
            "--depth-units",
            "m",
            *LENS,
            "--motion-channels",
            "MX,MY",
            "-o",
            str(out),
            "--no-preview",
        ],
    )
    assert r.exit_code == 0, r.output
    got = read_exr(out).pixels[..., 0]
    ramp = read_exr(src).channel("R")
    # horizontally blurred by 8 px: the red ramp (x / W) keeps its mean slope, its steps are smoothed
    assert np.abs(got[:, 12:36] - ramp[:, 12:36]).max() < 0.02
    assert read_exr(out).metadata["shutter"] == [-0.5, 0.5]


def test_samples_deep_exr(tmp_path):
    from cinelens.camera import Camera, Filmback, Lens
    from cinelens.focus import samples_from_image
    from cinelens.samples.deepexr import write_deep_exr

    # The samples a flat EXR becomes (border extension and edge split included), written as a samples EXR,
    # focus as the flat EXR does.
    z = np.where(np.mgrid[0:H, 0:W][1] < W // 2, 3.0, 12.0).astype(np.float32)
    beauty = _beauty(tmp_path, depth_m=z)
    cam = Camera(Lens(50.0, 2.0, 3000.0), Filmback(6.0, 4.0, W, H))
    buf = samples_from_image(read_exr(beauty).layer("R", "G", "B"), z * 1000.0, camera=cam)
    buf.metadata = {
        "lens": {"focal_length_mm": 50.0, "f_number": 2.0, "focus_distance_mm": 3000.0},
        "camera": {"filmback_mm": [6.0, 4.0], "shutter": [0.0, 0.0]},
    }
    src = write_deep_exr(tmp_path / "samples.exr", buf)
    out = tmp_path / "d.exr"
    r = runner.invoke(app, ["focus", str(src), "--psf", "disk", "-o", str(out)])
    assert r.exit_code == 0, r.output
    flat = tmp_path / "f.exr"
    r2 = runner.invoke(app, ["focus", str(beauty), "--depth-units", "m", *LENS, "-o", str(flat)])
    assert r2.exit_code == 0, r2.output
    np.testing.assert_allclose(read_exr(out).pixels, read_exr(flat).pixels, rtol=1e-5, atol=1e-6)


def test_real_entry_point(tmp_path):
    src = _beauty(tmp_path)
    exe = Path(sys.executable).parent / "cinelens"
    out = tmp_path / "e.exr"
    p = subprocess.run(
        [str(exe), "focus", str(src), "--depth-units", "m", *LENS, "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr
    assert out.is_file() and "focus:" in p.stdout
    p = subprocess.run(
        [str(exe), "focus", str(tmp_path / "nope.exr"), *LENS, "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2 and p.stderr.strip() == f"cinelens: error: {tmp_path / 'nope.exr'}: no such file"
    assert "Traceback" not in p.stderr


def test_the_human_line_says_what_its_time_covers(tmp_path):
    """The ``focus:`` line's first time is reading, focusing and writing; the whole command's (``--json``'s
    ``seconds``) is beside it, named."""
    import re

    import numpy as np

    from cinelens.image import write_exr

    src = write_exr(
        tmp_path / "in.exr",
        {"R,G,B": np.full((8, 8, 3), 0.5, np.float32), "Z": np.full((8, 8), 900.0, np.float32)},
    )
    r = CliRunner().invoke(
        app,
        [
            "focus",
            str(src),
            "-o",
            str(tmp_path / "o.exr"),
            "-F",
            "50",
            "-n",
            "2",
            "-U",
            "3000",
            "--gate",
            "36",
        ],
    )
    assert r.exit_code == 0, r.output
    assert re.search(
        r"PSF tables, [\d.]+ s to read, focus and write \([\d.]+ s in all, as --json's seconds\)", r.output
    )
