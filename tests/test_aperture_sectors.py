"""The layered composite per sector of the lens (cinelens.focus.aperture_sectors)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from cinelens.camera import Camera, Filmback, Lens
from cinelens.errors import OptionError
from cinelens.focus import FocusProcessor, build_psf_bank
from cinelens.focus.aperture_sectors import sector_banks, sector_shares
from cinelens.samples import SampleBuffer
from tests._lens_util import depth_for_coc_radius

LENS = Lens(50.0, 2.0, 1000.0)
FB = Filmback(9.0, 9.0, 48, 48)


def test_shares_split_every_pixel_and_follow_the_lens_point():
    sh = sector_shares(0.5, 0.5, 21, 8.0, 4)
    assert sh.shape == (4, 21, 21)
    np.testing.assert_allclose(sh.sum(0).numpy(), 1.0, atol=1e-12)
    # sector 0 holds angles [0, pi/2): offsets right (+x) and down (+y) of the sample, in front of focus
    assert float(sh[0, 12, 15]) > 0.99 and float(sh[0, 15, 15]) > 0.99 and float(sh[0, 5, 5]) < 0.01
    # behind the focus plane the image is inverted: the same lens sector lights the opposite quadrant
    back = sector_shares(0.5, 0.5, 21, -8.0, 4)
    assert float(back[0, 5, 5]) > 0.99 and float(back[0, 15, 15]) < 0.01


def test_sector_tables_sum_to_one_and_average_to_the_table():
    bank = build_psf_bank(LENS, FB, 600.0, 3000.0, cache=False)
    parts = sector_banks(bank, LENS.focus_distance_mm, 6)
    assert len(parts) == 6 and sector_banks(bank, LENS.focus_distance_mm, 6) is parts  # cached
    assert sector_banks(bank, LENS.focus_distance_mm, 1) == [bank]
    for k, t in enumerate(bank.tables):
        mean = sum(p.tables[k].double() for p in parts) / 6
        for p in parts:
            np.testing.assert_allclose(p.tables[k].double().sum((-1, -2)).numpy(), 1.0, atol=1e-5)
        if float(bank.coc_radius_px[k]) > 2.0:  # every sector lights a blurred table: their mean is it,
            # up to the pixels the sectors share unequally at the centre (each carries 1/n of the light)
            err = (mean - t.double()).abs()
            assert float(err.sum((-1, -2)).max()) < 0.01 and float(err.max()) < 0.02 * float(t.max())
            assert not torch.allclose(parts[0].tables[k], parts[3].tables[k])  # opposite sectors differ


def _edge_over_stripes(n=48):
    """A textured plane far behind the focus, a near opaque half-plane (x < 20 px) in front of it, both
    blurred; the plane's samples behind the occluder as hidden samples (a deep input)."""
    ys, xs = torch.meshgrid(
        torch.arange(-8.0, n + 8.0) + 0.5, torch.arange(-8.0, n + 8.0) + 0.5, indexing="ij"
    )
    xy = torch.stack([xs.flatten(), ys.flatten()], 1)
    m = xy.shape[0]
    stripes = 0.5 + 0.5 * torch.sin(xy[:, 0] * 2 * math.pi / 7.0)
    far_rgb = torch.stack([stripes, 0.3 * torch.ones(m), 1 - stripes], 1)
    near = xy[:, 0] < 20.0
    film = torch.cat([xy, xy[near]])
    rgb = torch.cat([torch.where(near[:, None], torch.tensor([0.9, 0.1, 0.1]), far_rgb), far_rgb[near]])
    depth = torch.cat([torch.where(near, 500.0, 4000.0), torch.full((int(near.sum()),), 4000.0)])
    layer = torch.cat([torch.zeros(m, dtype=torch.int32), torch.ones(int(near.sum()), dtype=torch.int32)])
    sid = torch.cat([near.int(), torch.zeros(int(near.sum()), dtype=torch.int32)])
    return SampleBuffer(film, rgb, depth, sid, n, n, layer=layer, overscan_px=8)


def test_sectors_change_only_where_blurred_surfaces_overlap():
    buf = _edge_over_stripes()
    cam = Camera(LENS, FB)
    one = FocusProcessor(mode="layered", aperture_sectors=1)(buf, cam)
    eight = FocusProcessor(mode="layered", aperture_sectors=8)(buf, cam)
    assert eight.metadata["aperture_sectors"] == 8
    a1, a8 = one.alpha[0, 0].numpy(), eight.alpha[0, 0].numpy()
    assert a8.min() >= 1 - 1e-4 and a1.min() >= 1 - 1e-4  # opaque everywhere either way
    d = (one.rgb - eight.rgb).abs().amax(1)[0].numpy()  # (H, W)
    r_near = float(LENS.coc_radius_px(500.0, FB, "fixed-fov"))
    far_from_edge = np.abs(np.arange(48) + 0.5 - 20.0) > r_near + 8
    assert d[:, far_from_edge].max() < 2e-3  # away from the occluder's blur, the same image
    assert d[:, ~far_from_edge].max() > 1e-2  # across it, the occlusion now follows the lens


