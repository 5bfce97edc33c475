"""Premultiplied RGBA in and out: every filter command on a real RGBA EXR (a transparent region and a soft
edge), the per-frame filters, the render and trace headers, and straight inputs from older files."""

from __future__ import annotations

import subprocess
from dataclasses import fields
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import OpenImageIO as oiio
import pytest
import torch
from typer.testing import CliRunner

from cinelens.cli.app import app
from cinelens.filters import apply_frame_filters, fade
from cinelens.image import read_exr, write_exr
from cinelens.image.io import PREMULTIPLIED
from cinelens.samples.buffer import SampleBuffer

ROOT = Path(__file__).resolve().parent.parent
runner = CliRunner()
H, W = 48, 64
#: The focus processor returns premultiplied RGB (and says so) once the samples carry alpha.
_CONTRACT = "alpha" in {f.name for f in fields(SampleBuffer)}
#: The straight colour of the test image's surface (premultiplied by A on disk).
STRAIGHT = np.array([0.8, 0.4, 0.2], np.float32)


def _alpha() -> np.ndarray:
    """0 in columns < 16 (transparent film), a soft edge 16..31 (linear ramp), 1 from column 32."""
    ramp = np.clip((np.arange(W, dtype=np.float32) - 15.0) / 16.0, 0.0, 1.0)
    return np.broadcast_to(ramp, (H, W)).copy()


def _rgba(lamp: bool = True) -> np.ndarray:
    a = _alpha()
    rgba = np.concatenate([STRAIGHT * a[..., None], a[..., None]], axis=-1).astype(np.float32)
    if lamp:  # a highlight on the surface, near the soft edge
        rgba[24, 36, :3] = 400.0
    return rgba


@pytest.fixture
def rgba_exr(tmp_path):
    z = np.full((H, W), 2000.0, np.float32)
    write_exr(tmp_path / "in.exr", {"R,G,B,A": _rgba(), "Z": z}, {"shot": "test"})
    return tmp_path / "in.exr"


def run(*args):
    res = runner.invoke(app, ["filter", *map(str, args)])
    assert res.exit_code == 0, res.output
    return res


def _header(path) -> int | None:
    """The header attribute as OIIO reads it (not through cinelens's reader)."""
    inp = oiio.ImageInput.open(str(path))
    try:
        return inp.spec().getattribute("cinelens:" + PREMULTIPLIED)
    finally:
        inp.close()


def _premultiplied_output(path, channels=("R", "G", "B", "A", "Z")):
    e = read_exr(path)
    assert e.channels == channels
    assert _header(path) == 1 and e.metadata[PREMULTIPLIED] == 1
    return e


