"""``cinelens trace`` on the real shot, through CliRunner and the installed entry point."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from cinelens.cli import app
from cinelens.image import read_exr
from cinelens.samples.deepexr import read_deep_exr

ROOT = Path(__file__).resolve().parent.parent
SHOT = ROOT / "shots" / "potmesil1981.usda"

pytestmark = pytest.mark.skipif(not SHOT.exists(), reason="shots/potmesil1981.usda not present")


def test_trace_the_paper_shot_frame_12(tmp_path):
    from cinelens.shot import read_shot
    from cinelens.trace import Tracer, scale_frame

    shot = read_shot(SHOT)
    fr = scale_frame(shot.frame(12), 0.125)
    assert fr.camera.filmback.width_px == 64
    r = Tracer(fr, aa_levels=1).run()
    s = r.samples
    s.validate()
    paths = {p: s.id_to_path[p] for p in torch.unique(s.surface_id).tolist() if p >= 0}
    names = {v.rsplit("/", 1)[-1] for v in paths.values()}
    assert {"Cube", "BrownSphere", "Background"} <= names
    by = {v.rsplit("/", 1)[-1]: k for k, v in paths.items()}
    # The paper's distances: sphere ~290 mm (radius 20), cube ~550 mm (edge 100), background ~980 mm.
    sph = s.depth[s.surface_id == by["BrownSphere"]]
    assert 260 < float(sph.min()) < 290
    cube = s.depth[s.surface_id == by["Cube"]]
    assert 450 < float(cube.min()) < 560
    bg = s.depth[s.surface_id == by["Background"]]
    assert 900 < float(bg.max()) <= 990


def test_cli_writes_image_aovs_and_samples(tmp_path):
    res = CliRunner().invoke(
        app, ["trace", str(SHOT), "--frame", "12", "-o", str(tmp_path), "--scale", "0.125", "--overscan", "2"]
    )
    assert res.exit_code == 0, res.output
    assert "samples" in res.output and "traced in" in res.output
    img = read_exr(tmp_path / "potmesil1981.0012.exr")
    assert img.pixels.shape == (64, 64, 23)  # + depth.mm, forward.u/v, CryptoObject00-02
    for c in ("R", "G", "B", "A", "Z", "id", "motion.x", "motion.y"):
        assert c in img.channels
    assert img.metadata["lens"]["focal_length_mm"] == pytest.approx(55.0)
    assert img.metadata["frame"] == 12.0
    assert (tmp_path / "potmesil1981.0012.png").stat().st_size > 1000
    s = read_deep_exr(tmp_path / "potmesil1981.0012.samples.exr")
    n = int(res.output.split(" samples")[0].split()[-1])
    assert len(s) == n
    assert s.overscan_px == 2 and s.width_px == 64
    z = img.channel("Z")
    assert np.all(z > 0) and z.max() < 1000


def test_cli_errors_are_one_line(tmp_path):
    r = CliRunner().invoke(app, ["trace", str(SHOT), "--frame", "99", "-o", str(tmp_path)])
    assert r.exit_code == 2
    assert "--frame" in r.output and "Traceback" not in r.output
    r = CliRunner().invoke(app, ["trace", str(SHOT), "--overscan", "-3", "-o", str(tmp_path)])
    assert r.exit_code == 2 and "--overscan" in r.output
    r = CliRunner().invoke(app, ["trace", str(tmp_path / "nope.usda"), "-o", str(tmp_path)])
    assert r.exit_code == 2 and "nope.usda" in r.output
    # a margin too large for a float once doubled (the fuzzer's): the extent cap's one line, not a crash
    r = CliRunner().invoke(
        app, ["trace", str(SHOT), "--overscan", "1e308", "--scale", "0.125", "-o", str(tmp_path)]
    )
    lines = r.output.strip().splitlines()
    assert r.exit_code == 2 and len(lines) == 1, r.output
    assert "with 1e308 px overscan" in lines[0] and "at most 65 536 px is supported" in lines[0]


def test_real_entry_point(tmp_path):
    exe = Path(sys.executable).parent / "cinelens"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "cinelens"]
    p = subprocess.run(
        cmd
        + [
            "trace",
            str(SHOT),
            "--frame",
            "12",
            "-o",
            str(tmp_path),
            "--scale",
            "0.0625",
            "--aa-levels",
            "0",
            "--overscan",
            "0",
            "--no-samples",
        ],
        capture_output=True,
        text=True,
    )
    assert p.returncode == 0, p.stderr
    assert "1089 samples" in p.stdout  # 33 x 33 pixel corners, no subdivision
    assert (tmp_path / "potmesil1981.0012.exr").exists()
    assert not (tmp_path / "potmesil1981.0012.samples.exr").exists()


def test_traced_field_of_view_matches_the_usd_gate_and_focal_length():
    from pxr import Usd, UsdGeom

    from cinelens.shot import read_shot
    from cinelens.trace import Tracer, scale_frame

    stage = Usd.Stage.Open(str(SHOT))
    cam = next(UsdGeom.Camera(p) for p in stage.Traverse() if p.IsA(UsdGeom.Camera))
    hap = cam.GetHorizontalApertureAttr().Get(12)
    vap = cam.GetVerticalApertureAttr().Get(12)
    fl = cam.GetFocalLengthAttr().Get(12)
    fr = scale_frame(read_shot(SHOT).frame(12), 0.0625)
    tr = Tracer(fr, max_depth=0)
    W, H = fr.camera.filmback.width_px, fr.camera.filmback.height_px
    # Rays through the left/right and top/bottom frame edges hit the background sphere; the angle
    # between the hit points seen from the camera is the field of view.
    x = torch.tensor([0.0, W, W / 2, W / 2], dtype=torch.float64)
    y = torch.tensor([H / 2, H / 2, 0.0, H], dtype=torch.float64)
    o, d = fr.camera.pinhole_rays(x, y)
    hits = tr.intersect(o.float(), d.float())
    assert bool((hits.prim >= 0).all())
    v = hits.p.double() - torch.as_tensor(fr.camera.position_mm)
    v = v / v.norm(dim=-1, keepdim=True)
    hfov = math.degrees(math.acos(float((v[0] * v[1]).sum())))
    vfov = math.degrees(math.acos(float((v[2] * v[3]).sum())))
    assert hfov == pytest.approx(math.degrees(2 * math.atan(hap / (2 * fl))), abs=1e-3)
    assert vfov == pytest.approx(math.degrees(2 * math.atan(vap / (2 * fl))), abs=1e-3)


def test_trace_overscans_as_shot_render_and_focus_warns_of_a_short_margin(tmp_path):
    """`trace` then `focus` on its samples: by default the margin shot render traces, so the border is
    neither darker nor transparent; a file traced without one is focused with a warning that says so."""
    import json

    focus_pull = ROOT / "shots" / "focus_pull.usda"
    trace = ["trace", str(focus_pull), "--frame", "12", "-r", "64x64", "-o"]
    r = CliRunner().invoke(app, [*trace, str(tmp_path / "a"), "--json"])
    assert r.exit_code == 0, r.output
    margin = json.loads(r.stdout.strip().splitlines()[-1])["overscan_px"]
    from cinelens.render import RenderOptions, render_frame, render_key

    opts = RenderOptions(str(tmp_path / "render"), resolution=(64, 64))
    render_frame(12.0, str(focus_pull), opts, render_key(focus_pull, opts))
    assert margin == pytest.approx(
        read_exr(tmp_path / "render" / "focus_pull.0012.exr").metadata["overscan_px"]
    )
    assert margin > 1
    r0 = CliRunner().invoke(app, [*trace, str(tmp_path / "b"), "--overscan", "0"])
    assert r0.exit_code == 0, r0.output
    alpha = {}
    for name in ("a", "b"):
        samples = tmp_path / name / "focus_pull.0012.samples.exr"
        f = CliRunner().invoke(
            app, ["focus", str(samples), "-o", str(tmp_path / f"{name}.exr"), "--no-preview"]
        )
        assert f.exit_code == 0, f.output
        assert ("traced with a 0 px margin" in f.output) == (name == "b"), f.output
        alpha[name] = read_exr(tmp_path / f"{name}.exr").layer("A")
    assert alpha["a"].min() >= 1 - 1e-4
    assert alpha["b"].min() < 0.9  # the border a margin of 0 leaves


def test_trace_takes_shot_renders_resolution(tmp_path):
    r = CliRunner().invoke(app, ["trace", str(SHOT), "-r", "40x30", "-o", str(tmp_path), "--no-samples"])
    assert r.exit_code == 0, r.output
    img = read_exr(next(tmp_path.glob("*.exr")))
    assert (img.width, img.height) == (40, 30)
    both = CliRunner().invoke(app, ["trace", str(SHOT), "-r", "40x30", "--scale", "0.5", "-o", str(tmp_path)])
    assert both.exit_code == 2 and "--scale" in both.output
