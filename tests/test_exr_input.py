"""``cinelens focus`` reads the files as renderers write them: colour and depth across every part, the depth
unit from the file or the camera, the lens from cinelens's own header, a gate that fits any aspect.

Each layout is written with OpenImageIO (single- and multi-part) and run through the command.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest
from typer.testing import CliRunner

from cinelens.cli.app import app
from cinelens.image import read_exr, write_exr
from cinelens.image.exr_channels import depth_unit, detect_channels
from cinelens.image.io import read_exr_parts

ROOT = Path(__file__).resolve().parent.parent
runner = CliRunner()
W, H = 40, 30
LENS = ["--focal-length", "50", "--f-stop", "2", "--focus", "3000", "--psf", "disk", "--no-preview"]


def _planes(depth_value: float = 3.0):
    y, x = np.mgrid[0:H, 0:W]
    rgb = np.stack([x / W, y / H, np.full_like(x, 0.5, dtype=np.float64)], -1).astype(np.float32)
    return rgb, np.ones((H, W), np.float32), np.full((H, W), depth_value, np.float32)


def write_parts(
    path: Path, parts: list[tuple[str, dict[str, np.ndarray]]], attrs: dict | None = None
) -> Path:
    """A (multi-part) EXR: ``[(part name, {channel: (H, W) plane}), ...]``, written with OpenImageIO."""
    specs, datas = [], []
    for name, chans in parts:
        s = oiio.ImageSpec(W, H, len(chans), oiio.FLOAT)
        s.channelnames = tuple(chans)
        if name:
            s.attribute("oiio:subimagename", name)
        for k, v in (attrs or {}).items():
            s.attribute(k, v)
        specs.append(s)
        datas.append(np.ascontiguousarray(np.stack(list(chans.values()), -1).astype(np.float32)))
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), specs) if len(specs) > 1 else out.open(str(path), specs[0])
    for i, data in enumerate(datas):
        if i:
            assert out.open(str(path), specs[i], "AppendSubimage")
        assert out.write_image(data)
    out.close()
    return path


def _layout(kind: str):
    rgb, a, z = _planes()
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    if kind == "arnold":
        return [
            ("", {"R": r, "G": g, "B": b, "A": a, "Z": z, "diffuse.R": r, "diffuse.G": g, "diffuse.B": b})
        ]
    if kind == "renderman":
        return [("", {"R": r, "G": g, "B": b, "A": a, "z": z})]
    if kind == "karma":
        return [("", {"C.r": r, "C.g": g, "C.b": b, "C.a": a, "depth": z})]
    if kind == "nuke":  # the layer name on the part only
        return [("rgba", {"R": r, "G": g, "B": b, "A": a}), ("depth", {"Z": z})]
    if kind == "blender-multilayer":  # one part, several passes, a second view layer
        vl = {f"ViewLayer.DiffCol.{c}": p for c, p in zip("RGB", (b, g, r), strict=True)}
        vl.update({f"ViewLayer.Combined.{c}": p for c, p in zip("RGBA", (r, g, b, a), strict=True)})
        vl.update({"ViewLayer.Depth.Z": z, "Other.Depth.Z": z * 2})
        return [("", vl)]
    if kind == "blender-short-names":  # the layer name on the parts only
        return [("ViewLayer.Combined", {"R": r, "G": g, "B": b, "A": a}), ("ViewLayer.Depth", {"Z": z})]
    if kind == "blender-multipart":
        combined = {f"ViewLayer.Combined.{c}": p for c, p in zip("RGBA", (r, g, b, a), strict=True)}
        return [("ViewLayer.Combined", combined), ("ViewLayer.Depth", {"ViewLayer.Depth.Z": z})]
    raise AssertionError(kind)


@pytest.mark.parametrize(
    "kind,rgb,alpha,depth,part",
    [
        ("arnold", ("R", "G", "B"), "A", "Z", 0),
        ("renderman", ("R", "G", "B"), "A", "z", 0),
        ("karma", ("C.r", "C.g", "C.b"), "C.a", "depth", 0),
        ("nuke", ("R", "G", "B"), "A", "Z", 1),
        ("blender-short-names", ("R", "G", "B"), "A", "Z", 1),
        (
            "blender-multilayer",
            tuple(f"ViewLayer.Combined.{c}" for c in "RGB"),
            "ViewLayer.Combined.A",
            "ViewLayer.Depth.Z",
            0,
        ),
        (
            "blender-multipart",
            tuple(f"ViewLayer.Combined.{c}" for c in "RGB"),
            "ViewLayer.Combined.A",
            "ViewLayer.Depth.Z",
            1,
        ),
    ],
)
def test_channels_are_found_across_parts(tmp_path, kind, rgb, alpha, depth, part):
    path = write_parts(tmp_path / f"{kind}.exr", _layout(kind))
    parts = read_exr_parts(path)
    ch = detect_channels(parts)
    assert tuple(c.name for c in ch.rgb) == rgb and ch.alpha.name == alpha
    assert ch.depth.name == depth and ch.depth.part == part
    assert ch.auto == {"rgb", "depth"}
    # the planes read from the right part: depth 3 everywhere, red the ramp
    assert np.all(parts[ch.depth.part].image.channel(depth) == 3.0)
    unit = depth_unit(parts, ch.depth)
    assert (unit is not None and unit[1] == "m") == kind.startswith("blender")


def test_the_command_says_what_it_chose_and_the_flags_still_override(tmp_path):
    path = write_parts(tmp_path / "rm.exr", _layout("renderman"))
    r = runner.invoke(app, ["focus", str(path), *LENS, "-o", str(tmp_path / "o.exr")])
    assert r.exit_code == 2  # 3 mm depths: inside the 50 mm focal length, the unit is not said
    assert r.stdout == ""
    assert r.stderr.strip().endswith(
        "have a depth inside the focal length 50 mm in channel 'z' (first at x=0, y=0) (depth read as mm: "
        "assumed: neither the file nor a camera says; --depth-units to set it)"
    )
    r = runner.invoke(app, ["focus", str(path), *LENS, "--depth-units", "m", "-o", str(tmp_path / "o.exr")])
    assert r.exit_code == 0, r.output
    assert "cinelens: using RGB R,G,B and depth z in m\n" in r.output
    assert read_exr(tmp_path / "o.exr").metadata["channels"]["depth_units"] == "m"
    path = write_parts(tmp_path / "bl.exr", _layout("blender-multilayer"))
    r = runner.invoke(
        app,
        ["focus", str(path), *LENS, "--depth-channel", "Other.Depth.Z", "--rgb-channels",
         "ViewLayer.DiffCol.R,ViewLayer.DiffCol.G,ViewLayer.DiffCol.B", "-o", str(tmp_path / "b.exr")],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    assert (
        "using RGB ViewLayer.DiffCol.R,G,B and depth Other.Depth.Z in m (Blender writes metres)" in r.output
    )
    r = runner.invoke(
        app, ["focus", str(path), *LENS, "--depth-channel", "depth.Z", "-o", str(tmp_path / "x.exr")]
    )
    assert r.exit_code == 2 and "no channel 'depth.Z' (--depth-channel); the image has: " in r.output
    assert "ViewLayer.DiffCol.R" in r.output and "Other.Depth.Z" in r.output


def test_depth_units_from_the_file_and_from_the_camera(tmp_path):
    from tests.test_focus_sequence import focus_pull_camera

    rgb, a, z = _planes(300.0)  # 300 cm = 3 m: the focus distance, everything sharp
    path = write_exr(tmp_path / "cm.exr", {"R,G,B": rgb, "Z": z}, {"depth_units": "cm"})
    r = runner.invoke(app, ["focus", str(path), *LENS, "-o", str(tmp_path / "o.exr")])
    assert r.exit_code == 0, r.output
    assert "depth Z in cm (the file's cinelens:depth_units)" in r.output
    np.testing.assert_allclose(read_exr(tmp_path / "o.exr").pixels[..., :3], rgb, rtol=1e-6)
    # Arnold's Z in scene units: a metre stage says metres (1 m: the camera's focus at frame 1001)
    rgb, a, z = _planes(1.0)
    path = write_parts(
        tmp_path / "arnold.exr", [("", {"R": rgb[..., 0], "G": rgb[..., 1], "B": rgb[..., 2], "Z": z})]
    )
    shot = focus_pull_camera(tmp_path / "shot.usda")
    r = runner.invoke(
        app, ["focus", str(path), "--camera", str(shot), "--psf", "disk", "-o", str(tmp_path / "a.exr")]
    )
    assert r.exit_code == 0, r.output
    assert "depth Z in m (the camera's scene units)" in r.output
    m = read_exr(tmp_path / "a.exr").metadata
    assert m["focus_distance_mm"] == pytest.approx(1000.0) and m["frame"] == 1001
    assert m["gate_mm"] == pytest.approx([36.0, 27.0])  # the camera's gate (4:3, the image's aspect)


def test_a_cinelens_frame_just_works(tmp_path):
    """``shot render``'s frame: the pin-hole image and Z (mm) are chosen, the lens read from its header."""
    out = tmp_path / "r"
    shot = str(ROOT / "shots" / "focus_pull.usda")
    r = runner.invoke(app, ["shot", "render", shot, "--frames", "1", "-r", "24x24", "-o", str(out), "-q"])
    assert r.exit_code == 0, r.output
    frame = out / "focus_pull.0001.exr"
    src = read_exr(frame).metadata
    r = runner.invoke(app, ["focus", str(frame), "-o", str(tmp_path / "f.exr"), "--no-preview"])
    assert r.exit_code == 0, r.output
    # the shot is in cm: its frames' Z is in scene units and the header says so
    assert "cinelens: using RGB pinhole.R,G,B and depth Z in cm (the file's cinelens:depth_units)" in r.output
    r = runner.invoke(
        app, ["focus", str(frame), "--depth-channel", "depth.mm", "-o", str(tmp_path / "g.exr")]
    )
    assert r.exit_code == 0 and "depth depth.mm in mm (the channel's name)" in r.output, r.output
    # the same depths (float32 cm x 10 against float32 mm: rounding only)
    f, g = read_exr(tmp_path / "f.exr").pixels, read_exr(tmp_path / "g.exr").pixels
    np.testing.assert_allclose(f, g, rtol=1e-5, atol=1e-6)
    m = read_exr(tmp_path / "f.exr").metadata
    for k in ("focal_length_mm", "f_number", "focus_distance_mm"):
        assert m[k] == pytest.approx(src[k]) and m["lens_source"][k] == "file"
    assert m["frame"] == 1.0


