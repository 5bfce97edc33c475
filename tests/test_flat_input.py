"""Any renderer's flat EXR (RGB(A) + Z) as focus input: right at every silhouette, to the frame's edges.

Real EXRs written here with OpenImageIO, focused through ``cinelens focus`` and through
``samples_from_image`` + ``FocusProcessor``, compared with the closed form of a two-plane scene: a disc (or
a half-plane) of known per-pixel coverage ``cov`` (16 x 16 supersampling) in front of a uniform plane. The
front surface blurred by the PSF table ``T`` the processor used for its depth, over the plane in focus:

    out = (cov x front) conv T + back x (1 - cov conv T)

and with the front in focus, the input itself.
"""

from __future__ import annotations

import re

import numpy as np
import OpenImageIO as oiio
import pytest
import torch
import torch.nn.functional as F
from typer.testing import CliRunner

from cinelens.camera import Camera, Filmback, Lens
from cinelens.cli.app import app
from cinelens.focus import FocusProcessor, build_psf_bank, samples_from_image
from cinelens.focus.image_input import FAR_TOLERANCE_PX, border_px, far_depth_mm
from cinelens.image import read_exr

runner = CliRunner()
N = 80
NEAR_MM, FAR_MM = 1000.0, 2000.0
F_MM, N_STOP, GATE_MM = 100.0, 2.0, 8.0  # 0.1 mm pixels: 12.5 px CoC radius between the two planes
FG = np.array([0.9, 0.2, 0.1])
BG = np.array([0.1, 0.3, 0.8])
LENS_FLAGS = ["--focal-length", str(F_MM), "--f-stop", str(N_STOP), "--gate", str(GATE_MM)]


def camera(focus_mm: float, n: float = N_STOP) -> Camera:
    return Camera(Lens(F_MM, n, focus_mm), Filmback(GATE_MM, GATE_MM, N, N))


def supersampled(inside, ss: int = 16) -> np.ndarray:
    """(N, N) fraction of each pixel where ``inside(x, y)`` holds (ss x ss points per pixel)."""
    o = (np.arange(ss) + 0.5) / ss
    y, x = np.mgrid[0:N, 0:N]
    xs = x[..., None, None] + o[None, None, None, :]
    ys = y[..., None, None] + o[None, None, :, None]
    return inside(xs, ys).mean(axis=(-1, -2))


def disc(cx=39.3, cy=40.6, r=15.0) -> np.ndarray:
    return supersampled(lambda x, y: (x - cx) ** 2 + (y - cy) ** 2 < r * r)


def depth_of(cov, convention, near=NEAR_MM, far=FAR_MM):
    """The silhouette pixels' depth as renderers write it."""
    if convention == "min":  # the nearer surface's
        return np.where(cov > 0, near, far)
    if convention == "single":  # Cycles: one sample per pixel, either side's
        return np.where(np.random.default_rng(11).random(cov.shape) < cov, near, far)
    return cov * near + (1 - cov) * far  # a filtered Z


def write_flat_exr(path, channels: dict[str, np.ndarray]):
    """A float EXR with the named (H, W) channels, through OpenImageIO."""
    names = tuple(channels)
    data = np.stack([np.asarray(channels[n], np.float32) for n in names], -1)
    spec = oiio.ImageSpec(data.shape[1], data.shape[0], len(names), oiio.FLOAT)
    spec.channelnames = names
    if "A" in names:
        spec.alpha_channel = names.index("A")
    if "Z" in names:
        spec.z_channel = names.index("Z")
    spec.attribute("compression", "zip")
    out = oiio.ImageOutput.create(str(path))
    assert out is not None and out.open(str(path), spec), oiio.geterror()
    assert out.write_image(data), out.geterror()
    out.close()
    return path