class TestFilterCommands:
    """Each ``cinelens filter`` subcommand on an RGBA EXR: what it does to A, and the header."""

    @pytest.mark.parametrize(
        "args",
        [
            ("star", "--points", 4, "--length", 12, "--spacing", 1.5, "--strength", 0.3),
            ("diffraction", "--scale", 3, "--size", 31, "--blades", 5),
        ],
        ids=["star", "diffraction"],
    )
    def test_glare_convolves_premultiplied_rgb_and_keeps_alpha(self, rgba_exr, args):
        out = rgba_exr.parent / "o.exr"
        run(args[0], rgba_exr, "-o", out, *args[1:])
        e, src = _premultiplied_output(out), read_exr(rgba_exr)
        assert np.array_equal(e.channel("A"), src.channel("A"))  # coverage kept, bit for bit
        assert e.pixels[..., :3].sum() == pytest.approx(src.pixels[..., :3].sum(), rel=1e-4)  # light kept
        # glare is additive light: it reaches the transparent film (A = 0) without covering it
        assert e.pixels[:, :16, :3].max() > 1e-3 and np.all(e.channel("A")[:, :16] == 0.0)

    @pytest.mark.parametrize("flt", ["bicubic", "bilinear"])
    def test_distort_moves_alpha_with_rgb(self, tmp_path, flt):
        write_exr(tmp_path / "in.exr", {"R,G,B,A": _rgba(lamp=False), "Z": np.full((H, W), 7.0, np.float32)})
        out = tmp_path / "o.exr"
        run("distort", tmp_path / "in.exr", "-o", out, "--k1", -0.2, "--k2", 0.02, "--filter", flt)
        e, src = _premultiplied_output(out), read_exr(tmp_path / "in.exr")
        a = e.channel("A")
        assert a.min() >= 0.0 and a.max() <= 1.0
        moved = np.abs(a - src.channel("A"))
        assert moved.max() > 0.2  # the edge (and the frame's corners) moved
        # one map, one filter, one clamp: premultiplied colour of one straight colour stays that colour x A
        for k, name in enumerate("RGB"):
            np.testing.assert_allclose(e.channel(name), STRAIGHT[k] * a, atol=1e-6)
        # barrel distortion reads outside the frame at the corners: no picture there, and no coverage
        assert a[0, -1] == 0.0 and e.channel("R")[0, -1] == 0.0

    def test_distort_undistort_round_trip_of_alpha(self, tmp_path):
        write_exr(tmp_path / "in.exr", {"R,G,B,A": _rgba(lamp=False)})
        run("distort", tmp_path / "in.exr", "-o", tmp_path / "d.exr", "--k1", -0.05)
        run("distort", tmp_path / "d.exr", "-o", tmp_path / "u.exr", "--k1", -0.05, "--undistort")
        back = read_exr(tmp_path / "u.exr").channel("A")
        assert np.abs(back[8:-8, 10:-10] - _alpha()[8:-8, 10:-10]).max() < 0.02

    def test_fade_grades_the_straight_colour_and_keeps_alpha(self, rgba_exr):
        out = rgba_exr.parent / "f.exr"
        run("fade", rgba_exr, "-o", out, "--level", 0.25, "--color", "0,0,1", "--exposure", 1)
        e, src = _premultiplied_output(out), read_exr(rgba_exr)
        a = src.channel("A")
        assert np.array_equal(e.channel("A"), a)
        # a half-transparent pixel of the soft edge: un-premultiply, grade, premultiply again
        y, x = 10, 23
        assert a[y, x] == pytest.approx(0.5)
        graded = 0.25 * (STRAIGHT * 2.0) + 0.75 * np.array([0.0, 0.0, 1.0])
        np.testing.assert_allclose(e.pixels[y, x, :3], 0.5 * graded, rtol=1e-6)
        # which is not the grade of the premultiplied values as they are
        assert abs(e.pixels[y, x, 2] - (0.25 * 2.0 * src.pixels[y, x, 2] + 0.75)) > 0.3
        # transparent film stays transparent; the opaque surface gets the straight grade
        assert np.all(e.pixels[:, :16, :4] == 0.0)
        np.testing.assert_allclose(e.pixels[5, 50, :3], graded, rtol=1e-6)

    def test_fade_to_black_of_an_opaque_frame_stays_opaque(self, tmp_path):
        rgba = np.concatenate([np.full((8, 8, 3), 0.5, np.float32), np.ones((8, 8, 1), np.float32)], -1)
        write_exr(tmp_path / "in.exr", {"R,G,B,A": rgba})
        run("fade", tmp_path / "in.exr", "-o", tmp_path / "o.exr", "--level", 0)
        e = _premultiplied_output(tmp_path / "o.exr", ("R", "G", "B", "A"))
        assert np.all(e.pixels[..., :3] == 0.0) and np.all(e.channel("A") == 1.0)

    def test_dissolve_is_the_linear_mix_of_rgba(self, tmp_path):
        rng = np.random.default_rng(3)
        frames = {}
        for seq in ("a", "b"):
            for n in (1, 2):
                alpha = rng.uniform(0, 1, (12, 16, 1)).astype(np.float32)
                alpha[:, :4] = 0.0  # a transparent region
                rgba = np.concatenate([rng.uniform(0, 2, (12, 16, 3)).astype(np.float32) * alpha, alpha], -1)
                write_exr(tmp_path / f"{seq}.{n:04d}.exr", {"R,G,B,A": rgba})
                frames[seq, n] = rgba
        run(
            "dissolve",
            tmp_path / "a.####.exr",
            tmp_path / "b.####.exr",
            "-o",
            tmp_path / "m.####.exr",
            "--overlap",
            2,
        )
        for k, t in enumerate((1 / 3, 2 / 3)):
            e = _premultiplied_output(tmp_path / f"m.{k + 1:04d}.exr", ("R", "G", "B", "A"))
            expected = (1 - t) * frames["a", k + 1] + t * frames["b", k + 1]
            np.testing.assert_allclose(e.pixels, expected, rtol=1e-5, atol=1e-7)
            assert e.channel("A").min() >= 0.0 and e.channel("A").max() <= 1.0

    def test_an_rgb_input_stays_rgb_and_says_premultiplied(self, tmp_path):
        write_exr(tmp_path / "in.exr", {"R,G,B": np.full((8, 8, 3), 0.5, np.float32)})
        run("fade", tmp_path / "in.exr", "-o", tmp_path / "o.exr", "--level", 0.5, "--color", 1)
        e = _premultiplied_output(tmp_path / "o.exr", ("R", "G", "B"))  # no A invented: alpha is 1
        np.testing.assert_allclose(e.pixels, 0.75)

    def test_a_straight_input_is_premultiplied_on_reading(self, tmp_path):
        straight = np.concatenate([np.broadcast_to(STRAIGHT, (H, W, 3)), _alpha()[..., None]], -1)
        write_exr(tmp_path / "old.exr", {"R,G,B,A": straight}, {PREMULTIPLIED: False})
        assert _header(tmp_path / "old.exr") == 0  # an explicit statement is kept by the writer
        run("fade", tmp_path / "old.exr", "-o", tmp_path / "o.exr", "--level", 1)
        e = _premultiplied_output(tmp_path / "o.exr", ("R", "G", "B", "A"))
        np.testing.assert_allclose(e.pixels[..., :3], STRAIGHT * _alpha()[..., None], rtol=1e-6)

    def test_a_shot_render_frame_of_before_is_premultiplied_on_reading(self, tmp_path):
        """Frames rendered before said it only in the focus record (written here as the old writer did)."""
        straight = np.concatenate(
            [np.full((4, 4, 3), 0.6, np.float32), np.full((4, 4, 1), 0.5, np.float32)], -1
        )
        spec = oiio.ImageSpec(4, 4, 4, oiio.FLOAT)
        spec.channelnames = ("R", "G", "B", "A")
        spec.attribute("cinelens:focus", '{"alpha_premultiplied": false}')
        out = oiio.ImageOutput.create(str(tmp_path / "old.exr"))
        assert out.open(str(tmp_path / "old.exr"), spec) and out.write_image(straight) and out.close()
        assert _header(tmp_path / "old.exr") is None
        run("fade", tmp_path / "old.exr", "-o", tmp_path / "o.exr", "--level", 1)
        np.testing.assert_allclose(read_exr(tmp_path / "o.exr").pixels[..., :3], 0.3, rtol=1e-6)

    def test_the_installed_command_writes_the_header(self, rgba_exr, cinelens_exe):
        out = rgba_exr.parent / "cli.exr"
        r = subprocess.run(
            [*cinelens_exe, "filter", "fade", str(rgba_exr), "-o", str(out), "--level", "0.5"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert r.returncode == 0, r.stderr
        assert _header(out) == 1


class TestLibrary:
    def test_write_exr_says_premultiplied_with_alpha_only(self, tmp_path):
        write_exr(tmp_path / "a.exr", {"R,G,B,A": np.zeros((2, 2, 4), np.float32)})
        write_exr(tmp_path / "b.exr", {"R,G,B": np.zeros((2, 2, 3), np.float32)})
        assert _header(tmp_path / "a.exr") == 1 and _header(tmp_path / "b.exr") is None

    def test_premultiplied_fade_equals_unpremultiply_grade_premultiply(self):
        g = torch.Generator().manual_seed(1)
        a = torch.rand(2, 1, 8, 8, generator=g)
        straight = torch.rand(2, 3, 8, 8, generator=g) * 4
        colour = (0.2, 0.5, 1.5)
        out = fade(straight * a, 0.3, colour, alpha=a)
        ref = (0.3 * straight + 0.7 * torch.tensor(colour).reshape(1, 3, 1, 1)) * a
        assert torch.allclose(out, ref, rtol=1e-5, atol=1e-6)
        assert torch.equal(fade(straight * a, 1.0, colour, alpha=a), straight * a)  # exact end point

    def test_frame_filters_keep_alpha_out_of_exposure_glare_vignetting_and_fade(self):
        rgba = torch.as_tensor(_rgba()).permute(2, 0, 1)[None].contiguous()
        s = {
            "exposure": 1.5,
            "star_points": 6,
            "star_strength": 0.2,
            "star_length_px": 10.0,
            "star_spacing_px": 1.5,
            "fade_amount": 0.5,
            "fade_color": (0.0, 1.0, 0.0),
        }
        out = apply_frame_filters(rgba, s)
        assert torch.equal(out[:, 3], rgba[:, 3])  # exposure no longer scales A
        opaque = out[0, :3, 5, 50]
        expected = 0.5 * torch.as_tensor(STRAIGHT) * 2**1.5 + 0.5 * torch.tensor([0.0, 1.0, 0.0])
        assert torch.allclose(opaque, expected, rtol=1e-4)
        # the fade colour covers what the picture covers: A x colour, none over transparent film
        black = apply_frame_filters(rgba, {**s, "fade_color": (0.0, 0.0, 0.0)})
        added = out[0, 1] - black[0, 1]
        assert torch.allclose(added, 0.5 * rgba[0, 3], atol=1e-6) and torch.all(added[:, :16] == 0.0)

    def test_frame_filters_distortion_moves_alpha(self):
        rgba = torch.as_tensor(_rgba(lamp=False)).permute(2, 0, 1)[None].contiguous()
        out = apply_frame_filters(rgba, {"distortion_k1": -0.2})
        a = out[0, 3]
        assert float(a.min()) >= 0.0 and float(a.max()) <= 1.0
        assert float((a - rgba[0, 3]).abs().max()) > 0.2
        assert torch.allclose(out[0, 0], float(STRAIGHT[0]) * a, atol=1e-6)


class TestRenderAndTrace:
    def test_render_frame_with_distortion_is_premultiplied_rgba(self, tmp_path):
        from cinelens.render import RenderOptions, frame_paths, render_frame, render_key
        from tests.sequences import camera_override

        shot = camera_override(
            tmp_path / "barrel.usda",
            ROOT / "shots" / "focus_pull.usda",
            "custom float cinelens:distortion:k1 = -0.3",
        )
        options = RenderOptions(str(tmp_path / "out"), resolution=(24, 24), aa_levels=0)
        r = render_frame(1, str(shot), options, render_key(shot, options))
        assert r.status == "rendered", r.error
        path = frame_paths(tmp_path / "out", "barrel", 1)["exr"]
        e = read_exr(path)
        # the header repeats what the focus processor says of its colour (True with the sample contract)
        assert _header(path) == int(e.metadata["focus"][PREMULTIPLIED]) == (1 if _CONTRACT else 0)
        a = e.channel("A")
        assert a.min() >= 0.0 and a.max() <= 1.0
        assert a[0, 0] < 0.5 and a[12, 12] > 0.99  # barrel distortion moved the coverage off the corners
        assert np.all(e.pixels[..., :3][a == 0.0] == 0.0)  # no light without coverage (no glare here)

    def test_trace_writes_premultiplied_pinhole_image(self, tmp_path):
        shot = ROOT / "shots" / "potmesil1981.usda"
        res = runner.invoke(
            app, ["trace", str(shot), "--frame", "12", "-o", str(tmp_path), "--scale", "0.0625"]
        )
        assert res.exit_code == 0, res.output
        path = tmp_path / "potmesil1981.0012.exr"
        assert _header(path) == 1
        assert np.all(read_exr(path).channel("A") == 1.0)  # the paper's background sphere covers the film

    def test_pinhole_alpha_from_transparent_misses(self):
        from cinelens.trace.output import pinhole_alpha

        # two samples per pixel of a 2 x 1 frame: the left pixel all hit, the right one half missed
        xy = torch.tensor([[0.25, 0.5], [0.75, 0.5], [1.25, 0.5], [1.75, 0.5]])
        samples = _Samples(xy, torch.full((4,), 0.5), torch.tensor([1.0, 1.0, 1.0, 0.0]))
        result = SimpleNamespace(rgb=torch.zeros(1, 2, 3), samples=samples)
        np.testing.assert_allclose(pinhole_alpha(result), [[1.0, 0.5]])
        result.alpha = torch.tensor([[0.25, 0.75]])  # the tracer's own pin-hole alpha wins
        np.testing.assert_allclose(pinhole_alpha(result), [[0.25, 0.75]])


class _Samples:
    def __init__(self, film_xy, weight, alpha):
        self.film_xy, self.weight, self.alpha = film_xy, weight, alpha

    def __len__(self):
        return int(self.film_xy.shape[0])


@pytest.mark.skipif(
    not _CONTRACT, reason="the focus processor returns premultiplied RGB with the sample contract"
)
def test_focus_command_writes_premultiplied_rgba(tmp_path):
    rgb = np.full((16, 16, 3), 0.5, np.float32)
    write_exr(tmp_path / "in.exr", {"R,G,B": rgb, "Z": np.full((16, 16), 1000.0, np.float32)})
    res = runner.invoke(
        app,
        [
            "focus",
            str(tmp_path / "in.exr"),
            "-o",
            str(tmp_path / "f.exr"),
            "--focal-length",
            "50",
            "--f-stop",
            "8",
            "--focus",
            "1000",
            "--gate",
            "36",
            "--no-preview",
        ],
    )
    assert res.exit_code == 0, res.output
    assert _header(tmp_path / "f.exr") == 1
