"""``cinelens filter ...``: every command on real EXRs, and every error case (one line, exit code)."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
from typer.testing import CliRunner

from cinelens.cli.app import app
from cinelens.image import read_exr, write_exr

runner = CliRunner()


@pytest.fixture
def scene(tmp_path):
    img = np.full((48, 64, 3), 0.02, np.float32)
    img[24, 32] = 400.0
    z = np.full((48, 64), 2000.0, np.float32)
    z[:, :20] = 500.0
    write_exr(tmp_path / "in.exr", {"R,G,B": img, "Z": z}, {"shot": "test"})
    return tmp_path


def run(*args):
    return runner.invoke(app, ["filter", *map(str, args)])


def _ok(res):
    assert res.exit_code == 0, res.output
    return res


class TestCommands:
    def test_star(self, scene):
        out = scene / "star.exr"
        res = _ok(
            run(
                "star",
                scene / "in.exr",
                "-o",
                out,
                "--points",
                4,
                "--length",
                12,
                "--spacing",
                1.5,
                "--strength",
                0.2,
            )
        )
        assert "4-point star" in res.output
        e, src = read_exr(out), read_exr(scene / "in.exr")
        assert e.channels == ("R", "G", "B", "Z") and e.metadata["filter"] == "star"
        assert e.metadata["shot"] == "test"  # input metadata kept
        assert np.array_equal(e.channel("Z"), src.channel("Z"))
        assert e.pixels[..., :3].sum() == pytest.approx(src.pixels[..., :3].sum(), rel=1e-4)
        assert e.channel("G")[24, 32] == pytest.approx(0.8 * 400 + 0.8 * 0.02, rel=1e-3)
        assert e.channel("G")[24, 32 + 6] > 0.05  # a spike

    def test_diffraction(self, scene):
        out = scene / "d.exr"
        res = _ok(run("diffraction", scene / "in.exr", "-o", out, "--scale", 3, "--size", 31, "--blades", 5))
        assert "5-blade" in res.output
        e = read_exr(out)
        assert e.pixels[..., :3].sum() == pytest.approx(
            read_exr(scene / "in.exr").pixels[..., :3].sum(), rel=1e-4
        )
        assert e.channel("R")[24, 32] < 400 * 0.7

    def test_distort_round_trip_and_st_map(self, scene):
        yy, xx = np.mgrid[0:48, 0:64].astype(np.float32)
        smooth = np.stack([0.5 + 0.3 * np.sin(xx / 9) * np.cos(yy / 7)] * 3, axis=-1).astype(np.float32)
        write_exr(scene / "s.exr", {"R,G,B": smooth, "Z": np.full((48, 64), 7.0, np.float32)})
        _ok(
            run(
                "distort",
                scene / "s.exr",
                "-o",
                scene / "d.exr",
                "--k1",
                -0.05,
                "--p1",
                0.001,
                "--st-map",
                scene / "st.exr",
            )
        )
        _ok(
            run(
                "distort", scene / "d.exr", "-o", scene / "u.exr", "--k1", -0.05, "--p1", 0.001, "--undistort"
            )
        )
        back = read_exr(scene / "u.exr").pixels
        assert np.abs(back[8:-8, 10:-10, :3] - smooth[8:-8, 10:-10]).max() < 0.02
        assert np.all(read_exr(scene / "d.exr").channel("Z")[5:-5, 5:-5] == 7.0)  # nearest: no invented depth
        st = read_exr(scene / "st.exr")
        assert st.channels == ("R", "G", "B") and st.metadata["st_map"]["direction"] == "distort"
        assert st.channel("R")[24, 32] == pytest.approx(32.5 / 64, abs=2e-3)

    def test_distort_alpha_is_filtered_depth_is_nearest(self, tmp_path):
        rgba = np.ones((40, 60, 4), np.float32)
        rgba[:, 45:, 3] = 0.0  # alpha edge, off the centre column (which the warp keeps)
        z = np.where(np.arange(60)[None, :] < 45, 100.0, 900.0).astype(np.float32) * np.ones(
            (40, 1), np.float32
        )
        write_exr(tmp_path / "a.exr", {"R,G,B,A": rgba, "Z": z})
        _ok(
            run(
                "distort",
                tmp_path / "a.exr",
                "-o",
                tmp_path / "o.exr",
                "--k1",
                "0.08",
                "--filter",
                "bilinear",
            )
        )
        e = read_exr(tmp_path / "o.exr")
        a = e.channel("A")[5:-5, 5:-5]
        assert np.any((a > 0.05) & (a < 0.95))  # a filtered alpha edge
        assert set(np.unique(e.channel("Z")[5:-5, 5:-5])) <= {100.0, 900.0}  # no invented depth

    @pytest.mark.parametrize("undistort", [False, True])
    def test_distort_does_not_ring_on_hdr_highlights(self, tmp_path, undistort):
        """Street lamps (1000x the background) on a dim frame: the bicubic warp may not undershoot or
        overshoot, so no black rings and no negative light; each lamp keeps its energy."""
        img = np.full((90, 160, 3), 0.02, np.float32)
        lamps = [(y, x) for y in (10, 44, 78) for x in (12, 58, 80, 101, 146)]
        for y, x in lamps:
            img[y : y + 2, x : x + 2] = 1000.0
        write_exr(tmp_path / "hdr.exr", {"R,G,B": img})
        args = ["distort", tmp_path / "hdr.exr", "-o", tmp_path / "o.exr", "--k1", "-0.08", "--k2", "0.01"]
        _ok(run(*args, *(["--undistort"] if undistort else [])))
        out = read_exr(tmp_path / "o.exr").channel("R")
        assert out.min() >= 0.0
        assert out.max() <= 1000.0 * (1 + 1e-6)
        # the lamp at the centre of the frame: its light stays within 1 % (the warp is near identity there)
        centre = out[38:56, 71:89].sum() - 0.02 * 18 * 18
        assert centre == pytest.approx(4 * 1000.0, rel=0.01)
        # no dark ring: the background next to every lamp stays at its level (within the cubic's smoothing)
        assert np.percentile(out[5:-5, 5:-5], 1) >= 0.02 * 0.98

    def test_vignette(self, scene):
        _ok(
            run(
                "distort",
                scene / "in.exr",
                "-o",
                scene / "v.exr",
                "--vignette",
                "--focal-length",
                20,
                "--gate-width",
                36,
            )
        )
        v, src = read_exr(scene / "v.exr").channel("R"), read_exr(scene / "in.exr").channel("R")
        assert v[0, 0] < src[0, 0] * 0.8 and v[24, 32] == pytest.approx(src[24, 32], rel=1e-3)

    def test_fade(self, scene):
        _ok(run("fade", scene / "in.exr", "-o", scene / "black.exr", "--level", 0))
        e = read_exr(scene / "black.exr")
        assert np.all(e.pixels[..., :3] == 0.0) and np.array_equal(
            e.channel("Z"), read_exr(scene / "in.exr").channel("Z")
        )
        _ok(run("fade", scene / "in.exr", "-o", scene / "same.exr", "--level", 1))
        assert np.array_equal(read_exr(scene / "same.exr").pixels, read_exr(scene / "in.exr").pixels)
        _ok(
            run(
                "fade",
                scene / "in.exr",
                "-o",
                scene / "w.exr",
                "--level",
                0.5,
                "--color",
                "1,1,1",
                "--exposure",
                1,
            )
        )
        assert read_exr(scene / "w.exr").channel("R")[0, 0] == pytest.approx(0.5 * 0.04 + 0.5)

    def test_dissolve(self, tmp_path):
        for i in range(1, 5):
            write_exr(tmp_path / f"a.{i:04d}.exr", {"R,G,B": np.full((4, 6, 3), 1.0, np.float32)})
        for i in range(10, 13):
            write_exr(tmp_path / f"b_{i}.exr", {"R,G,B": np.full((4, 6, 3), 4.0, np.float32)})
        res = runner.invoke(
            app,
            [
                "filter",
                "dissolve",
                str(tmp_path / "a.####.exr"),
                str(tmp_path / "b_%d.exr"),
                "-o",
                str(tmp_path / "o.%03d.exr"),
                "--overlap",
                "2",
            ],
        )
        _ok(res)
        vals = [float(read_exr(tmp_path / f"o.{i:03d}.exr").pixels[0, 0, 0]) for i in range(1, 6)]
        assert vals == pytest.approx([1.0, 1.0, 1 + 3 / 3, 1 + 3 * 2 / 3, 4.0])
        assert not (tmp_path / "o.006.exr").exists()


class TestErrors:
    @pytest.mark.parametrize(
        "args,message",
        [
            (["star", "{in}", "-o", "{out}", "--points", "5"], "--points: invalid value 5"),
            (["star", "{in}", "-o", "{out}", "--strength", "1.5"], "--strength"),
            (["star", "{in}", "-o", "{out}", "--strength", "x"], "--strength"),
            (["star", "{in}", "-o", "{out}", "--threshold", "-1"], "--threshold"),
            (["star", "{in}", "-o", "{out}", "--length", "10", "--spacing", "12"], "--spacing"),
            (["star", "{in}", "-o", "{out}", "--length", "0"], "--length"),
            (["star", "{in}", "-o", "{out}", "--falloff", "-3"], "--falloff"),
            (["star", "{in}", "-o", "{out}", "--size", "40"], "--size"),
            (["star", "{in}", "-o", "{out}", "--blades", "2"], "blades"),
            (["star", "{in}", "-o", "{out}", "--curvature", "2"], "curvature"),
            (["star", "{in}", "-o", "{out}", "--rgb-channels", "R,G"], "--rgb-channels"),
            (["star", "{in}", "-o", "{out}", "--rgb-channels", "X,Y,W"], "no channel 'X'"),
            (["star", "{in}", "-o", "{dir}/out.png"], "ending in .exr"),
            (["star", "{in}", "-o", "{in}/out.exr"], "is not a directory"),
            (["star", "{in}", "-o", "{out}", "--device", "tpu"], "--device"),
            (["diffraction", "{in}", "-o", "{out}", "--f-stop", "0"], "--f-stop"),
            (["diffraction", "{in}", "-o", "{out}", "--scale", "-2"], "--scale"),
            (["diffraction", "{in}", "-o", "{out}", "--pixel-um", "abc"], "--pixel-um"),
            (["diffraction", "{in}", "-o", "{out}", "--size", "0"], "--size"),
            (["distort", "{in}", "-o", "{out}", "--k1", "inf"], "--k1"),
            (["distort", "{in}", "-o", "{out}", "--filter", "sinc"], "--filter"),
            (["distort", "{in}", "-o", "{out}", "--supersample", "0"], "--supersample"),
            (["distort", "{in}", "-o", "{out}", "--supersample", "lots"], "--supersample"),
            (["distort", "{in}", "-o", "{out}", "--centre", "1"], "--centre"),
            (["distort", "{in}", "-o", "{out}", "--focal-px", "0"], "--focal-px"),
            (["distort", "{in}", "-o", "{out}", "--vignette", "--focal-length", "-5"], "--focal-length"),
            (["distort", "{in}", "-o", "{out}", "--st-map", "{dir}/st.tif"], "ending in .exr"),
            (["fade", "{in}", "-o", "{out}", "--level", "2"], "--level"),
            (["fade", "{in}", "-o", "{out}", "--level", "0.5", "--color", "1,2"], "--color"),
            (["fade", "{in}", "-o", "{out}", "--level", "0.5", "--color", "-1"], "--color"),
            (["fade", "{in}", "-o", "{out}", "--level", "0.5", "--exposure", "nan"], "--exposure"),
        ],
    )
    def test_option_errors(self, scene, args, message):
        args = [a.format(**{"in": scene / "in.exr", "out": scene / "out.exr", "dir": scene}) for a in args]
        res = run(*args)
        assert res.exit_code == 2, res.output
        lines = [ln for ln in res.output.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("cinelens: error: ") and message in lines[0]
        assert not (scene / "out.exr").exists()

    def test_missing_input(self, tmp_path):
        res = run("star", tmp_path / "nope.exr", "-o", tmp_path / "o.exr")
        assert res.exit_code == 2 and "no such file" in res.output and "Traceback" not in res.output

    def test_corrupt_input(self, tmp_path):
        (tmp_path / "bad.exr").write_bytes(b"not an exr")
        res = run("fade", tmp_path / "bad.exr", "-o", tmp_path / "o.exr", "--level", "1")
        assert res.exit_code == 2 and "cannot read" in res.output

    def test_missing_required_options(self, scene):
        res = run("fade", scene / "in.exr", "-o", scene / "o.exr")
        assert res.exit_code == 2 and "--level" in res.output
        res = run("star", scene / "in.exr")
        assert res.exit_code == 2 and "--output" in res.output

    def test_dissolve_errors(self, tmp_path):
        for i in range(1, 3):
            write_exr(tmp_path / f"a.{i}.exr", {"R,G,B": np.ones((4, 6, 3), np.float32)})
            write_exr(tmp_path / f"b.{i}.exr", {"R,G,B": np.ones((4, 5, 3), np.float32)})
            write_exr(tmp_path / f"c.{i}.exr", {"R,G,B,A": np.ones((4, 6, 4), np.float32)})
        d = str(tmp_path)
        cases = [
            ([f"{d}/x.#.exr", f"{d}/a.#.exr", "-o", f"{d}/o.#.exr", "--overlap", "1"], 2, "no frames match"),
            (
                [f"{d}/a.#.exr", f"{d}/nodir/b.#.exr", "-o", f"{d}/o.#.exr", "--overlap", "1"],
                2,
                "does not exist",
            ),
            ([f"{d}/a.#.exr", f"{d}/a.#.exr", "-o", f"{d}/o.#.exr", "--overlap", "3"], 2, "--overlap"),
            ([f"{d}/a.#.exr", f"{d}/a.#.exr", "-o", f"{d}/o.exr", "--overlap", "1"], 2, "frame token"),
            ([f"{d}/a.#.exr", f"{d}/b.#.exr", "-o", f"{d}/o.#.exr", "--overlap", "1"], 2, "does not match"),
            ([f"{d}/a.#.exr", f"{d}/c.#.exr", "-o", f"{d}/o.#.exr", "--overlap", "1"], 2, "does not match"),
            ([f"{d}/a.#.exr", f"{d}/single.exr", "-o", f"{d}/o.#.exr", "--overlap", "1"], 2, "no such file"),
        ]
        for args, code, msg in cases:
            res = runner.invoke(app, ["filter", "dissolve", *args])
            assert res.exit_code == code, (args, res.output)
            assert msg in res.output and "Traceback" not in res.output, (args, res.output)


def test_real_entry_point(scene, cinelens_exe):
    out = scene / "f.exr"
    p = subprocess.run(
        [*cinelens_exe, "filter", "fade", str(scene / "in.exr"), "-o", str(out), "--level", "0.25"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr
    assert read_exr(out).channel("R")[0, 0] == pytest.approx(0.25 * 0.02)
    p = subprocess.run(
        [*cinelens_exe, "filter", "star", str(scene / "in.exr"), "-o", str(out), "--points", "7"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2
    assert p.stderr.splitlines()[0] == "cinelens: error: --points: invalid value 7: expected 4, 6 or 8"
    p = subprocess.run([*cinelens_exe, "filter", "--help"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and "dissolve" in p.stdout


@pytest.mark.parametrize("command", [["star", "--points", "6"], ["diffraction"]])
def test_star_and_diffraction_of_non_negative_light_stay_non_negative(tmp_path, cinelens_exe, command):
    """A bright point on black: the FFT's roundoff must not leave negative light around it."""
    img = np.zeros((64, 96, 3), np.float32)
    img[30, 40] = 5000.0
    write_exr(tmp_path / "p.exr", {"R,G,B": img})
    out = tmp_path / "o.exr"
    p = subprocess.run(
        [*cinelens_exe, "filter", command[0], str(tmp_path / "p.exr"), "-o", str(out), *command[1:]],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr
    rgb = read_exr(out).layer("R", "G", "B")
    assert float(rgb.min()) >= 0.0
    assert float(rgb.sum()) > 0.5 * 3 * 5000.0  # the light is still there


@pytest.mark.parametrize("k1", [-0.2, -0.3])
@pytest.mark.parametrize("supersample", ["1", "4"])
def test_strong_barrel_distortion_leaves_nothing_outside_the_warped_image(tmp_path, k1, supersample):
    """Past the lens's fold (r (1 + k1 r²) turns back) Newton found roots on the far branch, whose Jacobian
    determinant is positive too: ~10 isolated 2 x 2 dots of the image in the black outside it. The inverse
    is taken on the lens's own branch only (both eigenvalues of the Jacobian > 0)."""
    from scipy import ndimage

    src = write_exr(tmp_path / "flat.exr", {"R,G,B,A": np.full((256, 256, 4), 1.0, np.float32)})
    out = tmp_path / "d.exr"
    args = ["filter", "distort", str(src), "-o", str(out), "--k1", str(k1), "--supersample", supersample]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    alpha = read_exr(out).layer("A").reshape(256, 256)
    _, pieces = ndimage.label(alpha > 0.01)
    assert pieces == 1
    assert alpha[128, 128] > 0.99 and alpha[0, 0] == 0.0  # the centre kept, the corners outside