def _plane_behind_edge(n: int, r_near: float, r_far: float):
    """A striped plane behind an opaque half-plane (x < n / 2), their CoC radii ``r_near`` and ``r_far``
    px (:data:`LENS` on :data:`FB`), the plane's samples behind the edge as hidden samples."""
    buf = _edge_over_stripes(n)

    near = buf.surface_id == 1
    depth = torch.where(
        near, depth_for_coc_radius(LENS, FB, r_near, True), depth_for_coc_radius(LENS, FB, r_far, False)
    )
    return SampleBuffer(buf.film_xy, buf.rgb, depth, buf.surface_id, n, n, layer=buf.layer, overscan_px=8)


def test_auto_sectors_are_eight_where_blurred_surfaces_overlap_and_one_elsewhere():
    buf = _edge_over_stripes()
    cam = Camera(LENS, FB)
    one = FocusProcessor(mode="layered", aperture_sectors=1)(buf, cam)
    eight = FocusProcessor(mode="layered", aperture_sectors=8)(buf, cam)
    auto = FocusProcessor(mode="layered")(buf, cam)  # the default
    assert auto.metadata["aperture_sectors"] == "auto"
    d8 = (auto.rgb - eight.rgb).abs().amax(1)[0].numpy()
    d1 = (auto.rgb - one.rgb).abs().amax(1)[0].numpy()
    assert d8.max() < 1e-3  # across the occluder's blur: the composite per sector
    assert d1.max() > 1e-2  # (which differs from one sector there)
    r_near = float(LENS.coc_radius_px(500.0, FB, "fixed-fov"))
    x = np.arange(48) + 0.5
    # beyond the occluder's blur, the same image (up to the sector tables' discretisation: each is its
    # sector's share of the table renormalised to its sum, so their mean is the table within ~1e-4)
    assert d1[:, np.abs(x - 20.0) > r_near + 8].max() < 3e-4
    np.testing.assert_array_equal(auto.alpha.numpy(), one.alpha.numpy())  # opaque either way


@pytest.mark.parametrize("r_near, r_far", [(0.3, 6.0), (6.0, 0.3)])
def test_auto_sectors_leave_a_sharp_layer_over_or_under_a_blurred_one_whole(r_near, r_far):
    # "over" is the thin-lens integral when either surface is sharp: no sectors, the same image
    buf = _plane_behind_edge(48, r_near, r_far)
    cam = Camera(LENS, FB)
    one = FocusProcessor(mode="layered", aperture_sectors=1)(buf, cam)
    auto = FocusProcessor(mode="layered", aperture_sectors="auto")(buf, cam)
    torch.testing.assert_close(auto.rgb, one.rgb, rtol=0, atol=0)


def test_overlap_cells_find_a_blurred_silhouette_over_a_blurred_layer_only():
    from cinelens.focus.sector_region import CELL_PX, overlap_cells, region_of

    R = C = 40
    near = torch.zeros(R, C)
    near[:, :20] = 1.0  # a half-plane of cells, its silhouette at column 20
    far = torch.ones(R, C)
    r = lambda v: torch.full((R, C), float(v))  # noqa: E731
    cells = overlap_cells([near, far], [r(8.0) * (near > 0), r(8.0)])
    cols = cells.any(0).nonzero().squeeze(1)
    band = 8.0 / CELL_PX
    assert cells.any() and float(cols.min()) >= 20 - band - 3 and float(cols.max()) <= 20 + band + 3
    assert not overlap_cells([near, far], [r(0.5) * (near > 0), r(8.0)]).any()  # the occluder is sharp
    assert not overlap_cells([near, far], [r(8.0) * (near > 0), r(0.5)]).any()  # the background is
    assert not overlap_cells([far, near], [r(8.0), r(8.0) * (near > 0)]).any()  # nothing in front has a rim
    region = region_of(cells, 100, 100, 20)
    w = region.weight
    assert float(w.max()) == 1.0 and region.box[3] - region.box[2] < 100
    assert float(w[:, 0].max()) < 0.5 and float(w[:, -1].max()) < 0.5  # falling across the feather


def test_sector_options_are_checked():
    with pytest.raises(OptionError, match="aperture sectors"):
        FocusProcessor(mode="layered", aperture_sectors=0)
    with pytest.raises(OptionError, match="auto"):
        FocusProcessor(mode="layered", aperture_sectors="eight")
    with pytest.raises(OptionError, match="paper mode"):
        FocusProcessor(mode="paper", aperture_sectors=4)
    buf = _edge_over_stripes(16)
    with pytest.raises(OptionError, match="one aperture sector"):
        FocusProcessor(mode="layered", aperture_sectors=4)(
            buf, Camera(LENS, Filmback(9.0, 9.0, 16, 16)), layers=True
        )


