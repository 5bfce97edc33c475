"""The paper film's breathing made as an image: the working raster, the limited remap, the choice."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from cinelens.camera import Camera, Filmback, Lens
from cinelens.errors import OptionError
from cinelens.focus import FocusOptions, FocusProcessor
from cinelens.focus.breathing import (
    FINE_AREA_SHARE,
    axis_on_raster,
    axis_pieces,
    magnify_about_axis,
    prefers_image,
    working_filmback,
)
from cinelens.focus.image_input import samples_from_image
from tests.fake_bank import fake_builder, grid_samples

W, H = 48, 40


def _camera(f_number=2.8, focus=300.0, w=W, h=H, offset=(0.0, 0.0)):
    return Camera(Lens(55.0, f_number, focus), Filmback(12.0, 10.0, w, h, *offset))


def _flat_scene(w=W, h=H, seed=3):
    """A renderer's flat RGB + Z: a textured wall at 900 mm behind a sharp square at the focus distance."""
    g = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    wall = 0.2 + 0.6 * ((xx // 3 + yy // 4) % 2)[..., None] * g.uniform(0.5, 1.0, (1, 1, 3))
    near = (np.abs(xx - w * 0.4) < w * 0.15) & (np.abs(yy - h * 0.5) < h * 0.2)
    rgb = np.where(near[..., None], np.array([0.9, 0.3, 0.1]), wall).astype(np.float32)
    depth = np.where(near, 300.0, 900.0).astype(np.float32)
    return rgb, depth


def test_axis_pieces_share_each_output_pixel_and_keep_each_working_pixels_light():
    m, n, c = 1.2345, 37, 15.3
    k0, k1, w0, w1, c0, c1 = axis_pieces(n, c, m)
    assert bool((w0 >= 0).all() and (w1 >= 0).all())
    torch.testing.assert_close(w0 + w1, torch.ones(n, dtype=torch.float64))
    assert bool((c0.abs() <= 0.5 + 1e-12).all() and (c1.abs() <= 0.5 + 1e-12).all())
    # A working pixel wholly inside the magnified range gives its light to output pixels whose shares
    # (each 1 / m of a working pixel's width) add up to m.
    given = torch.zeros(n, dtype=torch.float64).index_add_(0, k0, w0).index_add_(0, k1, w1)
    inner = slice(int(math.ceil(c - c / m)) + 1, int(c + (n - c) / m) - 1)
    torch.testing.assert_close(given[inner], torch.full_like(given[inner], m))


def _opaque(channels: torch.Tensor) -> torch.Tensor:
    """``channels`` (C, H, W) with a coverage of 1 after them."""
    return torch.cat([channels, torch.ones_like(channels[:1])])


def test_magnify_keeps_flat_fields_steps_and_light_and_never_goes_negative():
    fb = Filmback(12.0, 10.0, W, H)
    m = 1.21
    flat = torch.full((2, H, W), 0.37, dtype=torch.float64)
    torch.testing.assert_close(magnify_about_axis(flat, m, fb), flat)
    # A step between two flat regions: the output is the area of each side in each pixel (as the
    # reference's m-px boxes give it), nothing over- or undershoots.
    step = torch.zeros(1, H, W, dtype=torch.float64)
    step[..., 30:] = 1.0
    out = magnify_about_axis(_opaque(step), m, fb)[0]
    cx = W / 2
    edges = (torch.arange(W + 1, dtype=torch.float64) - cx) * (1 / m) + cx
    expect = ((edges[1:] - 30.0).clamp(0, 1 / m) * m).clamp(0, 1)
    torch.testing.assert_close(out, expect.expand(H, W))
    # A smooth ramp is followed by the limited profile, closer than boxes (its mean over each output
    # pixel is exact where the ramp is linear).
    ramp = (torch.arange(W, dtype=torch.float64) + 0.5).expand(1, H, W) / W
    out = magnify_about_axis(_opaque(ramp), m, fb)[0, 5]
    exact = ((edges[1:] + edges[:-1]) / 2) / W
    torch.testing.assert_close(out[2:-2], exact[2:-2])
    # Any non-negative image stays within its range and keeps the light of its centre (m^2 times, its area).
    g = torch.Generator().manual_seed(0)
    img = _opaque(torch.rand(3, H, W, generator=g, dtype=torch.float64) ** 4)
    img[:3, :, :12] = 0.0
    out = magnify_about_axis(img, m, fb)
    assert float(out.min()) >= 0.0 and float(out.max()) <= float(img.max()) + 1e-12
    spot = torch.zeros(1, H, W, dtype=torch.float64)
    spot[0, 20, 24] = 1.0
    assert float(magnify_about_axis(_opaque(spot), m, fb)[0].sum()) == pytest.approx(m * m, rel=1e-12)


def test_magnify_keeps_straight_colour_a_weighted_mean_where_the_coverage_changes():
    fb = Filmback(12.0, 10.0, W, H)
    g = torch.Generator().manual_seed(1)
    straight = (
        torch.rand(3, H, W, generator=g, dtype=torch.float64) * torch.tensor([1.0, 10.0, 0.01])[:, None, None]
    )
    alpha = (torch.rand(1, H, W, generator=g, dtype=torch.float64) > 0.3).double()
    alpha[:, 10:30, 10:30] = 1.0
    out = magnify_about_axis(torch.cat([straight * alpha, alpha]), 1.27, fb)
    reached = out[3] > 0
    assert bool((out[:3, ~reached] == 0).all())
    back = out[:3, reached] / out[3, reached]
    for c in range(3):
        lo, hi = float(straight[c].min()), float(straight[c].max())
        assert float(back[c].min()) >= lo * (1 - 1e-9) and float(back[c].max()) <= hi * (1 + 1e-9)


def test_working_filmback_keeps_the_axis_and_scales_the_pitch():
    fb = Filmback(12.0, 10.0, W, H, 0.5, -0.25)
    wf = working_filmback(fb, 1.3)
    assert wf.film_to_raster(0.0, 0.0) == pytest.approx(fb.film_to_raster(0.0, 0.0))
    assert wf.pixel_pitch_mm == pytest.approx(1.3 * fb.pixel_pitch_mm)
    assert axis_on_raster(fb)
    assert not axis_on_raster(Filmback(12.0, 10.0, W, H, 7.0, 0.0))


def test_auto_takes_the_image_for_a_flat_image_and_the_samples_for_finer_samples():
    cam = _camera()
    rgb, depth = _flat_scene()
    flat = samples_from_image(rgb, depth, camera=cam)
    assert prefers_image(flat, cam.filmback)
    fine = grid_samples(W, H, per_px=2)
    assert not prefers_image(fine, cam.filmback)
    # A few sub-pixel samples (split edge pixels) do not tip it; a share above the threshold does.
    part = grid_samples(W, H, per_px=1)
    part.weight[: int(len(part) * FINE_AREA_SHARE / 2)] = 0.5
    assert prefers_image(part, cam.filmback)
    part.weight[: int(len(part) * FINE_AREA_SHARE * 3)] = 0.5
    assert not prefers_image(part, cam.filmback)


def _both(samples, cam, **kw):
    out = {}
    for by in ("image", "samples"):
        out[by] = FocusProcessor(film="paper", breathing_by=by, bank_builder=fake_builder, **kw)(samples, cam)
    return out["image"], out["samples"]


def test_image_breathing_is_the_reference_where_sharp_and_close_where_blurred():
    # In focus at one depth: the reference's m-px boxes exactly (the remap keeps steps and flat fields).
    cam = _camera(f_number=64.0)
    rgb, _ = _flat_scene()
    depth = np.full(rgb.shape[:2], 300.0, np.float32)
    blocky = np.repeat(np.repeat(rgb[::4, ::4], 4, 0), 4, 1)[:H, :W]  # flat 4-px blocks
    img, ref = _both(
        samples_from_image(blocky, depth, camera=cam, split_edges=False), cam, aperture_sectors=1
    )
    inner = (slice(4, H - 4), slice(4, W - 4))
    diff = (img.image[0] - ref.image[0])[:, inner[0], inner[1]].abs()
    assert float(diff[3].max()) < 1e-5  # coverage 1 either way
    # Blocks of 4 px (4 / m output px): the remap keeps each block's flat inside and its steps.
    assert float(diff.max()) < 1e-5
    # Blurred, two depths: 57 dB from the reference over the frame (measured; docs/focus.md scores both
    # against ray-traced truth), never negative, the same coverage.
    cam = _camera(f_number=2.8)
    rgb, depth = _flat_scene()
    img, ref = _both(samples_from_image(rgb, depth, camera=cam), cam)
    a, b = img.image[0].double(), ref.image[0].double()
    mse = float(((a[:3] - b[:3]) ** 2).mean())
    assert 10 * math.log10(float(b[:3].max()) ** 2 / mse) > 52.0
    assert float(a.min()) >= 0.0
    torch.testing.assert_close(a[3], b[3], atol=1e-5, rtol=0)
    # The same light: the frame's sums agree to the share of light that crosses its border.
    assert float(a[:3].sum()) == pytest.approx(float(b[:3].sum()), rel=1e-3)


def test_the_reference_makes_layers_off_axis_frames_given_tables_and_the_paper_mode():
    cam = _camera()
    rgb, depth = _flat_scene()
    flat = samples_from_image(rgb, depth, camera=cam)
    ref = FocusProcessor(film="paper", breathing_by="samples", bank_builder=fake_builder)(flat, cam)
    auto = FocusProcessor(film="paper", bank_builder=fake_builder)
    made = auto(flat, cam)
    assert not torch.equal(made.rgb, ref.rgb)  # the image path, here
    assert made.metadata["breathing_by"] == "image" and ref.metadata["breathing_by"] == "samples"
    with_layers = auto(flat, cam, layers=True)
    assert torch.equal(with_layers.rgb, ref.rgb)
    off = _camera(offset=(7.0, 0.0))  # the optical axis beyond the raster's right edge
    flat_off = samples_from_image(rgb, depth, camera=off)
    assert torch.equal(
        auto(flat_off, off).rgb,
        FocusProcessor(film="paper", breathing_by="samples", bank_builder=fake_builder)(flat_off, off).rgb,
    )
    given = FocusProcessor(film="paper", bank=ref.bank)(flat, cam)
    assert torch.equal(given.rgb, ref.rgb)
    # Eq. (20) over all samples (mode "paper") is made on the output raster.
    paper = FocusProcessor(film="paper", mode="paper", bank_builder=fake_builder)(flat, cam)
    ref_paper = FocusProcessor(film="paper", mode="paper", breathing_by="samples", bank_builder=fake_builder)
    assert torch.equal(paper.rgb, ref_paper(flat, cam).rgb)


def test_breathing_by_is_checked():
    with pytest.raises(OptionError, match="breathing_by"):
        FocusOptions(breathing_by="resample")
