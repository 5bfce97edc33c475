"""Never worse than doing nothing: as a frame's largest CoC goes to 0, its output goes to its input.

Flat RGB + Z as renderers write them (tests/test_never_negative.py's scenes: a disc over a checker wall,
antialiased by a box or a filter wider than a pixel, Z at the pixel centre, nearest or coverage-weighted,
a transparent sky) through every step a renderer's frame takes (border extension, the mixed-pixel split,
the layered composite). With a geometric PSF (a disc, or the iris's polygon) a frame whose CoCs are all
under 0.5 px across equals its input: each footprint cell's table lies inside its pixel. The default
Lommel PSF adds the lens's diffraction, which is not nothing: the Airy pattern's tail holds ~1/(pi v) of
the light beyond v (an in-focus point at a cell centre of a pixel 25 Airy radii wide still leaves 1.7 %
of its light to the neighbours), so there the output differs from the input by that light, no more.
"""

from __future__ import annotations

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from cinelens.camera import Camera, Filmback, Lens
from cinelens.focus import FocusOptions, FocusProcessor
from cinelens.focus.image_input import samples_from_image
from cinelens.focus.psf_tables import psf_table
from tests.test_never_negative import N, flat_scene


def _largest_coc_px(lens: Lens, fb: Filmback, near: float, far: float) -> float:
    return max(2.0 * lens.coc_radius_px(z, fb, "fixed-fov") for z in (near, far))


def _premultiplied_input(rgb, alpha):
    """The input as the output is compared with it: (H, W, 3) premultiplied colour and (H, W) alpha."""
    return rgb.astype(np.float64), np.ones(rgb.shape[:2]) if alpha is None else alpha.astype(np.float64)


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 10**6),
    pixel_filter=st.sampled_from(["box", "blackman-harris", "gaussian-2px"]),
    z_convention=st.sampled_from(["centre", "nearest", "coverage"]),
    sky=st.sampled_from([None, "inf", "1e10"]),
    f_number=st.sampled_from([11.0, 16.0, 22.0, 32.0]),
    t=st.floats(0.0, 1.0),
    psf=st.sampled_from(["disk", "polygon"]),
)
def test_a_frame_blurred_under_half_a_pixel_is_its_input(
    seed, pixel_filter, z_convention, sky, f_number, t, psf
):
    rgb, z, alpha, (near, far) = flat_scene(seed, pixel_filter, z_convention, sky)
    focus = 1.0 / ((1 - t) / near + t / far)  # between the two surfaces, in dioptres
    fb = Filmback(36.0, 36.0, N, N)
    lens = Lens(55.0, f_number, focus)
    cam = Camera(lens, fb)
    buf = samples_from_image(rgb, z, alpha=alpha, camera=cam)
    sky_mm = buf.metadata.get("far_depth_mm", far) if sky is not None else far  # (the sky's film blurs too)
    assume(_largest_coc_px(lens, fb, near, max(far, sky_mm)) < 0.5)
    out = FocusProcessor(FocusOptions(psf=psf))(buf, cam)
    want_rgb, want_a = _premultiplied_input(rgb, alpha)
    got_rgb = out.rgb[0].permute(1, 2, 0).double().numpy()
    got_a = out.alpha[0, 0].double().numpy()
    span = float(want_rgb.max() - want_rgb.min())
    assert np.abs(got_rgb - want_rgb).max() <= 1e-3 * span
    assert np.abs(got_a - want_a).max() <= 1e-3


def test_with_diffraction_the_difference_is_the_diffraction():
    """The default Lommel PSF at f/22 in focus: every output pixel within the light the Airy tail moves out
    of (or into) a pixel of its input, and that light is what the table says it is (0.8 % here)."""
    rgb, z, _, (near, far) = flat_scene(5, "box", "centre", None)
    fb = Filmback(36.0, 36.0, N, N)
    focus = 2.0 / (1.0 / near + 1.0 / far)
    lens = Lens(55.0, 22.0, focus)
    assert _largest_coc_px(lens, fb, near, far) < 0.5
    cam = Camera(lens, fb)
    out = FocusProcessor(FocusOptions())(samples_from_image(rgb, z, camera=cam), cam)
    got = out.rgb[0].permute(1, 2, 0).double().numpy()
    table = psf_table(lens, fb, focus, offset=(0.25, 0.25))[0]
    c = table.shape[-1] // 2
    leak = max(1.0 - float(table[c, c]), 1.0 - float(psf_table(lens, fb, near, offset=(0.25, 0.25))[0][c, c]))
    span = float(rgb.max() - rgb.min())
    diff = np.abs(got - rgb).max()
    assert 0.005 < leak < 0.05  # the Airy tail: not nothing
    assert 1e-3 * span < diff <= 1.2 * leak * span