def test_an_older_cinelens_frame_has_z_in_mm(tmp_path):
    rgb, a, z = _planes(3000.0)  # mm: the focus distance of the header's lens, everything sharp
    meta = {"focal_length_mm": 50.0, "f_number": 2.0, "focus_distance_mm": 3000.0, "gate_mm": [36.0, 27.0]}
    path = write_exr(tmp_path / "old.exr", {"R,G,B": rgb, "A": a, "Z": z}, meta)
    r = runner.invoke(app, ["focus", str(path), "--psf", "disk", "-o", str(tmp_path / "o.exr")])
    assert r.exit_code == 0, r.output
    assert "depth Z in mm (a cinelens frame)" in r.output
    m = read_exr(tmp_path / "o.exr").metadata
    assert m["lens_source"] == {
        "focal_length_mm": "file",
        "f_number": "file",
        "focus_distance_mm": "file",
        "gate": "file",
    }
    np.testing.assert_allclose(read_exr(tmp_path / "o.exr").pixels[..., :3], rgb, rtol=1e-5, atol=1e-6)


def test_default_gate_is_36_mm_wide_with_the_image_aspect(tmp_path):
    rgb, a, z = _planes(3.0)
    sq = write_exr(tmp_path / "sq.exr", {"R,G,B": rgb[:, :H], "Z": z[:, :H]})  # a square image
    r = runner.invoke(app, ["focus", str(sq), *LENS, "--depth-units", "m", "-o", str(tmp_path / "o.exr")])
    assert r.exit_code == 0, r.output
    assert read_exr(tmp_path / "o.exr").metadata["gate_mm"] == pytest.approx([36.0, 36.0])
    r = runner.invoke(
        app, ["focus", str(sq), *LENS, "--depth-units", "m", "--gate", "24", "-o", str(tmp_path / "o.exr")]
    )
    assert r.exit_code == 0 and read_exr(tmp_path / "o.exr").metadata["gate_mm"] == pytest.approx(
        [24.0, 24.0]
    )


def test_parts_of_another_size_are_refused(tmp_path):
    rgb, a, z = _planes()
    path = tmp_path / "odd.exr"
    s0 = oiio.ImageSpec(W, H, 3, oiio.FLOAT)
    s0.channelnames = ("R", "G", "B")
    s0.attribute("oiio:subimagename", "rgba")
    s1 = oiio.ImageSpec(W // 2, H, 1, oiio.FLOAT)
    s1.channelnames = ("Z",)
    s1.attribute("oiio:subimagename", "depth")
    s1.full_width, s1.full_height = W, H  # one display window; the depth's data window is half of it
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), [s0, s1]) and out.write_image(np.ascontiguousarray(rgb))
    assert out.open(str(path), s1, "AppendSubimage") and out.write_image(
        np.ascontiguousarray(z[:, : W // 2, None])
    )
    out.close()
    r = runner.invoke(app, ["focus", str(path), *LENS, "-o", str(tmp_path / "o.exr")])
    assert r.exit_code == 2
    assert f"{path} (part 1 'depth'): is 20x30 px, part 0 is 40x30 px" in r.output
