"""Never negative: the focus processor's output is >= 0 wherever its input is, on every path.

Flat RGB + Z as renderers write them (a disc over a checker wall, antialiased by a box or a filter wider
than a pixel, Z at the pixel centre, the nearest surface or coverage-weighted, a transparent sky at
Z = inf or 1e10) through the mixed-pixel split; and random point samples (opaque and transparent, with
motion) through every compositing mode and aperture sectors. A split whose parts would carry negative
light leaves the pixel whole (cinelens/focus/edge_pixels.py); everything else splats non-negative samples.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.ndimage import gaussian_filter

from cinelens.camera import Camera, Filmback, Lens
from cinelens.focus import FocusOptions, FocusProcessor
from cinelens.focus.image_input import samples_from_image
from cinelens.samples import SampleBuffer

N, SS = 40, 8  # the frame, px; supersampling of the closed-form scene


def flat_scene(seed: int, pixel_filter: str, z_convention: str, sky: str | None):
    """(rgb (N, N, 3), z (N, N) mm, alpha (N, N) or None, (near, far) mm) of a disc over a checker wall."""
    rng = np.random.default_rng(seed)
    M = N * SS
    y, x = (np.mgrid[0:M, 0:M] + 0.5) / SS
    cx, cy, r = rng.uniform(12, 28, 2).tolist() + [rng.uniform(4, 12)]
    inside = (x - cx) ** 2 + (y - cy) ** 2 < r * r
    k = int(rng.integers(1, 5))  # checks down to one pixel: texture up to the edge
    check = ((np.floor(x / k) + np.floor(y / k)) % 2)[..., None]
    wall = np.array([0.05, 0.02, 0.1]) + check * np.array([0.9, 0.5, 0.2])
    rgb = np.where(inside[..., None], rng.uniform(0, 1, 3) * (1 + 30 * (rng.uniform() < 0.3)), wall)
    near, far = rng.uniform(300, 600), rng.uniform(900, 3000)
    z = np.where(inside, near, far)
    a = np.ones((M, M))
    if sky is not None:  # the wall's top rows are sky: nothing there
        open_sky = (y < N / 3) & ~inside
        rgb[open_sky], a[open_sky] = 0.0, 0.0
        z[open_sky] = np.inf if sky == "inf" else 1e10
    if pixel_filter == "box":
        rgb, a = (v.reshape(N, SS, N, SS, -1).mean(axis=(1, 3)) for v in (rgb, a[..., None]))
    else:  # Blackman-Harris 1.5 px ~ a Gaussian of 0.75 px; a 2 px Gaussian (sigma 1 px)
        sigma = SS * (0.75 if pixel_filter == "blackman-harris" else 1.0)
        rgb, a = (
            gaussian_filter(v, (sigma, sigma, 0))[SS // 2 :: SS, SS // 2 :: SS] for v in (rgb, a[..., None])
        )
    finite = np.where(np.isfinite(z), z, 1e10)
    if z_convention == "centre":
        z = z[SS // 2 :: SS, SS // 2 :: SS]
    elif z_convention == "nearest":
        z = z.reshape(N, SS, N, SS).min(axis=(1, 3))
    else:  # coverage-weighted
        z = finite.reshape(N, SS, N, SS).mean(axis=(1, 3))
    alpha = a[..., 0] if sky is not None else None
    return rgb.astype(np.float32), z.astype(np.float32), alpha, (near, far)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10**6),
    pixel_filter=st.sampled_from(["box", "blackman-harris", "gaussian-2px"]),
    z_convention=st.sampled_from(["centre", "nearest", "coverage"]),
    sky=st.sampled_from([None, "inf", "1e10"]),
    f_number=st.sampled_from([2.0, 2.0, 4.0, 8.0, 22.0]),
    focus_on=st.sampled_from(["near", "far", "between"]),
)
def test_flat_input_never_goes_negative(seed, pixel_filter, z_convention, sky, f_number, focus_on):
    rgb, z, alpha, (near, far) = flat_scene(seed, pixel_filter, z_convention, sky)
    focus = {"near": near, "far": far, "between": (near + far) / 2}[focus_on]
    cam = Camera(Lens(55.0, f_number, focus), Filmback(36.0, 36.0, N, N))
    buf = samples_from_image(rgb, z, alpha=alpha, camera=cam)
    out = FocusProcessor(FocusOptions())(buf, cam)
    assert float(out.rgb.min()) >= 0.0 and float(out.alpha.min()) >= 0.0


@pytest.mark.parametrize(
    ("seed", "pixel_filter", "z_convention"),
    [(2, "box", "nearest"), (4, "box", "centre"), (4, "blackman-harris", "nearest")],
)
def test_edges_the_split_made_negative(seed, pixel_filter, z_convention):
    """Found by the search above before the split refused parts with negative light (down to -0.22 at f/2
    focused on the disc): the output is >= 0, and the split still splits the edges where it may."""
    rgb, z, _, (near, _far) = flat_scene(seed, pixel_filter, z_convention, None)
    cam = Camera(Lens(55.0, 2.0, near), Filmback(36.0, 36.0, N, N))
    buf = samples_from_image(rgb, z, camera=cam)
    assert buf.metadata["split_pixels"] > 0
    assert float(FocusProcessor(FocusOptions())(buf, cam).rgb.min()) >= 0.0


@settings(max_examples=16, deadline=None)
@given(
    seed=st.integers(0, 10**6),
    mode=st.sampled_from(["layered", "paper"]),
    sectors=st.sampled_from([1, 4]),
    motion=st.booleans(),
)
def test_point_samples_never_go_negative(seed, mode, sectors, motion):
    """Opaque and transparent samples (alpha 0 to 1) at random depths, with motion, on every mode."""
    if mode == "paper" and sectors > 1:
        sectors = 1  # sectors are the layered composite's
    g = torch.Generator().manual_seed(seed)
    n = 3000
    xy = torch.rand(n, 2, generator=g) * (N + 8) - 4
    depth = 250 + torch.rand(n, generator=g) * 2000
    alpha = torch.where(torch.rand(n, generator=g) < 0.3, torch.rand(n, generator=g), torch.ones(n))
    rgb = torch.rand(n, 3, generator=g) ** 3 * 20 * alpha[:, None]  # premultiplied, some bright
    buf = SampleBuffer(
        xy,
        rgb,
        depth,
        torch.zeros(n, dtype=torch.int32),
        N,
        N,
        motion=(torch.randn(n, 2, generator=g) * 6) if motion else None,
        weight=torch.full((n,), N * N / n),
        alpha=alpha,
    )
    cam = Camera(Lens(55.0, 2.8, 600.0), Filmback(36.0, 36.0, N, N))
    out = FocusProcessor(FocusOptions(mode=mode, aperture_sectors=sectors))(buf, cam)
    assert float(out.rgb.min()) >= 0.0 and float(out.alpha.min()) >= 0.0
    assert torch.isfinite(out.rgb).all()
