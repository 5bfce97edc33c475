"""`cinelens shot info|validate` on every bundled shot, through CliRunner and the real entry point."""

from __future__ import annotations

import json
import math
import re
import subprocess

import pytest
from typer.testing import CliRunner

from cinelens.cli.app import app
from cinelens.shot import SETTINGS, frames, read_shot
from tests._shot_util import ROOT, SHOTS

BUNDLED = ["potmesil1981", "focus_pull", "defocus_ramp", "fade", "motion", "focus_track", "highlights"]


def test_every_listed_shot_is_bundled_and_documented():
    present = sorted(p.stem for p in SHOTS.glob("*.usda"))
    assert present == sorted(BUNDLED)
    for name in BUNDLED:
        shot = read_shot(SHOTS / f"{name}.usda")
        assert len(shot.doc) > 60, name  # the layer doc says what the shot shows
        text = (SHOTS / f"{name}.usda").read_text()
        assert "subLayers = [@./scene/" in text  # geometry is shared, not copied


@pytest.mark.parametrize("name", BUNDLED)
def test_shot_info_json_of_each_bundled_shot(name):
    res = CliRunner().invoke(app, ["shot", "info", str(SHOTS / f"{name}.usda"), "--json"])
    assert res.exit_code == 0, res.output
    d = json.loads(res.stdout)
    assert d["camera"] and d["fps"] == 24 and d["prims"] and d["lights"]
    assert len(d["frames"]) == d["frame_range"][1] - d["frame_range"][0] + 1
    ids = [p["surface_id"] for p in d["prims"]] + [lg["surface_id"] for lg in d["lights"]]
    assert len(set(ids)) == len(ids) and all(0 <= i < 2**24 for i in ids)
    rows = d["frames"]
    if name == "potmesil1981":
        assert d["resolution"] == [512, 512] and d["gate_mm"] == [30, 30]
        assert [r["f_stop"] for r in rows] == [0] + [5.6] * 4 + [11] * 4 + [22] * 4
    elif name == "focus_pull":
        assert rows[0]["focus_distance_mm"] == 290 and rows[-1]["focus_distance_mm"] == 980
        assert len(rows) == 48
    elif name == "defocus_ramp":
        assert rows[0]["f_stop"] == 22 and rows[-1]["f_stop"] == pytest.approx(2.8, abs=1e-4)
        assert {r["focus_distance_mm"] for r in rows} == {2000}
    elif name == "fade":
        fades = [r["fade_amount"] for r in rows]
        assert fades[0] == 1 and fades[11] == 0 and fades[24] == 0 and fades[-1] == 1
        assert all(r["fade_color"] == [0, 0, 0] for r in rows)
    elif name == "motion":
        assert all(r["shutter_angle_deg"] == 180 for r in rows)
    elif name == "focus_track":
        assert all(r["focus_source"] == "target:/World/Geo/BrownSphere" for r in rows)
        assert rows[0]["focus_distance_mm"] == pytest.approx(290)
        assert rows[-1]["focus_distance_mm"] == pytest.approx(800)
    elif name == "highlights":
        assert d["resolution"] == [960, 540] and len(d["lights"]) >= 6


def test_shot_info_table_and_frames_option():
    res = CliRunner().invoke(app, ["shot", "info", str(SHOTS / "focus_track.usda"), "--frames", "1-48x12"])
    assert res.exit_code == 0, res.output
    out = res.stdout
    assert "frames 1-48 (48 frames) at 24 fps" in out and "512x512" in out and "/World/Camera" in out
    assert "/World/Geo/BrownSphere" in out and "light (SphereLight)" in out
    rows = [ln for ln in out.splitlines() if re.match(r"^│\s+\d+ │", ln)]
    frame_rows = [ln for ln in rows if "target:" in ln]
    assert [int(ln.split("│")[1]) for ln in frame_rows] == [1, 13, 25, 37]


def test_validate_every_bundled_shot():
    for name in BUNDLED:
        res = CliRunner().invoke(app, ["shot", "validate", str(SHOTS / f"{name}.usda")])
        assert res.exit_code == 0, res.output
        assert res.stdout.startswith(f"ok: {SHOTS / name}.usda")


