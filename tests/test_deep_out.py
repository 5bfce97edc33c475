"""``cinelens focus --deep-out``: the layered composite's layers as a standard deep EXR.

The scene: a textured background plane in focus and, in front of it, an opaque disc out of focus, written as
the OpenEXR deep pixels a renderer writes (the disc's sample with its coverage as A, the plane's behind it).
Through the real CLI the deep output must flatten (OpenEXR's front-to-back "over", OpenImageIO's
``flatten``) to the flat output, hold its samples front to back, keep the plane behind the opaque disc, and
read back, through cinelens's own deep reader, as the samples the processor's layers give.
"""

from __future__ import annotations

import json

import numpy as np
import OpenImageIO as oiio
import pytest
import torch
from typer.testing import CliRunner

from cinelens.camera import Camera, Filmback, Lens
from cinelens.cli.app import app
from cinelens.focus import FocusProcessor
from cinelens.focus.deep_layers import deep_layers
from cinelens.image import read_exr, write_exr
from cinelens.image.deep_out import DEEP_OUT_CHANNELS, write_deep_layers
from cinelens.samples.deep_input import deep_samples, read_deep_image

runner = CliRunner()
N = 48
NEAR_MM, FAR_MM = 1000.0, 2000.0
F_MM, N_STOP, GATE_MM = 100.0, 4.0, 4.8  # 0.1 mm pixels: a 6.25 px CoC radius at the disc
FG = np.array([0.9, 0.2, 0.1])
LENS = ["--focal-length", str(F_MM), "--f-stop", str(N_STOP), "--gate", str(GATE_MM), "--depth-units", "mm"]


