"""Mixed antialiased silhouette pixels split into their two surfaces (cinelens.focus.edge_pixels).

No focus processor here: the split itself against the coverage each pixel really has (a disc's area per
pixel by 16 x 16 supersampling) under the three ways renderers write a silhouette pixel's depth.
"""

from __future__ import annotations

import numpy as np
import pytest

from cinelens.camera import Camera, Filmback, Lens
from cinelens.focus.edge_pixels import KEEP_OWN_DEPTH_PX, MIN_FRACTION, edge_candidates, split_edge_pixels
from cinelens.focus.image_input import defocus_px

N = 64
NEAR_MM, FAR_MM = 1000.0, 2000.0
#: 100 mm f/2 focused on the far plane, 0.1 mm pixels: the near plane's CoC radius is 12.5 px.
CAM = Camera(Lens(100.0, 2.0, FAR_MM), Filmback(6.4, 6.4, N, N))
FG = np.array([0.9, 0.2, 0.1])
BG = np.array([0.1, 0.3, 0.8])


def disc_coverage(cx=31.3, cy=32.6, r=17.0, n=N, ss=16) -> np.ndarray:
    """(n, n) area of the disc in each pixel, by ss x ss supersampling."""
    o = (np.arange(ss) + 0.5) / ss
    y, x = np.mgrid[0:n, 0:n]
    xs = x[..., None, None] + o[None, None, None, :]
    ys = y[..., None, None] + o[None, None, :, None]
    return (((xs - cx) ** 2 + (ys - cy) ** 2) < r * r).mean(axis=(-1, -2))


def depth_of(cov: np.ndarray, convention: str, rng=None) -> np.ndarray:
    """A silhouette pixel's depth as a renderer writes it: min filter, one sample's, coverage-weighted."""
    if convention == "min":
        return np.where(cov > 0, NEAR_MM, FAR_MM)
    if convention == "single":  # Cycles: the pixel's one Z sample hit the disc with probability cov
        rng = rng or np.random.default_rng(7)
        return np.where(rng.random(cov.shape) < cov, NEAR_MM, FAR_MM)
    return cov * NEAR_MM + (1 - cov) * FAR_MM


def rgba_of(cov, fg=FG, bg=BG, bg_alpha=1.0) -> np.ndarray:
    c = cov[..., None]
    rgb = c * fg + (1 - c) * bg * bg_alpha
    return np.concatenate([rgb, c + (1 - c) * bg_alpha], -1)


def split(rgba, z):
    return split_edge_pixels(rgba, z, defocus_px(z, CAM))


def per_pixel(es, field, fill=np.nan):
    out = np.full(N * N, fill, dtype=np.float64)
    out[es.index] = getattr(es, field) if field != "split" else es.split
    return out


@pytest.mark.parametrize("convention", ["min", "single", "filtered"])
def test_coverage_and_depths_of_every_mixed_pixel(convention):
    cov = disc_coverage()
    z = depth_of(cov, convention)
    rgba = rgba_of(cov)
    es = split(rgba, z)
    mixed = ((cov > 0) & (cov < 1)).ravel()
    c = per_pixel(es, "coverage")
    assert not np.isnan(c[mixed]).any()  # every mixed pixel found
    np.testing.assert_allclose(c[mixed], cov.ravel()[mixed], atol=1e-4)
    two = per_pixel(es, "split", 0) > 0
    between = mixed & (cov.ravel() > MIN_FRACTION) & (cov.ravel() < 1 - MIN_FRACTION)
    assert two[between].all()
    # Each part at its own surface's depth, within KEEP_OWN_DEPTH_PX of defocus (a filtered Z's in-between
    # depth is kept only that close to a side).
    sel = np.flatnonzero(two[es.index])
    tol = KEEP_OWN_DEPTH_PX + 1e-3
    np.testing.assert_allclose(defocus_px(es.near_depth_mm[sel], CAM), defocus_px(NEAR_MM, CAM), atol=tol)
    np.testing.assert_allclose(defocus_px(es.far_depth_mm[sel], CAM), defocus_px(FAR_MM, CAM), atol=tol)
    np.testing.assert_allclose(es.near_rgba[sel, :3], np.broadcast_to(FG, (len(sel), 3)), atol=2e-3)
    np.testing.assert_allclose(es.far_rgba[sel, :3], np.broadcast_to(BG, (len(sel), 3)), atol=2e-3)
    # The pixel's light is kept exactly: c near + (1 - c) far = the pixel.
    cc = es.coverage[:, None].astype(np.float64)
    total = cc * es.near_rgba + (1 - cc) * es.far_rgba
    np.testing.assert_allclose(total, rgba.reshape(-1, 4)[es.index], atol=1e-4)