@pytest.mark.parametrize(
    "args, words",
    [
        (["shot", "render", "SHOT", "-f", "1", "-r", "16x16", "--aperture-sectors", "65"], "1..64"),
        (["shot", "render", "SHOT", "-f", "1", "-r", "16x16", "--aperture-sectors", "some"], "auto or"),
        (
            [
                "shot",
                "render",
                "SHOT",
                "-f",
                "1",
                "-r",
                "16x16",
                "--aperture-sectors",
                "4",
                "--compositing",
                "paper",
            ],
            "paper",
        ),
    ],
)
def test_cli_sector_errors_are_one_line_exit_2(tmp_path, args, words):
    from pathlib import Path

    from typer.testing import CliRunner

    from cinelens.cli.app import app

    shot = str(Path(__file__).resolve().parent.parent / "shots" / "focus_pull.usda")
    res = CliRunner().invoke(app, [shot if a == "SHOT" else a for a in args] + ["-o", str(tmp_path)])
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "--aperture-sectors" in lines[0] and words in lines[0], res.output
    assert not list(tmp_path.glob("*.exr"))


def test_one_splat_through_the_stacked_sectors_is_each_sectors_splat():
    # the stacked bank's channels are the sector banks' tables: one splat (impulses and transforms made
    # once) gives every sector's accumulation, as a splat through each sector's bank does
    from cinelens.focus.aperture_sectors import stacked_sectors, unstack
    from cinelens.focus.splat import splat
    from tests._splat_util import points_of

    bank = build_psf_bank(LENS, FB, 600.0, 3000.0, cache=False)
    g = torch.Generator().manual_seed(3)
    n = 400
    pts = points_of(
        torch.rand(n, generator=g) * 40 + 4,
        torch.rand(n, generator=g) * 40 + 4,
        torch.rand(n, 3, generator=g),
        600.0 + torch.rand(n, generator=g) * 2400.0,
        torch.ones(n),
    )
    both = unstack(splat(pts, stacked_sectors(bank, LENS.focus_distance_mm, 4), 48, 48), 4)
    for s, part in enumerate(sector_banks(bank, LENS.focus_distance_mm, 4)):
        alone = splat(pts, part, 48, 48)
        assert float((both[s] - alone).abs().max()) <= 1e-6 * float(alone.abs().max())


def test_auto_sectors_over_the_memory_budget_leave_the_frame_whole_and_say_so():
    from cinelens.budget import memory_limit
    from cinelens.focus.composite import SectorWarning

    buf = _edge_over_stripes()
    cam = Camera(LENS, FB)
    one = FocusProcessor(mode="layered", aperture_sectors=1)(buf, cam)
    # a budget the frame itself fits in, but not the sectors' canvases over the region
    with memory_limit(1_500_000), pytest.warns(SectorWarning, match="aperture sectors: .*whole lens"):
        auto = FocusProcessor(mode="layered", bank=one.bank)(buf, cam)
    torch.testing.assert_close(auto.rgb, one.rgb, rtol=0, atol=0)


def test_the_automatic_sectors_correction_on_a_coarser_grid_keeps_the_exact_one(monkeypatch):
    """Large blurs over large blurs: the sectors' correction made on a coarser grid (both of its terms there,
    :data:`~cinelens.focus.composite.SECTOR_COARSE_PX`) against the same made at the frame's resolution."""
    import cinelens.focus.composite as composite

    n = 64
    buf = _plane_behind_edge(n, 18.0, 20.0)
    cam = Camera(LENS, Filmback(FB.width_mm * n / 48, FB.height_mm * n / 48, n, n))
    one = FocusProcessor(mode="layered", aperture_sectors=1)(buf, cam).rgb
    coarse = FocusProcessor(mode="layered")(buf, cam).rgb
    monkeypatch.setattr(composite, "SECTOR_COARSE_PX", math.inf)
    exact = FocusProcessor(mode="layered")(buf, cam).rgb
    correction = float((exact - one).abs().max())
    err = (coarse - exact).abs()
    psnr = 10 * math.log10(1.0 / float((err**2).mean()))
    print(f"correction {correction:.4f}, coarse error {float(err.max()):.5f}, {psnr:.1f} dB")
    assert correction > 0.02  # the sectors matter here
    assert 0 < float(err.max()) < 0.1 * correction  # the coarse grid was used, and keeps the correction
    assert psnr > 58.0  # (60.9 dB measured)
    assert float(coarse.min()) >= 0.0
