"""``--json`` on every command that produces a result, and output folders made as needed.

Each command runs through the CLI entry point (CliRunner) on real EXRs and a real shot; its stdout
must be one JSON object naming the files it wrote (which exist) and the time taken.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from cinelens.cli import app
from cinelens.image import read_exr, write_exr

ROOT = Path(__file__).resolve().parent.parent
SHOT = ROOT / "shots" / "potmesil1981.usda"


def run(*args, ok: bool = True):
    res = CliRunner().invoke(app, [str(a) for a in args])
    if ok:
        assert res.exit_code == 0, res.output
    return res


def one_object(res) -> dict:
    lines = [ln for ln in res.stdout.splitlines() if ln.strip()]
    assert len(lines) == 1, res.stdout  # one object, on one line
    d = json.loads(lines[0])
    assert isinstance(d, dict) and d["seconds"] > 0
    return d


@pytest.fixture
def beauty(tmp_path) -> Path:
    """A 24 x 16 RGBA + Z EXR (depth 800..1500 mm), a bright dot for the filters to spread."""
    h, w = 16, 24
    rgb = np.full((h, w, 3), 0.2, np.float32)
    rgb[8, 12] = 50.0
    z = np.linspace(800, 1500, w, dtype=np.float32)[None, :].repeat(h, 0)
    path = tmp_path / "in.exr"
    write_exr(path, {"R,G,B": rgb, "A": np.ones((h, w), np.float32), "Z": z})
    return path


@pytest.mark.parametrize(
    "command,options",
    [
        (["filter", "star"], ["--length", "6", "--size", "9"]),
        (["filter", "diffraction"], ["--scale", "2", "--size", "9"]),
        (["filter", "distort"], ["--k1", "-0.1"]),
        (["filter", "fade"], ["--level", "0.5"]),
        (["focus"], ["--focal-length", "50", "--f-stop", "2.8", "--focus", "1000"]),
    ],
    ids=["star", "diffraction", "distort", "fade", "focus"],
)
def test_image_commands_print_one_object_and_make_the_folder(tmp_path, beauty, command, options):
    out = tmp_path / "not" / "yet" / "there" / "out.exr"
    d = one_object(run(*command, beauty, "-o", out, *options, "--json"))
    assert d["command"] == " ".join(command)
    assert d["outputs"]["image"] == str(out) and out.is_file()
    assert read_exr(out).pixels.shape[:2] == (16, 24)
    if command == ["focus"]:
        assert Path(d["outputs"]["preview"]).is_file()
        assert d["focal_length_mm"] == 50 and d["f_stop"] == 2.8 and d["focus_distance_mm"] == 1000
        assert d["resolution"] == [24, 16] and d["psf_tables"] >= 1
    # without --json: the human line, not JSON
    human = run(*command, beauty, "-o", out, *options).stdout
    assert str(out) in human and not human.lstrip().startswith("{")


def test_a_file_in_the_way_of_the_folder_is_one_line(tmp_path, beauty):
    blocker = tmp_path / "file"
    blocker.write_text("")
    res = run("filter", "fade", beauty, "-o", blocker / "sub" / "o.exr", "--level", "1", ok=False)
    assert res.exit_code == 2
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert lines == [
        f"cinelens: error: {blocker}/sub/o.exr: the output directory {blocker}/sub cannot be created: "
        f"{blocker} is not a directory"
    ]


def test_dissolve_into_a_missing_folder(tmp_path):
    for i in range(1, 4):
        write_exr(tmp_path / f"a.{i:04d}.exr", {"R,G,B": np.full((4, 6, 3), 1.0, np.float32)})
        write_exr(tmp_path / f"b.{i:04d}.exr", {"R,G,B": np.zeros((4, 6, 3), np.float32)})
    pattern = tmp_path / "new" / "folder" / "mix.####.exr"
    d = one_object(
        run("filter", "dissolve", tmp_path / "a.####.exr", tmp_path / "b.####.exr", "-o", pattern,
            "--overlap", "2", "--json")
    )  # fmt: skip
    frames = d["outputs"]["frames"]
    assert [f["frame"] for f in frames] == [1, 2, 3, 4]
    for f in frames:
        assert Path(f["image"]).is_file()
    mixes = [f["mix"] for f in frames]
    assert mixes[0] == 0 and mixes[-1] == 1 and 0 < mixes[1] < mixes[2] < 1
    middle = read_exr(frames[1]["image"]).pixels[..., 0]
    assert np.allclose(middle, 1 - mixes[1])


def test_psf_json_names_the_plot(tmp_path):
    plot = tmp_path / "plots" / "psf.png"  # a folder made as needed
    args = ["psf", "-F", "55", "-n", "5.6", "-U", "290", "-z", "980", "--width-px", "64"]
    d = one_object(run(*args, "--json", "--plot", plot))
    assert d["outputs"] == {"plot": str(plot)} and plot.stat().st_size > 1000
    assert d["coc_diameter_mm"] > 0
    assert one_object(run(*args, "--json"))["outputs"] == {}


@pytest.mark.skipif(not SHOT.exists(), reason="shots/potmesil1981.usda not present")
def test_trace_json_and_its_default_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    d = one_object(run("trace", SHOT, "--frame", "12", "--scale", "0.0625", "--aa-levels", "0", "--json"))
    folder = Path("trace") / "potmesil1981"  # as shot render's render/<shot>
    assert d["output_dir"] == str(folder)
    assert set(d["outputs"]) == {"image", "preview", "samples"}
    for p in d["outputs"].values():
        assert Path(p).parent == folder and Path(p).is_file()
    assert d["resolution"] == [32, 32] and d["samples"] == sum(d["samples_per_level"]) > 0
    assert d["frame"] == 12 and 0 < d["trace_seconds"] <= d["seconds"]


def test_render_and_trace_share_the_folder_convention():
    from cinelens.cli._common import default_output_folder

    assert default_output_folder("render", "shots/focus_pull.usda") == Path("render/focus_pull")
    assert default_output_folder("trace", "a/b/c.usdc") == Path("trace/c")


def test_a_failed_frames_command_repeats_every_option_given_including_no_flags():
    """The resume line names the options as given: a ``--no-x`` switch is repeated, not dropped."""
    from typer.testing import CliRunner

    from cinelens.cli._common import given_options

    app = typer.Typer()
    seen = {}

    @app.command()
    def cmd(
        ctx: typer.Context,
        inp: str,
        preview: bool = typer.Option(True, "--preview/--no-preview"),
        quick: bool = typer.Option(False, "--quick"),
        size: int = typer.Option(3, "--size"),
    ):
        seen["args"] = given_options(ctx, {"inp"})

    res = CliRunner().invoke(app, ["a.exr", "--no-preview", "--size", "5"])
    assert res.exit_code == 0, res.output
    assert seen["args"] == ["--no-preview", "--size", "5"]
