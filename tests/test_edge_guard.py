"""A sharp occluder over a slightly blurred background: the background's edge pixels take its depth.

A disc in focus over a uniform wall blurred by a pixel or a few: through a thin lens the
image equals the pin-hole image (the occluder is sharp, the wall uniform), so the output must equal the
input. Without the guard the wall pixels that hold some of the disc (a single Z sample hit the wall) blur
its light over the wall, and the wall's light spreads over the disc's edge.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from cinelens.camera import Camera, Filmback, Lens
from cinelens.focus import FocusOptions, FocusProcessor
from cinelens.focus.edge_guard import GUARD_MAX_PX, sharp_side_depths
from cinelens.focus.image_input import defocus_px, samples_from_image

N, SS = 40, 8  # the frame, px; supersampling of the closed-form scene
NEAR, FAR = 400.0, 1200.0
DISC, WALL = np.array([0.9, 0.6, 0.1]), np.array([0.1, 0.2, 0.6])
STEP = float(np.abs(DISC - WALL).max())
FB = Filmback(36.0, 36.0, N, N)


def disc_over_wall(pixel_filter: str, z_convention: str):
    """(rgb (N, N, 3), z (N, N) mm): the disc (radius 9.7 px, off the pixel grid) over the wall."""
    M = N * SS
    y, x = (np.mgrid[0:M, 0:M] + 0.5) / SS
    inside = (x - 19.3) ** 2 + (y - 20.6) ** 2 < 9.7**2
    rgb = np.where(inside[..., None], DISC, WALL)
    z = np.where(inside, NEAR, FAR)
    if pixel_filter == "box":
        rgb = rgb.reshape(N, SS, N, SS, 3).mean(axis=(1, 3))
    else:  # Blackman-Harris 1.5 px ~ a Gaussian of 0.75 px: mixed bands 2-3 px wide
        rgb = gaussian_filter(rgb, (0.75 * SS, 0.75 * SS, 0))[SS // 2 :: SS, SS // 2 :: SS]
    if z_convention == "centre":
        z = z[SS // 2 :: SS, SS // 2 :: SS]
    elif z_convention == "nearest":
        z = z.reshape(N, SS, N, SS).min(axis=(1, 3))
    else:  # coverage-weighted
        z = z.reshape(N, SS, N, SS).mean(axis=(1, 3))
    return rgb.astype(np.float32), z.astype(np.float32)


def camera_for_wall_blur(radius_px: float) -> Camera:
    """Focused on the disc, stopped down so that the wall's CoC radius is ``radius_px``."""
    r_at_f1 = Lens(55.0, 1.0, NEAR).coc_radius_px(FAR, FB, "fixed-fov")
    return Camera(Lens(55.0, r_at_f1 / radius_px, NEAR), FB)


def _worst_error(rgb, z, cam, guard: bool) -> float:
    buf = samples_from_image(rgb, z, camera=cam, guard_edges=guard)
    out = FocusProcessor(FocusOptions(psf="disk"))(buf, cam)
    return float(np.abs(out.rgb[0].permute(1, 2, 0).double().numpy() - rgb).max())


@pytest.mark.parametrize("radius_px", [0.7, 0.95])
@pytest.mark.parametrize("z_convention", ["centre", "nearest"])
def test_a_sharp_disc_over_a_slightly_blurred_wall_is_its_input(radius_px, z_convention):
    rgb, z = disc_over_wall("box", z_convention)
    cam = camera_for_wall_blur(radius_px)
    assert _worst_error(rgb, z, cam, guard=True) <= 1e-3 * STEP
    if z_convention == "centre":  # (a nearest-surface Z is the guard's own rule: nothing to show there)
        assert _worst_error(rgb, z, cam, guard=False) >= 0.1 * STEP


@pytest.mark.parametrize("radius_px", [0.4, 0.7, 0.95])
@pytest.mark.parametrize(
    "pixel_filter, z_convention",
    [("box", "coverage"), ("blackman-harris", "centre"), ("blackman-harris", "coverage")],
)
def test_the_guard_halves_the_error_of_wider_mixed_bands(radius_px, pixel_filter, z_convention):
    """Mixed bands wider than the one guarded ring (a filter wider than a pixel) or mixed pixels at an
    in-between depth (a coverage-weighted Z): better by half at least, and within 6 % of the step."""
    rgb, z = disc_over_wall(pixel_filter, z_convention)
    cam = camera_for_wall_blur(radius_px)
    guarded, plain = _worst_error(rgb, z, cam, True), _worst_error(rgb, z, cam, False)
    assert guarded <= 0.6 * plain
    assert guarded <= 0.06 * STEP


