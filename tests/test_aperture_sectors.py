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
    one = FocusProcessor(mode="layered").__call__(buf, cam)
    eight = FocusProcessor(mode="layered", aperture_sectors=8)(buf, cam)
    assert eight.metadata["aperture_sectors"] == 8
    a1, a8 = one.alpha[0, 0].numpy(), eight.alpha[0, 0].numpy()
    assert a8.min() >= 1 - 1e-4 and a1.min() >= 1 - 1e-4  # opaque everywhere either way
    d = (one.rgb - eight.rgb).abs().amax(1)[0].numpy()  # (H, W)
    r_near = float(LENS.coc_radius_px(500.0, FB, "fixed-fov"))
    far_from_edge = np.abs(np.arange(48) + 0.5 - 20.0) > r_near + 8
    assert d[:, far_from_edge].max() < 2e-3  # away from the occluder's blur, the same image
    assert d[:, ~far_from_edge].max() > 1e-2  # across it, the occlusion now follows the lens


def test_sector_options_are_checked():
    with pytest.raises(OptionError, match="aperture sectors"):
        FocusProcessor(mode="layered", aperture_sectors=0)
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