def scene_exr(path, cov, z, front=FG, back=BG, back_alpha=None):
    c = cov[..., None]
    rgb = c * front + (1 - c) * back * (1 if back_alpha is None else back_alpha)
    ch = {"R": rgb[..., 0], "G": rgb[..., 1], "B": rgb[..., 2], "Z": z}
    if back_alpha is not None:
        ch["A"] = cov + (1 - cov) * back_alpha
    return write_flat_exr(path, ch)


def blurred(cov: np.ndarray, bank, depth_mm: float) -> np.ndarray:
    """``cov conv T`` per channel (C, N, N), T the bank's table at ``depth_mm`` for a pixel-centre sample
    (offset index 1 of 2); beyond the frame ``cov`` continues as its edge (the input's extension)."""
    t = bank.table_for(torch.tensor(depth_mm, dtype=torch.float64)).double()  # (C, G, G, S, S)
    s = t.shape[-1]
    k = t[:, 1, 1].flip(-1, -2)[:, None]  # conv2d correlates: flip for the convolution
    v = torch.tensor(cov, dtype=torch.float64)[None, None]
    v = F.pad(v, (s // 2,) * 4, mode="replicate")
    return F.conv2d(v.expand(1, k.shape[0], -1, -1), k, groups=k.shape[0])[0].numpy()


def closed_form(cov, bank, front_depth, front=FG, back=BG, back_alpha=1.0):
    """Premultiplied RGB (N, N, 3) and alpha (N, N) of the blurred front over the back in focus."""
    b = blurred(cov, bank, front_depth)
    b = np.moveaxis(b if b.shape[0] == 3 else np.repeat(b, 3, 0), 0, -1)
    rgb = b * front + (1 - b) * back * back_alpha
    return rgb, b[..., 0] + (1 - b[..., 0]) * back_alpha


def straight(rgb, alpha, premultiplied: bool):
    if not premultiplied:
        return rgb
    a = alpha[..., None]
    return np.where(a > 0, rgb / np.where(a > 0, a, 1), 0)


def focus_library(path, cam, **opts):
    img = read_exr(path)
    a = img.channel("A") if "A" in img.channels else None
    buf = samples_from_image(img.layer("R", "G", "B"), img.channel("Z"), alpha=a, camera=cam)
    res = FocusProcessor(**opts)(buf, cam)
    rgb = res.rgb[0].permute(1, 2, 0).double().numpy()
    alpha = res.alpha[0, 0].double().numpy()
    return rgb, alpha, res.metadata.get("alpha_premultiplied", False), res.bank


def focus_cli(path, tmp_path, focus_mm, *extra):
    out = tmp_path / "out.exr"
    r = runner.invoke(
        app,
        ["focus", str(path), *LENS_FLAGS, "--focus", str(focus_mm), "--no-preview", "-o", str(out), *extra],
    )
    assert r.exit_code == 0, r.output
    img = read_exr(out)
    px = img.pixels.astype(np.float64)
    return px[..., :3], px[..., 3], bool(img.metadata.get("alpha_premultiplied", False)), img.metadata


def bank_for(cam):
    return build_psf_bank(cam.lens, cam.filmback, NEAR_MM, FAR_MM, model="lommel", film="fixed-fov")


@pytest.mark.parametrize("convention", ["min", "single", "filtered"])
@pytest.mark.parametrize("focused_on", ["plane", "disc"])
@pytest.mark.parametrize("path", ["library", "cli"])
def test_edge_profile_is_the_two_plane_closed_form(tmp_path, convention, focused_on, path):
    cov = disc()
    src = scene_exr(tmp_path / "disc.exr", cov, depth_of(cov, convention))
    focus = FAR_MM if focused_on == "plane" else NEAR_MM
    cam = camera(focus)
    if path == "library":
        rgb, alpha, premult, bank = focus_library(src, cam)
    else:
        rgb, alpha, premult, _ = focus_cli(src, tmp_path, focus)
        bank = bank_for(cam)
    got = straight(rgb, alpha, premult)
    if focused_on == "plane":
        want, _ = closed_form(cov, bank, NEAR_MM)
    else:
        want = cov[..., None] * FG + (1 - cov[..., None]) * BG  # the input
    err = (np.abs(got - want) / np.abs(FG - BG)).max(axis=-1)  # fraction of the step, worst channel
    assert err.max() <= 0.05, (err.max(), np.unravel_index(err.argmax(), err.shape))


def test_without_the_split_the_edge_is_wrong(tmp_path):
    """The defect the split removes: one depth per silhouette pixel gives a ring of the wrong colour."""
    cov = disc()
    src = scene_exr(tmp_path / "disc.exr", cov, depth_of(cov, "filtered"))
    cam = camera(FAR_MM)
    img = read_exr(src)
    buf = samples_from_image(img.layer("R", "G", "B"), img.channel("Z"), camera=cam, split_edges=False)
    res = FocusProcessor()(buf, cam)
    want, _ = closed_form(cov, res.bank, NEAR_MM)
    rgb = straight(
        res.rgb[0].permute(1, 2, 0).double().numpy(),
        res.alpha[0, 0].double().numpy(),
        res.metadata.get("alpha_premultiplied", False),
    )
    assert (np.abs(rgb - want) / np.abs(FG - BG)).max() > 0.2


def half_plane(edge_x=30.4) -> np.ndarray:
    """Coverage of a front surface covering x < edge_x (the frame's left part, beyond its left border too)."""
    return np.clip(edge_x - np.arange(N), 0, 1)[None, :].repeat(N, 0)


@pytest.mark.parametrize("sky", [1e10, np.inf])
@pytest.mark.parametrize("convention", ["min", "single"])
@pytest.mark.parametrize(
    "focus,n",
    [(1e5, 4.0), (5000.0, N_STOP)],
    ids=["sky-sharp", "sky-blurred"],
)
def test_sky_at_no_hit_depths_behind_a_blurred_edge(tmp_path, sky, convention, focus, n):
    """Blender's no-hit 1e10 or inf: the far background, which keeps its colour beyond the edge's CoC."""
    cov = half_plane()
    z = depth_of(cov, convention, far=sky)
    src = scene_exr(tmp_path / "sky.exr", cov, z)
    cam = camera(focus, n)
    rgb, alpha, premult, bank = focus_library(src, cam)
    got = straight(rgb, alpha, premult)
    want, _ = closed_form(cov, bank, NEAR_MM)
    err = (np.abs(got - want) / np.abs(FG - BG)).max(axis=-1)
    assert err.max() <= 0.05, err.max()
    r_front = float(cam.lens.coc_radius_px(NEAR_MM, cam.filmback, "fixed-fov"))
    beyond = np.arange(N) > 30.4 + r_front + 2
    # (the Lommel pattern's rings reach a little beyond the geometric CoC: 1e-3 of the colour)
    np.testing.assert_allclose(got[:, beyond], np.broadcast_to(BG, got[:, beyond].shape), atol=1e-3)
    # Through the command line: the same image.
    rgb_c, alpha_c, premult_c, _ = focus_cli(src, tmp_path, focus, "--f-stop", str(n))
    np.testing.assert_allclose(straight(rgb_c, alpha_c, premult_c), got, atol=2e-3)


def test_a_blurred_object_over_nothing(tmp_path):
    """A = 0 behind the object (transparent film, Z = inf there): the output's alpha is the blurred
    coverage, its colour the object's."""
    cov = half_plane()
    z = np.where(cov > 0, NEAR_MM, np.inf)
    src = scene_exr(tmp_path / "over_nothing.exr", cov, z, back_alpha=0.0)
    cam = camera(5000.0)
    rgb, alpha, premult, bank = focus_library(src, cam)
    _, want_alpha = closed_form(cov, bank, NEAR_MM, back_alpha=0.0)
    assert np.abs(alpha - want_alpha).max() <= 0.05
    col = straight(rgb, alpha, premult)
    seen = alpha > 0.05
    np.testing.assert_allclose(col[seen], np.broadcast_to(FG, col[seen].shape), atol=0.02)
    assert alpha[:, -5:].max() <= 1e-6  # far from the object: nothing


@pytest.mark.parametrize("focus_mm", [NEAR_MM, 1400.0, FAR_MM])
def test_an_opaque_flat_exr_stays_opaque(tmp_path, focus_mm):
    cov = disc()
    z = depth_of(cov, "min", far=1e10)
    src = scene_exr(tmp_path / "opaque.exr", cov, z)
    _, alpha, _, _ = focus_cli(src, tmp_path, focus_mm)
    assert alpha.min() >= 1 - 1e-4, (alpha.min(), np.unravel_index(alpha.argmin(), alpha.shape))


@pytest.mark.parametrize("focus_mm", [NEAR_MM, FAR_MM])
def test_the_frame_edges_stay_opaque(tmp_path, focus_mm):
    """The border extension: a blurred opaque image is opaque to its corners (without it: alpha 0.28)."""
    y, x = np.mgrid[0:N, 0:N]
    z = np.where((x // 20 + y // 20) % 2 == 0, NEAR_MM, FAR_MM)  # blurred squares at the frame's edges
    src = scene_exr(tmp_path / "checker.exr", (z == NEAR_MM).astype(float), z)
    _, alpha, _, _ = focus_cli(src, tmp_path, focus_mm)
    rim = np.zeros((N, N), bool)
    rim[:3], rim[-3:], rim[:, :3], rim[:, -3:] = True, True, True, True
    step = lambda v: np.abs((v + 0.5)[..., None] - np.array([20, 40, 60])).min(-1)  # noqa: E731
    away = (step(x) > 15) & (step(y) > 15)  # beyond the CoC of the squares' depth steps: the corners
    # Blurred squares at the frame's corners keep their whole PSF's light: opaque there.
    assert (rim & away).sum() > 20 and alpha[rim & away].min() >= 1 - 1e-4, alpha[rim & away].min()
    img = read_exr(src)
    cam = camera(focus_mm)
    buf = samples_from_image(img.layer("R", "G", "B"), img.channel("Z"), camera=cam, extend=False)
    res = FocusProcessor()(buf, cam)
    assert float(res.alpha[0, 0].numpy()[rim & away].min()) < 0.5  # the defect, without the extension


def test_far_depth_and_the_border(tmp_path):
    cam = camera(3000.0)
    z_far = far_depth_mm(cam)
    r = lambda z: float(cam.lens.coc_radius_px(z, cam.filmback, "fixed-fov"))  # noqa: E731
    assert abs(r(z_far) - r(float("inf"))) <= FAR_TOLERANCE_PX
    assert z_far >= 100 * 3000.0
    cov = disc()
    z = np.where(cov > 0, NEAR_MM, np.inf)
    z[0, 0], z[0, 1] = 1e10, 3e38
    buf = samples_from_image(np.zeros((N, N, 3)), z, camera=cam)
    pad = border_px(np.where(np.isfinite(z), z, z_far), cam)
    assert pad == int(np.ceil(max(r(NEAR_MM), r(z_far)))) + 2
    assert buf.metadata["border_px"] == pad and buf.metadata["far_depth_mm"] == z_far
    d = buf.depth.double().numpy()
    assert np.isfinite(d).all() and d.max() == pytest.approx(z_far, rel=1e-6)
    xy = buf.film_xy.numpy()
    assert xy.min() == pytest.approx(0.5 - pad) and xy.max() == pytest.approx(N - 0.5 + pad)
    assert float(buf.weight.sum()) == pytest.approx((N + 2 * pad) ** 2, rel=1e-6)  # the pixels tile


def test_samples_carry_alpha_and_the_pixel_footprint():
    cam = camera(FAR_MM)
    cov = disc()
    rgb = cov[..., None] * FG  # premultiplied: the disc over nothing
    z = np.where(cov > 0, NEAR_MM, np.inf)
    buf = samples_from_image(rgb, z, alpha=cov, camera=cam)
    a = buf.alpha.numpy()
    assert np.allclose(buf.footprint.numpy(), 0.5)
    transparent = a == 0
    assert transparent.any() and np.all(buf.rgb.numpy()[transparent] == 0)
    assert (buf.surface_id.numpy()[transparent] == -1).all()
    opaque = buf.weight.numpy() * a
    mixed = (cov > 0) & (cov < 1)
    assert buf.metadata["split_pixels"] >= 0.9 * mixed.sum()
    # The film area of the disc's parts is its area.
    assert float(opaque.sum()) == pytest.approx(cov.sum(), rel=1e-3)


def test_depth_attenuation_is_off_by_default(tmp_path):
    src = scene_exr(tmp_path / "d.exr", disc(), depth_of(disc(), "min"))
    *_, meta = focus_cli(src, tmp_path, FAR_MM)
    assert not meta["depth_attenuation"]
    *_, meta = focus_cli(src, tmp_path, FAR_MM, "--depth-attenuation")
    assert meta["depth_attenuation"]


@pytest.mark.parametrize(
    "channel,value,message",
    [
        ("Z", np.nan, r"3 of 6400 pixels have NaN depth in channel 'Z' \(first at x=5, y=2\)"),
        ("Z", -1.0, r"3 of 6400 pixels have negative or zero depth in channel 'Z' \(first at x=5, y=2\)"),
        (
            "A",
            1.5,
            r"3 of 6400 pixels have NaN or values outside \[0, 1\] in channel 'A' \(first at x=5, y=2\)",
        ),
        (
            "A",
            -0.2,
            r"3 of 6400 pixels have NaN or values outside \[0, 1\] in channel 'A' \(first at x=5, y=2\)",
        ),
        (
            "A",
            np.nan,
            r"3 of 6400 pixels have NaN or values outside \[0, 1\] in channel 'A' \(first at x=5, y=2\)",
        ),
    ],
)
def test_bad_depth_or_alpha_is_a_one_line_error(tmp_path, channel, value, message):
    z = np.full((N, N), 3000.0)
    a = np.ones((N, N))
    target = z if channel == "Z" else a
    target[2, 5] = target[7, 1] = target[9, 40] = value
    grey = np.full((N, N), 0.5)
    src = write_flat_exr(tmp_path / "bad.exr", {"R": grey, "G": grey, "B": grey, "A": a, "Z": z})
    out = tmp_path / "o.exr"
    r = runner.invoke(app, ["focus", str(src), *LENS_FLAGS, "--focus", "3000", "-o", str(out)])
    assert r.exit_code == 2, r.output
    line = r.output.strip()
    assert "\n" not in line and line.startswith("cinelens: error:") and re.search(message, line), line
    assert not out.exists()


@pytest.mark.parametrize("convention", ["min", "single", "filtered"])
def test_a_textured_plane_behind_the_edge(tmp_path, convention):
    """Stripes (period 6 px, +-10 %) on the plane: where the plane shows (outside the disc) the result stays
    near the closed form; a texture is not mistaken for coverage."""
    cov = disc()
    x = np.arange(N)[None, :, None]
    plane = BG * (0.9 + 0.1 * np.sin(2 * np.pi * (x + 0.5) / 6.0))
    rgb = cov[..., None] * FG + (1 - cov[..., None]) * plane
    z = depth_of(cov, convention)
    src = write_flat_exr(tmp_path / "t.exr", {"R": rgb[..., 0], "G": rgb[..., 1], "B": rgb[..., 2], "Z": z})
    cam = camera(FAR_MM)
    got, alpha, premult, bank = focus_library(src, cam)
    b = np.moveaxis(blurred(cov, bank, NEAR_MM), 0, -1)[..., :1]
    want = b * FG + (1 - b) * plane
    err = (np.abs(straight(got, alpha, premult) - want) / np.abs(FG - BG)).max(axis=-1)
    assert err[cov == 0].max() <= 0.08, err[cov == 0].max()