def test_one_sample_pixels_get_their_own_sides_depth():
    """Cycles' single Z sample may miss the surface that covers most of the pixel: its parts still go to the
    right depths, and a pixel wholly on one side (within MIN_FRACTION) is one sample at that side's depth."""
    cov = disc_coverage()
    z = depth_of(cov, "single")
    es = split(rgba_of(cov), z)
    c, near_z, far_z = (per_pixel(es, f) for f in ("coverage", "near_depth_mm", "far_depth_mm"))
    missed = (cov.ravel() > 0.5) & (z.ravel() == FAR_MM)  # mostly disc, Z on the plane
    assert missed.sum() >= 5  # the seeded draw has some
    np.testing.assert_allclose(c[missed], cov.ravel()[missed], atol=1e-3)
    np.testing.assert_allclose(near_z[missed], NEAR_MM, rtol=1e-4)
    # Draws that missed the other way round: nearly all disc with the plane's Z, a sliver with the disc's.
    z2 = z.copy()
    mostly = (cov >= 1 - MIN_FRACTION / 2) & (cov < 1)
    sliver = (cov > 0) & (cov <= MIN_FRACTION / 2)
    assert mostly.any() and sliver.any()
    z2[mostly], z2[sliver] = FAR_MM, NEAR_MM
    es = split(rgba_of(cov), z2)
    c, near_z, far_z = (per_pixel(es, f) for f in ("coverage", "near_depth_mm", "far_depth_mm"))
    two = per_pixel(es, "split", 0) > 0
    m, sl = mostly.ravel(), sliver.ravel()
    assert (c[m] >= 1 - MIN_FRACTION).all() and not two[m].any()  # one sample ...
    np.testing.assert_allclose(near_z[m], NEAR_MM, rtol=1e-4)  # ... at the disc's depth
    assert (c[sl] <= MIN_FRACTION).all() and not two[sl].any()
    np.testing.assert_allclose(far_z[sl], FAR_MM, rtol=1e-4)


def test_over_transparency_the_coverage_is_the_alpha():
    """An object over nothing (A = 0, RGB = 0 behind it): c is the pixel's A, the far part transparent."""
    cov = disc_coverage()
    rgba = rgba_of(cov, bg_alpha=0.0)
    z = np.where(cov > 0, NEAR_MM, 1e7)  # the far background behind the object
    es = split(rgba, z)
    mixed = ((cov > MIN_FRACTION) & (cov < 1)).ravel()
    c = per_pixel(es, "coverage")
    np.testing.assert_allclose(c[mixed], cov.ravel()[mixed], atol=1e-4)
    # A faint pixel (coverage within MIN_FRACTION of nothing) is one faint sample of the disc, not of the
    # nothing behind it.
    faint = ((cov > 0) & (cov <= MIN_FRACTION)).ravel()
    assert faint.any() and (c[faint] == 1).all()
    k = np.flatnonzero(faint[es.index])
    np.testing.assert_allclose(es.near_rgba[k], rgba.reshape(-1, 4)[es.index[k]], atol=1e-6)
    np.testing.assert_allclose(es.near_depth_mm[k], NEAR_MM, rtol=1e-4)
    sel = es.split
    assert sel.sum() > 50
    np.testing.assert_allclose(es.far_rgba[sel], 0.0, atol=1e-5)
    np.testing.assert_allclose(es.near_rgba[sel, 3], 1.0, atol=1e-5)


