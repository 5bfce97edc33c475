"""docs/shots.md's "Write a shot from scratch" code runs as written, and its shot renders.

The code block is taken from the page itself, run in a temporary folder, and the shot it writes goes
through ``cinelens shot validate``, ``shot info`` and ``shot render`` (one small frame).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cinelens.cli import app
from cinelens.image import read_exr

DOC = Path(__file__).resolve().parent.parent / "docs" / "shots.md"


def snippet() -> str:
    """The first ```python block of the "Write a shot from scratch" section."""
    text = DOC.read_text()
    section = text.split("## Write a shot from scratch", 1)[1].split("\n## ", 1)[0]
    m = re.search(r"```python\n(.*?)```", section, re.S)
    assert m, "no python block in the section"
    return m.group(1)


def test_the_snippet_is_short_and_writes_what_the_page_says():
    code = snippet()
    assert 25 <= len(code.splitlines()) <= 50
    for api in ("SetStageMetersPerUnit", "Camera.Define", "focus.Set", "f_stop.Set", "Sphere.Define"):
        assert api in code
    for api in ("Plane.Define", "UsdPreviewSurface", "MaterialBindingAPI", "DistantLight"):
        assert api in code


def test_the_snippet_runs_and_its_shot_renders(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    exec(compile(snippet(), str(DOC), "exec"), {"__name__": "docs_snippet"})
    shot = tmp_path / "my_shot.usda"
    assert shot.is_file()
    runner = CliRunner()
    ok = runner.invoke(app, ["shot", "validate", str(shot)])
    assert ok.exit_code == 0 and ok.stdout.startswith(f"ok: {shot}: 24 frames, 2 prims, 1 light"), ok.output
    info = json.loads(runner.invoke(app, ["shot", "info", str(shot), "--json", "--frames", "1,24"]).stdout)
    first, last = info["frames"]
    assert info["meters_per_unit"] == 0.01 and info["gate_mm"] == [36, 24]
    assert (first["focal_length_mm"], first["f_stop"], first["focus_distance_mm"]) == (50, 2.8, 1500)
    assert (last["f_stop"], last["focus_distance_mm"]) == (5.6, 4000)
    ball = info["focus_chart"]["frames"][0]["subjects_mm"]["/World/Ball"]
    assert ball == pytest.approx(1500, abs=1)  # the ball is where the focus starts
    res = runner.invoke(
        app, ["shot", "render", str(shot), "--frames", "1", "-r", "48x32", "--aa-levels", "0", "--json"]
    )
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert summary["rendered"] == 1 and summary["output_dir"] == str(Path("render") / "my_shot")
    exr = Path(summary["frames"][0]["paths"]["exr"])
    assert summary["outputs"]["frames"] == [str(exr)] and Path(summary["outputs"]["contact_sheet"]).is_file()
    img = read_exr(exr)
    assert exr.parent == Path("render") / "my_shot" and img.pixels.shape[:2] == (32, 48)
    r = img.pixels[..., img.channels.index("R")]
    g = img.pixels[..., img.channels.index("G")]
    centre = (slice(10, 22), slice(18, 30))
    assert float(r[centre].mean()) > 2 * float(g[centre].mean()) > 0  # the red ball, lit
    assert np.isfinite(img.pixels).all()