def scene(cx=23.3, cy=24.6, r=9.0, ss=8):
    """Per pixel (row, col), its deep samples front to back: (R, G, B, A, Z), colour premultiplied."""
    o = (np.arange(ss) + 0.5) / ss
    y, x = np.mgrid[0:N, 0:N]
    xs = x[..., None, None] + o[None, None, None, :]
    ys = y[..., None, None] + o[None, None, :, None]
    cov = ((xs - cx) ** 2 + (ys - cy) ** 2 < r * r).mean(axis=(-1, -2))
    yy, xx = np.mgrid[0:N, 0:N].astype(np.float64)
    back = np.stack(
        [0.2 + 0.15 * np.sin(xx / 2.3), 0.4 + 0.3 * ((xx // 4 + yy // 4) % 2), 0.1 + 0.8 * yy / N], -1
    )
    px = {}
    for i in range(N):
        for j in range(N):
            c = float(cov[i, j])
            px[(i, j)] = ([(*(c * FG), c, NEAR_MM)] if c > 0 else []) + [(*back[i, j], 1.0, FAR_MM)]
    return px, cov


def write_deep(path, pixels):
    """A standard deep EXR (R, G, B, A, Z) holding ``pixels[(row, col)]``, through OpenImageIO's DeepData."""
    spec = oiio.ImageSpec(N, N, 5, oiio.FLOAT)
    spec.channelnames = ("R", "G", "B", "A", "Z")
    spec.alpha_channel, spec.z_channel, spec.deep = 3, 4, True
    spec.attribute("compression", "zips")
    dd = oiio.DeepData()
    dd.init(spec)
    for (i, j), samples in pixels.items():
        dd.set_samples(i * N + j, len(samples))
        for s, vals in enumerate(samples):
            for c, v in enumerate(vals):
                dd.set_deep_value(i * N + j, c, s, float(v))
    out = oiio.ImageOutput.create(str(path))
    assert out is not None and out.open(str(path), spec), oiio.geterror()
    assert out.write_deep_image(dd), out.geterror()
    out.close()
    return path


def focus(src, out, *extra):
    return runner.invoke(
        app, ["focus", str(src), *LENS, "--focus", str(FAR_MM), "--no-preview", "-o", str(out), *extra]
    )


def flatten_oiio(path) -> np.ndarray:
    """OpenImageIO's flattening of a deep file (OpenEXR's rules): (H, W, 4) R, G, B, A."""
    buf = oiio.ImageBufAlgo.flatten(oiio.ImageBuf(str(path)))
    assert not buf.has_error, buf.geterror()
    names = buf.spec().channelnames
    px = buf.get_pixels(oiio.FLOAT)
    return np.stack([px[..., names.index(c)] for c in "RGBA"], -1)


def over(rgba: np.ndarray) -> np.ndarray:
    """Front-to-back over of one pixel's (n, 4) samples."""
    out, t = np.zeros(4), 1.0
    for s in rgba.astype(np.float64):
        out += t * s
        t *= 1.0 - s[3]
    return out


def one_line_exit_2(r, *words):
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, r.output
    for w in words:
        assert w in lines[0], r.output


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One CLI run with --deep-out and --json: (folder, the JSON object, the disc's coverage)."""
    d = tmp_path_factory.mktemp("deep_out")
    pixels, cov = scene()
    src = write_deep(d / "in.exr", pixels)
    r = focus(src, d / "out.exr", "--deep-out", str(d / "deep" / "deep.exr"), "--json")
    assert r.exit_code == 0, r.output
    return d, json.loads(r.output.strip().splitlines()[-1]), cov


def test_deep_output_flattens_to_the_flat_output(run):
    d, res, cov = run
    flat = read_exr(d / "out.exr").pixels
    assert flat[..., 3].min() > 0.999  # the plane covers the film; the disc is blurred over it
    np.testing.assert_allclose(flatten_oiio(d / "deep" / "deep.exr"), flat, atol=1e-5, rtol=0)
    # and the blur is real: the disc's fringe reaches beyond its pin-hole silhouette
    pixels, _ = scene()
    sharp = np.array([[over(np.array(pixels[(i, j)])[:, :4]) for j in range(N)] for i in range(N)])
    assert np.abs(flat - sharp)[cov == 0].max() > 0.1


def test_json_names_the_deep_file_and_its_samples(run):
    d, res, _ = run
    assert res["outputs"] == {"image": str(d / "out.exr"), "deep": str(d / "deep" / "deep.exr")}
    assert res["deep"]["layers"] == 2 and res["deep"]["samples"] > N * N


def test_samples_front_to_back_and_the_plane_kept_behind_the_disc(run):
    d, _, cov = run
    px = read_deep_image(d / "deep" / "deep.exr")
    assert px.tidied == 0  # nothing to split or merge: distinct point samples
    assert np.array_equal(px.zback, px.z)
    spec = oiio.ImageInput.open(str(d / "deep" / "deep.exr"))
    s = spec.spec()
    spec.close()
    assert tuple(s.channelnames) == DEEP_OUT_CHANNELS and s.deep
    assert s.getattribute("cinelens:depth_units") == "mm"
    assert s.getattribute("cinelens:f_number") == pytest.approx(N_STOP)
    # within each pixel the depths increase: the samples are stored front to back, as written
    inp = oiio.ImageInput.open(str(d / "deep" / "deep.exr"))
    dd = inp.read_native_deep_image()
    inp.close()
    counts = np.array([dd.samples(p) for p in range(N * N)])
    for p in np.flatnonzero(counts > 1):
        z = [dd.deep_value(int(p), 4, k) for k in range(counts[p])]
        assert all(a < b for a, b in zip(z, z[1:], strict=False)), (p, z)
    # the disc's layer at its depth in front, the plane's at its depth behind, even where the disc is opaque
    # (within the disc's radius less its blur radius of its centre)
    assert (counts[(cov > 0).ravel()] == 2).all()
    y, x = np.mgrid[0:N, 0:N]
    inside = np.flatnonzero((((x + 0.5 - 23.3) ** 2 + (y + 0.5 - 24.6) ** 2) < 2.0**2).ravel())  # 9 - 6.25 px
    assert inside.size >= 9
    for p in inside.tolist():
        z = [dd.deep_value(p, 4, k) for k in range(2)]
        assert z == pytest.approx([NEAR_MM, FAR_MM], rel=1e-4)
        assert dd.deep_value(p, 3, 0) > 0.99  # the opaque disc hides the plane (but for the PSF's tails)
        assert dd.deep_value(p, 3, 1) == pytest.approx(1.0, abs=1e-5)  # which is still there, whole
    # every pixel the flat output covers has samples; each pixel's samples flatten to it
    flat = read_exr(d / "out.exr").pixels
    q = px.pixel
    for p in range(0, N * N, 97):
        sel = q == p
        np.testing.assert_allclose(
            over(np.column_stack([px.rgb[sel], px.alpha[sel]])), flat.reshape(-1, 4)[p], atol=1e-5
        )


def test_written_samples_read_back_equal(tmp_path):
    """The processor's layers, written by the deep writer, read back through cinelens's deep reader: the
    same pixels, colours, alphas and depths, bit for bit."""
    pixels, _ = scene()
    px = read_deep_image(write_deep(tmp_path / "in.exr", pixels))
    buf = deep_samples(px, far_mm=1e7, border_px=8)
    cam = Camera(Lens(F_MM, N_STOP, FAR_MM), Filmback(GATE_MM, GATE_MM, N, N))
    res = FocusProcessor()(buf, cam, layers=True)
    assert len(res.layers) == 2
    for rgba, z in res.layers:
        assert rgba.shape == (4, N, N) and z.shape == (N, N) and rgba.dtype == torch.float32
    deep = deep_layers(res.layers, N, N)
    write_deep_layers(tmp_path / "deep.exr", deep, {"note": "test"})
    back = read_deep_image(tmp_path / "deep.exr")
    assert np.array_equal(back.pixel, deep.pixel)
    assert np.array_equal(back.rgb, deep.rgba[:, :3])
    assert np.array_equal(back.alpha, deep.rgba[:, 3])
    assert np.array_equal(back.z, deep.depth.astype(np.float64))
    assert back.metadata["note"] == "test" and back.metadata["deep_output"]["samples"] == len(deep)
    # the layers composite to the processor's image
    np.testing.assert_allclose(
        deep.flatten(), res.image[0].permute(1, 2, 0).double().numpy(), atol=1e-5, rtol=0
    )
    # without asking, nothing is kept
    assert FocusProcessor()(buf, cam).layers is None


def test_subpixel_deep_output_flattens_to_the_averaged_output(tmp_path):
    pixels, _ = scene()
    src = write_deep(tmp_path / "in.exr", pixels)
    r = focus(src, tmp_path / "out.exr", "--subpixel", "2", "--deep-out", str(tmp_path / "deep.exr"))
    assert r.exit_code == 0, r.output
    assert "deep.exr" in r.output
    flat = read_exr(tmp_path / "out.exr").pixels
    np.testing.assert_allclose(flatten_oiio(tmp_path / "deep.exr"), flat, atol=1e-5, rtol=0)


def test_bad_deep_out_is_one_line_exit_2_and_writes_nothing(tmp_path):
    src = write_deep(
        tmp_path / "in.exr", {(i, j): [(0.5, 0.5, 0.5, 1.0, FAR_MM)] for i in range(N) for j in range(N)}
    )
    out = tmp_path / "out.exr"
    one_line_exit_2(
        focus(src, out, "--mode", "paper", "--deep-out", str(tmp_path / "d.exr")), "--deep-out", "layered"
    )
    one_line_exit_2(focus(src, out, "--deep-out", str(tmp_path / "d.png")), "--deep-out", ".exr")
    one_line_exit_2(focus(src, out, "--deep-out", str(out)), "--deep-out", "other than")
    (tmp_path / "blocker").write_text("a file in the way")
    one_line_exit_2(
        focus(src, out, "--deep-out", str(tmp_path / "blocker" / "d.exr")), "--deep-out", "blocker"
    )
    (tmp_path / "dir.exr").mkdir()
    one_line_exit_2(focus(src, out, "--deep-out", str(tmp_path / "dir.exr")), "--deep-out", "directory")
    r = runner.invoke(
        app,
        [
            "focus",
            str(tmp_path / "in.####.exr"),
            *LENS,
            "--focus",
            "2000",
            "-o",
            str(tmp_path / "o.####.exr"),
            "--deep-out",
            str(tmp_path / "d.exr"),
        ],
    )
    one_line_exit_2(r, "--deep-out", "single-frame")
    assert not out.exists() and not list(tmp_path.glob("d.*")) and not list(tmp_path.glob(".*tmp*"))


def test_flat_input_deep_output_flattens_to_the_flat_output(tmp_path):
    """A renderer's flat RGB + Z: the layered composite continues the plane under the disc with guessed
    samples; the deep output still flattens to the flat output, its disc and plane layers apart."""
    pixels, cov = scene()
    rgb = np.array([[over(np.array(pixels[(i, j)])[:, :4])[:3] for j in range(N)] for i in range(N)])
    z = np.where(cov > 0.5, NEAR_MM, FAR_MM)
    write_exr(tmp_path / "beauty.exr", {"R,G,B": rgb.astype(np.float32), "Z": z.astype(np.float32)})
    r = focus(tmp_path / "beauty.exr", tmp_path / "out.exr", "--deep-out", str(tmp_path / "deep.exr"))
    assert r.exit_code == 0, r.output
    flat = read_exr(tmp_path / "out.exr").pixels
    np.testing.assert_allclose(flatten_oiio(tmp_path / "deep.exr"), flat, atol=1e-5, rtol=0)
    px = read_deep_image(tmp_path / "deep.exr")
    assert set(np.round(px.z[px.alpha > 0.5]).tolist()) == {NEAR_MM, FAR_MM}


def test_focus_file_refuses_a_deep_output_in_paper_mode(tmp_path):
    from cinelens.errors import OptionError
    from cinelens.render import FocusJob, focus_file

    src = write_deep(tmp_path / "in.exr", {(0, 0): [(0.5, 0.5, 0.5, 1.0, FAR_MM)]})
    job = FocusJob(
        focal_length_mm=F_MM, f_number=N_STOP, focus_distance_mm=FAR_MM, mode="paper", preview=False
    )
    with pytest.raises(OptionError, match="layered"):
        focus_file(src, tmp_path / "out.exr", job, deep_path=tmp_path / "d.exr")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.exr"]