def test_real_entry_point(cinelens_exe, tmp_path):
    ok = subprocess.run(
        [*cinelens_exe, "shot", "info", str(SHOTS / "fade.usda"), "--json", "--frames", "12"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert ok.returncode == 0, ok.stderr
    assert json.loads(ok.stdout)["frames"][0]["fade_amount"] == 0
    bad = tmp_path / "bad.usda"
    bad.write_text('#usda 1.0\ndef Camera "C" {\n  float focalLength = \n}\n')
    r = subprocess.run([*cinelens_exe, "shot", "info", str(bad)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and r.stderr.startswith("cinelens: error: ")
    assert "Traceback" not in r.stderr + r.stdout and re.search(
        r"bad\.usda:\d+:\d+: not a valid USD shot", r.stderr
    )


def test_parse_frames():
    assert frames.parse_frames("1-5") == [1, 2, 3, 4, 5]
    assert frames.parse_frames("1-9x4,2") == [1, 5, 9, 2]
    assert frames.parse_frames("12.5") == [12.5]
    with pytest.raises(Exception, match="--frames"):
        frames.parse_frames("5-1")


def test_docs_list_every_cinelens_attribute():
    doc = (ROOT / "docs" / "shots.md").read_text()
    for s in SETTINGS:
        assert f"`{s.usd_name}`" in doc, s.usd_name
    assert "`cinelens:focusTarget`" in doc and "`cinelens:focusTarget:point`" in doc


def test_info_prints_unsupported_prims_once_as_a_warning(tmp_path):
    from pxr import UsdGeom

    from tests._shot_util import simple_shot

    stage = simple_shot(tmp_path / "odd.usda")
    UsdGeom.Points.Define(stage, "/World/Dust")
    UsdGeom.BasisCurves.Define(stage, "/World/Hair")
    stage.GetRootLayer().Save()
    res = CliRunner().invoke(app, ["shot", "info", str(tmp_path / "odd.usda"), "--json"])
    assert res.exit_code == 0, res.output
    warns = [ln for ln in res.stderr.splitlines() if ln.startswith("cinelens: warning: ")]
    assert (
        len(warns) == 1
        and "BasisCurves (1: /World/Hair)" in warns[0]
        and "Points (1: /World/Dust)" in warns[0]
    )
    assert json.loads(res.stdout)["warnings"] and [p["path"] for p in json.loads(res.stdout)["prims"]] == [
        "/World/Ball"
    ]


# ------------------------------------------------------------------------ settings and focus chart


def _png_size(path) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR chunk."""
    import struct

    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR"
    return struct.unpack(">II", head[16:24])


def test_info_lists_the_cinelens_settings_per_frame():
    shot = str(SHOTS / "highlights.usda")
    d = json.loads(CliRunner().invoke(app, ["shot", "info", shot, "--json", "--frames", "1-3"]).stdout)
    assert "cinelens:filter:star:points" in d["settings"]
    for row in d["frames"]:
        assert row["settings"]["cinelens:filter:star:points"] == 6
        assert row["settings"]["cinelens:filter:star:strength"] == pytest.approx(0.2)
        assert row["settings"]["cinelens:aperture:blades"] == 6
    text = CliRunner(env={"COLUMNS": "240"}).invoke(app, ["shot", "info", shot, "--frames", "1-3"]).stdout
    assert "cinelens: settings per frame" in text and "filter:star:points" in text  # not an emoji
    assert re.search(r"│\s+1-3 │\s+6 │", text)  # one row for the three frames with the same values
    plain = json.loads(
        CliRunner().invoke(app, ["shot", "info", str(SHOTS / "focus_pull.usda"), "--json"]).stdout
    )
    assert plain["settings"] == [] and plain["frames"][0]["settings"] == {}


def test_info_plot_draws_the_focus_chart(tmp_path):
    chart = tmp_path / "charts" / "chart.png"  # a folder made as needed
    res = CliRunner().invoke(
        app, ["shot", "info", str(SHOTS / "focus_pull.usda"), "--plot", str(chart), "--json"]
    )
    assert res.exit_code == 0, res.output
    d = json.loads(res.stdout)
    assert d["outputs"] == {"plot": str(chart)}
    w, h = _png_size(chart)
    assert 600 <= w <= 2000 and 400 <= h <= 1500 and chart.stat().st_size > 20_000
    c = d["focus_chart"]
    assert c["criterion"] == "coc" and c["coc_mm"] == 0.03 and len(c["frames"]) == 48
    for f in c["frames"]:
        assert f["near_mm"] <= f["focus_mm"] <= (f["far_mm"] if f["far_mm"] is not None else math.inf)
    assert c["frames"][0]["focus_mm"] == 290 and c["frames"][-1]["focus_mm"] == 980
    depths = c["frames"][0]["subjects_mm"]
    assert depths["/World/Geo/BrownSphere"] == pytest.approx(290, abs=0.5)  # the paper's distances
    assert depths["/World/Geo/Cube"] == pytest.approx(550, abs=0.5)
    assert depths["/World/Geo/Background"] is None  # a sphere around the camera has no one depth
    # the same limits as the depth-of-field calculator
    dof = CliRunner().invoke(app, ["dof", "-F", "55", "-n", "5.6", "-U", "290", "--json"])
    row = json.loads(dof.stdout)
    assert c["frames"][0]["near_mm"] == pytest.approx(row["near_mm"], rel=1e-6)
    assert c["frames"][0]["far_mm"] == pytest.approx(row["far_mm"], rel=1e-6)


def test_info_criterion_subjects_and_pinhole():
    shot = str(SHOTS / "potmesil1981.usda")

    def chart(*args):
        res = CliRunner().invoke(app, ["shot", "info", shot, "--json", "--frames", "1,2", *args])
        assert res.exit_code == 0, res.output
        return json.loads(res.stdout)["focus_chart"]

    coc, paper = chart(), chart("--criterion", "paper")
    pin, lens = coc["frames"]
    assert pin["f_stop"] == 0 and pin["near_mm"] == 0 and pin["far_mm"] is None  # everything sharp
    # frame 2: f/5.6 at 2000 mm; the paper's Table 1: U- 1662, U+ 2511 mm
    assert paper["frames"][1]["near_mm"] == pytest.approx(1662, abs=1)
    assert paper["frames"][1]["far_mm"] == pytest.approx(2511, abs=1)
    assert coc["frames"][1]["near_mm"] != paper["frames"][1]["near_mm"]
    picked = chart("--subject", "/World/Geo/Cube")
    assert picked["subjects"] == ["/World/Geo/Cube"] and list(lens["subjects_mm"]) != ["/World/Geo/Cube"]


@pytest.mark.parametrize(
    "args,message",
    [
        (["--subject", "/World/Nope"], "'/World/Nope' is not a prim"),
        (["--criterion", "eye"], "--criterion"),
        (["--plot", "chart.tif"], "--plot"),
        (["--criterion", "paper", "--coc", "0.02"], "--coc"),
    ],
)
def test_info_chart_errors_are_one_line(tmp_path, args, message):
    args = [a.replace("chart.tif", str(tmp_path / "chart.tif")) for a in args]
    res = CliRunner().invoke(app, ["shot", "info", str(SHOTS / "focus_pull.usda"), *args])
    assert res.exit_code == 2
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("cinelens: error: ") and message in lines[0], lines
    assert not (tmp_path / "chart.tif").exists()


def test_validate_reports_the_focus_inside_the_focal_length_beside_a_bad_f_stop(tmp_path):
    """fStop = -1 (every frame) and a focus of 1 mm at frame 1: both are problems, and both are said."""
    from tests.sequences import camera_override

    shot = camera_override(
        tmp_path / "bad.usda",
        SHOTS / "focus_pull.usda",
        "float fStop = -1\nfloat focusDistance.timeSamples = { 1: 0.1, 2: 29 }",
    )
    r = CliRunner().invoke(app, ["shot", "validate", str(shot)])
    assert r.exit_code == 2
    assert "invalid f-stop -1" in r.output
    assert "</World/Camera.focusDistance> at frame 1: focus distance 1 mm is at or inside" in r.output


def test_a_shot_that_fails_at_every_frame_is_one_error_before_the_first(tmp_path):
    from tests.sequences import camera_override

    shot = camera_override(tmp_path / "bad.usda", SHOTS / "focus_pull.usda", "float fStop = -5.6")
    out = tmp_path / "out"
    r = CliRunner().invoke(
        app, ["shot", "render", str(shot), "-r", "16x16", "-o", str(out), "--frames", "1-4"]
    )
    assert r.exit_code == 2, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and "invalid f-stop -5.6" in lines[0] and "none was rendered" in lines[0], r.output
    assert not out.exists() or not any(out.iterdir())