def test_same_colours_fall_back_on_the_depth_position():
    """Two surfaces of one colour: a filtered Z still says how much of each the pixel holds."""
    cov = disc_coverage()
    rgba = rgba_of(cov, fg=BG)
    es = split(rgba, depth_of(cov, "filtered"))
    mixed = ((cov > 0.05) & (cov < 0.95)).ravel()
    np.testing.assert_allclose(per_pixel(es, "coverage")[mixed], cov.ravel()[mixed], atol=1e-3)


def test_a_hard_edge_on_a_colour_ramp_is_not_split():
    """No antialiasing, colour ramps across the edge: each side's plane fit predicts the pixel: c 0 or 1."""
    y, x = np.mgrid[0:N, 0:N]
    hard = x >= 40
    rgba = np.stack([x / N, y / N, 0.5 + 0 * x, 1 + 0 * x], -1).astype(np.float64)
    es = split(rgba, np.where(hard, NEAR_MM, FAR_MM))
    assert len(es) > 0 and not es.split.any()
    np.testing.assert_allclose(es.coverage, hard.ravel()[es.index], atol=0.01)


def test_noisy_textures_keep_the_coverage_close():
    rng = np.random.default_rng(3)
    cov = disc_coverage()
    fg = FG * (1 + 0.03 * rng.standard_normal((N, N, 1)))
    bg = BG * (1 + 0.03 * rng.standard_normal((N, N, 1)))
    es = split(rgba_of(cov, fg, bg), depth_of(cov, "min"))
    mixed = ((cov > 0) & (cov < 1)).ravel()
    err = np.abs(per_pixel(es, "coverage")[mixed] - cov.ravel()[mixed])
    # A pixel the fit cannot tell from the texture is left as it is (nan here): a few.
    assert np.isnan(err).mean() < 0.05
    assert np.nanmean(err) < 0.03 and np.nanmax(err) < 0.15, (np.nanmean(err), np.nanmax(err))


def test_candidates_are_steps_not_slopes():
    y, x = np.mgrid[0:N, 0:N].astype(np.float64)
    # A receding plane: defocus affine in the pixel position, 3 px per px: no discontinuity.
    assert not edge_candidates(3.0 * x + 0.5 * y).any()
    # A step of 2 px on that slope: the pixels on both sides of it.
    step = 3.0 * x + np.where(x >= 20, 8.0, 0.0)
    cand = edge_candidates(step)
    assert cand[:, 19].all() and cand[:, 20].all() and cand.sum() == 2 * N
    # Steps below the threshold are none; a one-pixel-wide line (a wire) is found on both of its sides.
    assert not edge_candidates(np.where(x >= 20, 0.9, 0.0)).any()
    line = np.where(x == 20, -5.0, 0.0)
    cand = edge_candidates(line)
    assert cand[:, 19:22].all() and cand.sum() == 3 * N
    # An alternating comb (hair, a fence): every pixel.
    assert edge_candidates(np.where(x % 2 == 0, 0.0, 4.0)).all()


def test_pure_pixels_and_in_focus_steps_are_left_alone():
    cov = disc_coverage()
    z = depth_of(cov, "min")
    es = split(rgba_of(cov), z)
    pure = (cov.ravel() == 0) | (cov.ravel() == 1)
    assert not es.split[pure[es.index]].any()
    # Both surfaces within a pixel of CoC of each other: nothing is a discontinuity.
    near_focus = Camera(Lens(100.0, 2.0, FAR_MM), Filmback(6.4, 6.4, N, N))
    zz = np.where(cov > 0, 1990.0, 2000.0)
    assert len(split_edge_pixels(rgba_of(cov), zz, defocus_px(zz, near_focus))) == 0