def test_a_semi_transparent_pixel_keeps_its_alpha_through_the_cli(tmp_path):
    """A renderer's EXR with fractional A (an antialiased silhouette against an empty sky, a veil at 50 %),
    in focus: every mode gives back the file's alpha and colour. The layered composite gave A / (2 - A)
    (0.33 for 0.5): its transparent film around the layer counted the open part of each pixel twice."""
    from typer.testing import CliRunner

    from cinelens.cli import app
    from cinelens.image import read_exr, write_exr

    n = 24
    rgb = np.full((n, n, 3), 0.3, np.float32)
    a = np.ones((n, n), np.float32)
    z = np.full((n, n), 1000.0, np.float32)
    a[:, :8], rgb[:, :8] = 0.5, 0.15  # a veil
    a[:6, 8:], rgb[:6, 8:], z[:6, 8:] = 0.0, 0.0, np.inf  # sky
    a[6, 8:], rgb[6, 8:] = 0.625, 0.3 * 0.625  # the silhouette's antialiased row
    src = write_exr(tmp_path / "in.exr", {"R,G,B": rgb, "A": a, "Z": z})
    for mode in ("layered", "paper"):
        out = tmp_path / f"{mode}.exr"
        args = ["focus", str(src), "-o", str(out), "-F", "55", "-n", "16", "-U", "1000", "--gate", "36"]
        res = CliRunner().invoke(app, [*args, "--psf", "disk", "--mode", mode, "--no-preview", "-q"])
        assert res.exit_code == 0, res.output
        img = read_exr(out)
        got_a = img.pixels[..., img.channels.index("A")]
        got_r = img.pixels[..., img.channels.index("R")]
        assert np.abs(got_a - a).max() < 1e-5, mode
        assert np.abs(got_r - rgb[..., 0]).max() < 1e-5, mode


def test_point_samples_of_fractional_opacity_keep_it_in_the_layered_composite():
    """Any sample source (a program's SampleBuffer, a deep file's pixels) with 0 < alpha < 1: the layered
    composite gives the frame the samples' own alpha and light, as eq. (20) over them does."""
    import torch

    from cinelens.samples import SampleBuffer
    from cinelens.samples.coverage import alpha_as_coverage

    n = 16
    yy, xx = torch.meshgrid(torch.arange(n) + 0.5, torch.arange(n) + 0.5, indexing="ij")
    alpha = torch.rand(n * n, generator=torch.Generator().manual_seed(3)) * 0.9 + 0.05
    rgb = torch.full((n * n, 3), 0.4) * alpha[:, None]  # premultiplied
    buf = SampleBuffer(
        torch.stack([xx.flatten(), yy.flatten()], 1),
        rgb,
        torch.full((n * n,), 1000.0),
        torch.zeros(n * n, dtype=torch.int32),
        n,
        n,
        alpha=alpha,
        footprint=torch.full((n * n, 4), 0.5),
    )
    split = alpha_as_coverage(buf)
    assert len(split) == 2 * n * n and set(split.alpha.unique().tolist()) == {0.0, 1.0}
    light = (split.rgb * split.weight[:, None]).sum(0)
    assert torch.allclose(light, (buf.rgb * buf.weight[:, None]).sum(0), rtol=1e-5)
    cam = Camera(Lens(55.0, 16.0, 1000.0), Filmback(36.0, 36.0, n, n))
    for mode in ("layered", "paper"):
        out = FocusProcessor(FocusOptions(psf="disk", mode=mode))(buf, cam)
        assert torch.allclose(out.alpha[0, 0].flatten(), alpha, atol=1e-5), mode
        assert torch.allclose(out.rgb[0, 0].flatten(), rgb[:, 0], atol=1e-5), mode


def test_a_silhouette_in_focus_against_an_empty_sky_stays_sharp():
    """A disc in focus against nothing (A = 0, Z = inf), antialiased by a box, Z from the ray through the
    pixel centre: the silhouette's pixels whose centre ray missed have A > 0 but Z = inf. They take their
    covered neighbours' depth (the surface that covers them is there), so the in-focus disc comes out as
    it went in; at the far background's depth they were blurred as far as the sky's CoC (1.5 px here) and
    the disc's edge lost up to 39 % of its alpha here (30 % on a Mitsuba render of such a case)."""
    n, ss = 96, 8
    y, x = (np.mgrid[0 : n * ss, 0 : n * ss] + 0.5) / ss
    inside = (x - 47.3) ** 2 + (y - 48.6) ** 2 < 30.0**2
    a = inside.reshape(n, ss, n, ss).mean(axis=(1, 3))
    rgb = a[..., None] * np.array([0.8, 0.9, 1.0])
    centre = inside[ss // 2 :: ss, ss // 2 :: ss]
    z = np.where(centre, 600.0, np.inf)
    assert ((a > 0) & ~centre).sum() > 20  # silhouette pixels whose centre ray missed
    cam = Camera(Lens(50.0, 22.0, 600.0), Filmback(12.0, 12.0, n, n))  # the sky's CoC: 1.5 px across
    buf = samples_from_image(rgb.astype(np.float32), z, alpha=a.astype(np.float32), camera=cam)
    assert buf.metadata["sky_edge_pixels"] == int(((a > 0) & ~centre).sum())
    out = FocusProcessor(FocusOptions(psf="disk"))(buf, cam)
    assert np.abs(out.alpha[0, 0].double().numpy() - a).max() < 1e-3
    assert np.abs(out.rgb[0].permute(1, 2, 0).double().numpy() - rgb).max() < 1e-3


def test_a_far_surface_beside_a_near_one_keeps_its_depth():
    """The sky-edge rule moves only partly covered pixels: an opaque far surface (a mountain at the far
    background's depth) beside a near object keeps its depth, and its pixels blur as far ones."""
    n = 32
    rgb = np.full((n, n, 3), 0.5, np.float32)
    a = np.ones((n, n), np.float32)
    z = np.full((n, n), 1e12)  # a mountain beyond the far background
    z[:, :10] = 600.0  # a tree in front
    cam = Camera(Lens(50.0, 2.8, 600.0), Filmback(24.0, 24.0, n, n))
    buf = samples_from_image(rgb, z, alpha=a, camera=cam)
    assert buf.metadata["sky_edge_pixels"] == 0
    on_frame = (buf.film_xy[:, 0] > 10.5) & (buf.film_xy[:, 0] < n) & (buf.film_xy[:, 1] > 0)
    assert float(buf.depth[on_frame].min()) == buf.metadata["far_depth_mm"]