@pytest.mark.parametrize("radius_px", [1.2, 1.6, 2.4, 3.2, 6.0])
@pytest.mark.parametrize(
    "pixel_filter, z_convention",
    [
        ("box", "centre"),
        ("box", "nearest"),
        ("box", "coverage"),
        ("blackman-harris", "centre"),
        ("blackman-harris", "coverage"),
    ],
)
def test_over_a_more_blurred_wall_the_guard_is_never_worse(radius_px, pixel_filter, z_convention):
    """Within the guard's reach and beyond it, where the split works too: the output (still the input,
    in truth) is never further from it than without the guard."""
    rgb, z = disc_over_wall(pixel_filter, z_convention)
    cam = camera_for_wall_blur(radius_px)
    guarded, plain = _worst_error(rgb, z, cam, True), _worst_error(rgb, z, cam, False)
    assert guarded <= plain + 2e-3 * STEP
    if radius_px == 1.6 and z_convention == "coverage":  # the mixed band's case the split alone gets wrong
        assert guarded <= 0.25 * plain


def _guard(z, d, alpha=None):
    alpha = np.ones(np.shape(z)) if alpha is None else alpha
    return sharp_side_depths(np.asarray(z, float), np.asarray(d, float), alpha)


def test_the_farther_side_of_a_small_step_takes_the_sharper_nearer_depth():
    z = np.full((5, 6), 1200.0)
    z[:, :3] = 400.0
    d = np.where(z < 1000, 0.0, 0.7)
    new, n = _guard(z, d)
    assert n == 5 and np.all(new[:, :4] == 400.0) and np.all(new[:, 4:] == 1200.0)


def test_a_diagonal_neighbour_is_guarded():
    z = np.full((5, 5), 1200.0)
    z[:2, :2] = 400.0
    d = np.where(z < 1000, 0.0, 0.7)
    new, _ = _guard(z, d)
    assert new[2, 2] == 400.0 and new[3, 3] == 1200.0


def test_what_the_guard_leaves_alone():
    z = np.full((5, 6), 1200.0)
    z[:, :3] = 400.0
    # a step beyond the guard's reach is the split's alone
    assert _guard(z, np.where(z < 1000, 0.0, 1.01 * GUARD_MAX_PX))[1] == 0
    # and so is one cut in two by a mixed pixel at an in-between depth (a coverage-weighted Z)
    mixed = np.where(z < 1000, 0.0, 0.7 * GUARD_MAX_PX)
    mixed[:, 4:] = 1.4 * GUARD_MAX_PX
    assert _guard(z, mixed)[1] == 0
    # a blurred occluder over a sharper wall blurs over it, as the paper's eq. (20) does
    assert _guard(z, np.where(z < 1000, -0.7, 0.1))[1] == 0
    # a receding plane: equal steps of defocus are no step
    ramp = np.tile(np.arange(6, dtype=float), (5, 1))
    assert _guard(1000.0 + 100 * ramp, 0.3 * ramp)[1] == 0
    # a partly transparent pixel shows what lies behind the silhouette (the sky): it keeps its depth
    alpha = np.ones((5, 6))
    alpha[:, 3] = 0.4
    assert _guard(z, np.where(z < 1000, 0.0, 0.7), alpha)[1] == 0


def test_samples_from_image_says_how_many_pixels_it_guarded():
    rgb, z = disc_over_wall("box", "centre")
    cam = camera_for_wall_blur(0.7)
    on = samples_from_image(rgb, z, camera=cam)
    off = samples_from_image(rgb, z, camera=cam, guard_edges=False)
    d = defocus_px(z, cam)
    assert on.metadata["guarded_pixels"] == sharp_side_depths(z, d, np.ones_like(d))[1] > 0
    assert off.metadata["guarded_pixels"] == 0
