"""FocusProcessor: eq. (20)'s invariants, film conventions, switches, alpha, layered mode, motion blur."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from cinelens.camera import Camera, Filmback, Lens, Shutter
from cinelens.errors import InputError, LensError, OptionError
from cinelens.focus import FocusOptions, FocusProcessor
from cinelens.focus.motion import expand_paths
from cinelens.samples.buffer import SampleBuffer
from tests._splat_util import splat_arrays
from tests.fake_bank import disk_bank, fake_builder, grid_samples
from tests.reference.focus import reference_paths, reference_splat

W, H = 40, 32


def _camera(f_number=5.6, focus=300.0, shutter=(0.0, 0.0), w=W, h=H, gate=(10.0, 8.0)):
    return Camera(Lens(55.0, f_number, focus), Filmback(gate[0], gate[1], w, h), Shutter(*shutter))


def _proc(**kw):
    return FocusProcessor(bank_builder=fake_builder, **kw)


def _img(res):
    return res.rgb[0].permute(1, 2, 0).numpy()


@pytest.mark.parametrize("mode", ["paper", "layered"])
@pytest.mark.parametrize("film", ["fixed-fov", "paper"])
def test_flat_field_stays_flat(mode, film):
    """A flat field with a margin as wide as the CoC keeps its colour (brightness preserved, eq. (20)).

    At one depth the coverage is 1 everywhere; across a depth step the colour stays flat but the coverage
    dips (two half-planes blurred by different CoCs do not add up to 1: the first-hit limit).
    """
    colour = torch.tensor([0.2, 0.5, 0.9])
    buf = grid_samples(
        W,
        H,
        per_px=2,
        margin_px=12,
        rgb_fn=lambda X, Y: colour.repeat(len(X), 1),
        depth_fn=lambda X, Y: 700.0 + 300.0 * (X > W / 2).double(),
    )
    res = _proc(mode=mode, film=film, breathing=False)(buf, _camera())
    np.testing.assert_allclose(_img(res), np.broadcast_to(colour.numpy(), (H, W, 3)), rtol=2e-5)
    assert float(res.alpha.min()) > 0.5
    buf.depth[:] = 1000.0
    res = _proc(mode=mode, film=film, breathing=False)(buf, _camera())
    np.testing.assert_allclose(_img(res), np.broadcast_to(colour.numpy(), (H, W, 3)), rtol=2e-5)
    np.testing.assert_allclose(res.alpha.numpy(), 1.0, rtol=1e-5)


def test_energy_preserved_without_normalisation():
    """Unnormalised, unattenuated: the image sums to sum(w q) when every CoC lies inside the frame."""
    g = torch.Generator().manual_seed(0)
    n = 50
    xy = torch.rand(n, 2, generator=g) * torch.tensor([16.0, 10.0]) + torch.tensor([12.0, 11.0])
    rgb = torch.rand(n, 3, generator=g)
    buf = SampleBuffer(xy, rgb, torch.full((n,), 800.0), torch.zeros(n, dtype=torch.int32), W, H)
    res = _proc(mode="paper", normalise=False, depth_attenuation=False)(buf, _camera())
    np.testing.assert_allclose(res.rgb[0].sum(dim=(1, 2)).numpy(), rgb.sum(0).numpy(), rtol=1e-5)
    assert float(res.bank.coc_radius_px.max()) > 2  # really blurred


def test_in_focus_passes_through_unchanged():
    g = torch.Generator().manual_seed(1)
    img = torch.rand(H, W, 3, generator=g)
    ys, xs = torch.meshgrid(torch.arange(H) + 0.5, torch.arange(W) + 0.5, indexing="ij")
    buf = SampleBuffer(
        torch.stack([xs.flatten(), ys.flatten()], 1),
        img.reshape(-1, 3),
        torch.full((H * W,), 300.0),
        torch.zeros(H * W, dtype=torch.int32),
        W,
        H,
    )
    for mode in ("paper", "layered"):
        res = _proc(mode=mode)(buf, _camera(focus=300.0))
        assert torch.equal(res.rgb[0].permute(1, 2, 0), img), mode
        assert torch.equal(res.alpha, torch.ones_like(res.alpha))


def test_pinhole_passes_through():
    g = torch.Generator().manual_seed(4)
    buf = grid_samples(
        W,
        H,
        per_px=1,
        rgb_fn=lambda X, Y: torch.rand(len(X), 3, generator=g),
        depth_fn=lambda X, Y: 200.0 + X.double() * 30,
    )
    res = _proc()(buf, _camera(f_number=0.0))
    np.testing.assert_allclose(_img(res).reshape(-1, 3), buf.rgb.numpy(), rtol=1e-6)


def test_symmetric_inputs_give_symmetric_outputs():
    def rgb_fn(X, Y):
        d = (X - W / 2).abs()
        return torch.stack([d / W, (Y / H), torch.cos(d)], 1)

    buf = grid_samples(W, H, per_px=1, rgb_fn=rgb_fn, depth_fn=lambda X, Y: 400.0 + 20 * (X - W / 2).abs())
    for mode in ("paper", "layered"):
        out = _img(_proc(mode=mode)(buf, _camera()))
        np.testing.assert_allclose(out, out[:, ::-1], rtol=1e-5, atol=1e-7)


def test_exact_zeros_where_no_sample_reaches():
    buf = SampleBuffer(
        torch.tensor([[5.5, 5.5]]),
        torch.ones(1, 3),
        torch.tensor([600.0]),
        torch.zeros(1, dtype=torch.int32),
        W,
        H,
    )
    for mode in ("paper", "layered"):
        res = _proc(mode=mode)(buf, _camera())
        assert not torch.isnan(res.image).any()
        assert float(res.rgb[0, :, 30, 35].abs().sum()) == 0.0 and float(res.alpha[0, 0, 30, 35]) == 0.0
        assert float(res.alpha[0, 0, 5, 5]) > 0


def test_film_conventions_differ_by_u_over_u_minus_f():
    buf = SampleBuffer(
        torch.tensor([[20.5, 16.5]]),
        torch.ones(1, 3),
        torch.tensor([900.0]),
        torch.zeros(1, dtype=torch.int32),
        W,
        H,
    )
    rf = _proc(film="fixed-fov")(buf, _camera()).bank.coc_radius_px.max()
    rp = _proc(film="paper", breathing_by="samples")(buf, _camera()).bank.coc_radius_px.max()
    assert float(rp / rf) == pytest.approx(300.0 / (300.0 - 55.0), rel=1e-9)


def test_paper_film_breathes_about_the_axis():
    buf = SampleBuffer(
        torch.tensor([[30.5, 16.5]]),
        torch.ones(1, 3),
        torch.tensor([300.0]),
        torch.zeros(1, dtype=torch.int32),
        W,
        H,
    )
    res = _proc(film="paper")(buf, _camera(focus=300.0))
    m = 300.0 / 245.0  # V_U / F
    x_new = 20 + m * (30.5 - 20)  # 32.86 px
    y_new = H / 2 + m * (16.5 - H / 2)
    # In focus, the pixel's film area is magnified by m about the axis: the square of side m about
    # (x_new, y_new), split over the pixels it overlaps.
    idx = torch.arange(W, dtype=torch.float64)
    ox = (
        torch.minimum(idx + 1, torch.tensor(x_new + m / 2)) - torch.maximum(idx, torch.tensor(x_new - m / 2))
    ).clamp(min=0)
    idy = torch.arange(H, dtype=torch.float64)
    oy = (
        torch.minimum(idy + 1, torch.tensor(y_new + m / 2)) - torch.maximum(idy, torch.tensor(y_new - m / 2))
    ).clamp(min=0)
    expect = (oy[:, None] * ox[None, :]).clamp(max=1.0)
    torch.testing.assert_close(res.alpha[0, 0].double(), expect, rtol=1e-5, atol=1e-6)
    res2 = _proc(film="paper", breathing=False)(buf, _camera(focus=300.0))
    assert float(res2.alpha[0, 0, 16, 30]) == pytest.approx(1.0)


def _occlusion_scene():
    """A sharp dark square at the focus distance in front of a bright, far, blurred background."""

    def rgb_fn(X, Y):
        fg = (X - W / 2).abs() < 8
        return torch.where(fg[:, None], torch.tensor([0.0, 0.0, 0.1]), torch.tensor([1.0, 1.0, 1.0]))

    def depth_fn(X, Y):
        return torch.where((X - W / 2).abs() < 8, 300.0, 3000.0)

    return grid_samples(W, H, per_px=2, margin_px=12, rgb_fn=rgb_fn, depth_fn=depth_fn)


def test_layered_keeps_background_off_a_sharp_foreground():
    buf = _occlusion_scene()
    paper = _img(_proc(mode="paper", depth_attenuation=False)(buf, _camera()))
    layered = _img(_proc(mode="layered")(buf, _camera()))
    edge = (slice(None), W // 2 - 7)  # inside the foreground, next to its edge
    assert paper[edge][:, 0].min() > 0.05  # the blurred background bleeds over it in the paper's sum
    np.testing.assert_allclose(
        layered[edge], np.broadcast_to([0.0, 0.0, 0.1], layered[edge].shape), atol=1e-6
    )


def test_depth_attenuation_switch_changes_the_bleed():
    buf = _occlusion_scene()
    on = _img(_proc(mode="paper", depth_attenuation=True)(buf, _camera()))
    off = _img(_proc(mode="paper", depth_attenuation=False)(buf, _camera()))
    edge = (slice(None), W // 2 - 7)
    assert on[edge][:, 0].max() < off[edge][:, 0].min()  # 1/z^2 favours the near samples


def test_subpixel_evaluation_averages_squares():
    buf = _occlusion_scene()
    res = _proc(mode="paper", subpixel=2)(buf, _camera())
    assert res.rgb.shape == (1, 3, H, W) and res.metadata["subpixel"] == 2
    assert float(res.bank.coc_radius_px.max()) > 0
    assert res.bank.tables[0].shape[1] == 2


def test_options_are_validated():
    with pytest.raises(OptionError):
        FocusOptions(mode="nope")
    with pytest.raises(OptionError):
        FocusOptions(film="dolly")
    with pytest.raises(OptionError):
        FocusOptions(subpixel=0)


def test_depth_inside_focal_length_is_an_error():
    buf = SampleBuffer(
        torch.tensor([[1.0, 1.0], [3.0, 4.0]]),
        torch.ones(2, 3),
        torch.tensor([500.0, 40.0]),
        torch.zeros(2, dtype=torch.int32),
        W,
        H,
    )
    with pytest.raises(LensError, match=r"1 of 2 samples .*inside the focal length 55.0 mm .*x=3.0"):
        _proc()(buf, _camera())
    buf.depth[1] = float("nan")
    with pytest.raises(InputError, match="NaN"):
        _proc()(buf, _camera())


def test_lens_given_directly_overrides_the_camera():
    buf = SampleBuffer(
        torch.tensor([[20.5, 16.5]]),
        torch.ones(1, 3),
        torch.tensor([900.0]),
        torch.zeros(1, dtype=torch.int32),
        W,
        H,
    )
    res = _proc()(buf, _camera(), lens=Lens(55.0, 22.0, 900.0))
    assert res.metadata["f_number"] == 22.0 and float(res.bank.coc_radius_px.max()) < 1e-9


# ---------------------------------------------------------------------------------------------- motion


def _moving(motion, depth_close=None, n=1):
    d = torch.full((n,), 300.0)
    return SampleBuffer(
        torch.tensor([[10.5, 16.5]] * n),
        torch.ones(n, 3),
        d,
        torch.zeros(n, dtype=torch.int32),
        W,
        H,
        motion=torch.tensor([motion] * n),
        depth_open=d.clone(),
        depth_close=d.clone() if depth_close is None else torch.full((n,), depth_close),
        shutter=(-0.25, 0.25),
        footprint=torch.zeros(n, 4),  # a point: the paths alone
    )


def test_zero_motion_equals_static_exactly():
    buf = grid_samples(
        W,
        H,
        per_px=1,
        rgb_fn=lambda X, Y: torch.stack([X / W, Y / H, X * 0 + 1], 1),
        depth_fn=lambda X, Y: 300.0 + 10 * X.double(),
    )
    still = _proc()(buf, _camera(shutter=(0.0, 0.0)))
    buf.shutter = (-0.25, 0.25)
    moving = _proc()(buf, _camera(shutter=(-0.25, 0.25)))  # motion is zero
    assert torch.equal(still.image, moving.image)


def test_moving_point_gives_a_stretched_coc_of_the_right_length():
    """An in-focus point moving 12 px over the shutter paints a 12 px line carrying its whole weight."""
    buf = _moving([12.0, 0.0])
    res = _proc(mode="paper", normalise=False, depth_attenuation=False)(buf, _camera(shutter=(-0.25, 0.25)))
    row = res.alpha[0, 0, 16]
    lit = torch.nonzero(row > 0).flatten()
    # From x = 10.5 - 6 to 10.5 + 6: 24 points at 4.75, 5.25, ... 16.25 px, on the 1/2 px lattice 5.0 .. 16.5
    assert int(lit.min()) == 5 and int(lit.max()) == 16
    assert float(res.alpha[0, 0].sum()) == pytest.approx(1.0, rel=1e-6)
    np.testing.assert_allclose(row[5:17].numpy(), 1.0 / 12.0, rtol=1e-5)  # uniform speed along the path
    half = _proc(mode="paper", normalise=False)(buf, _camera(shutter=(0.0, 0.25)))  # half the exposure
    lit2 = torch.nonzero(half.alpha[0, 0, 16] > 0).flatten()
    assert int(lit2.min()) == 11 and int(lit2.max()) == 16


def test_depth_change_along_the_path_changes_the_coc():
    buf = _moving([0.0, 0.0], depth_close=900.0)  # moves straight away from the camera
    res = _proc(mode="paper", normalise=False, depth_attenuation=False)(buf, _camera(shutter=(-0.25, 0.25)))
    a = res.alpha[0, 0]
    assert float(a.sum()) == pytest.approx(1.0, rel=1e-5)
    assert float(a[16, 10]) > 0.05  # the in-focus start concentrates weight in the pixel
    r900 = float(
        fake_builder(_camera().lens, _camera().filmback, 300, 900, FocusOptions(), "cpu").coc_radius_px[-1]
    )
    assert int((a > 0).sum()) > math.pi * (r900 - 1) ** 2  # the far end spreads over its CoC


@pytest.mark.parametrize(
    "shutters", [((-0.25, 0.25), (-0.25, 0.25)), ((0.0, 0.5), (0.1, 0.4)), ((0.0, 0.0), (0.0, 1.0))]
)
def test_motion_fast_matches_reference(shutters):
    g = torch.Generator().manual_seed(7)
    n = 40
    x = torch.rand(n, generator=g, dtype=torch.float64) * 30
    y = torch.rand(n, generator=g, dtype=torch.float64) * 24
    rgb = torch.rand(n, 3, generator=g, dtype=torch.float64)
    z = torch.rand(n, generator=g, dtype=torch.float64) * 200 + 150
    wt = torch.ones(n, dtype=torch.float64)
    mv = (torch.rand(n, 2, generator=g, dtype=torch.float64) - 0.5) * 20
    mv[:5] = 0
    z0, z1 = z.clone(), z + (torch.rand(n, generator=g, dtype=torch.float64) - 0.5) * 100
    z1[:3] = z0[:3]
    bank = disk_bank([100.0, 200.0, 300.0, 400.0], [0.0, 2.5, 5.5, 9.0])
    kw = dict(shutter_buffer=shutters[0], shutter_camera=shutters[1], step_px=0.5)
    fast = expand_paths(x, y, rgb, z, wt, mv, z0, z1, **kw)
    ref = reference_paths(x, y, rgb, z, wt, mv, z0, z1, **kw)
    for a, b in zip(fast, ref, strict=True):
        torch.testing.assert_close(a.double(), b.double(), rtol=1e-12, atol=1e-12)
    acc_f = splat_arrays(*fast[:2], fast[2], fast[3], fast[4], bank, 24, 30).double().numpy()
    acc_r = reference_splat(*ref[:2], ref[2], ref[3], ref[4], bank, 24, 30)
    err = np.abs(acc_f - acc_r)
    assert (err <= 1e-4 * np.abs(acc_r) + 1e-9 * np.abs(acc_r).max()).all()


def _moving_samples(seed: int, n: int, motion_px: float):
    """``n`` random samples about a 30 px frame, float64: ``x, y, rgb, depth, weight, motion`` (motion
    ~``motion_px`` px per axis, normal)."""
    g = torch.Generator().manual_seed(seed)
    x, y = (torch.rand(n, generator=g, dtype=torch.float64) * 40 - 5 for _ in range(2))
    rgb = torch.rand(n, 3, generator=g, dtype=torch.float64)
    z = torch.rand(n, generator=g, dtype=torch.float64) * 200 + 150
    wt = torch.rand(n, generator=g, dtype=torch.float64) + 0.5
    mv = torch.randn(n, 2, generator=g, dtype=torch.float64) * motion_px
    return x, y, rgb, z, wt, mv


@pytest.mark.parametrize(
    "shutters", [((-0.25, 0.25), (-0.25, 0.25)), ((0.0, 0.5), (0.1, 0.4)), ((0.0, 0.0), (0.0, 1.0))]
)
def test_a_box_keeps_exactly_the_path_points_inside_it(shutters):
    """``keep_box`` makes the points of the whole paths that lie in the box, and no others, each with its
    whole path's weight share; a still sample keeps its point wherever it is."""
    x, y, rgb, z, wt, mv = _moving_samples(11, 60, 300.0)  # paths far beyond the box
    mv[:4] = 0
    mv[4:8, 1] = 0  # horizontal paths (one axis constant)
    z0, z1 = z.clone(), z.clone()
    box = (-3.0, -2.0, 33.0, 27.0)
    kw = dict(shutter_buffer=shutters[0], shutter_camera=shutters[1], step_px=0.5)
    whole = expand_paths(x, y, rgb, z, wt, mv, z0, z1, **kw)
    kept = expand_paths(x, y, rgb, z, wt, mv, z0, z1, keep_box=box, **kw)
    px, py, src = whole[0], whole[1], whole[5]
    inside = (px >= box[0]) & (px <= box[2]) & (py >= box[1]) & (py <= box[3])
    inside |= (mv[src] == 0).all(dim=1)  # still samples
    assert len(kept[0]) < 0.2 * len(px)
    for a, b in zip(kept, (t[inside] for t in whole), strict=True):
        torch.testing.assert_close(a.double(), b.double(), rtol=1e-12, atol=1e-9)


def test_path_points_made_a_chunk_at_a_time_are_the_same_points(monkeypatch):
    """The path points are made a bounded number at a time (their float64 temporaries were ~4 GB for the
    26 million points of a 1080p frame with motion): chunks of 7 points give the same points, bit for bit,
    with and without a box, across the shutter conventions."""
    from cinelens.focus import motion

    x, y, rgb, z, wt, mv = _moving_samples(12, 40, 30.0)
    mv[:5] = 0
    z0, z1 = z * 0.9, z * 1.1
    for shutters in (((-0.25, 0.25), (-0.25, 0.25)), ((0.0, 0.0), (0.0, 1.0))):
        for box in (None, (-3.0, -2.0, 33.0, 27.0)):
            kw = dict(shutter_buffer=shutters[0], shutter_camera=shutters[1], step_px=0.5, keep_box=box)
            whole = expand_paths(x, y, rgb, z, wt, mv, z0, z1, **kw)
            monkeypatch.setattr(motion, "PATH_CHUNK", 7)
            parts = expand_paths(x, y, rgb, z, wt, mv, z0, z1, **kw)
            monkeypatch.undo()
            assert len(whole[0]) > 7 * 5
            for a, b in zip(whole, parts, strict=True):
                assert torch.equal(a, b)


@pytest.mark.parametrize("mode", ["paper", "layered"])
def test_paths_cut_to_the_frame_give_the_frame_of_the_whole_paths(mode, monkeypatch):
    """Paths of ~300 px over a 40 px frame: the processor makes only the points that reach the frame
    (:func:`cinelens.focus.processor._reach_box`), and its image is the one of the whole paths."""
    from cinelens.focus import processor

    g = torch.Generator().manual_seed(2)
    n, N = 3000, 40
    mv = torch.randn(n, 2, generator=g) * 150 * (torch.rand(n, 1, generator=g) < 0.5)
    buf = SampleBuffer(
        torch.rand(n, 2, generator=g) * N,
        torch.rand(n, 3, generator=g),
        300 + torch.rand(n, generator=g) * 1500,
        torch.zeros(n, dtype=torch.int32),
        N,
        N,
        motion=mv,
        weight=torch.full((n,), N * N / n),
    )
    cam = Camera(Lens(55.0, 2.8, 600.0), Filmback(36.0, 36.0, N, N), shutter=Shutter(-0.25, 0.25))
    cut = FocusProcessor(FocusOptions(mode=mode))(buf, cam)
    monkeypatch.setattr(processor, "_reach_box", lambda *a: None)
    whole = FocusProcessor(FocusOptions(mode=mode))(buf, cam)
    torch.testing.assert_close(cut.rgb, whole.rgb, rtol=1e-6, atol=1e-7)
    torch.testing.assert_close(cut.alpha, whole.alpha, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("mode", ["paper", "layered"])
def test_real_lommel_bank_flat_field_and_determinism(mode):
    """With the default builder (Lommel tables): a flat field stays flat; runs are identical."""
    colour = torch.tensor([0.3, 0.6, 0.1])
    buf = grid_samples(
        W,
        H,
        per_px=2,
        margin_px=10,
        rgb_fn=lambda X, Y: colour.repeat(len(X), 1),
        depth_fn=lambda X, Y: 600.0 + 0.0 * X,
    )
    proc = FocusProcessor(mode=mode)
    a = proc(buf, _camera())
    np.testing.assert_allclose(_img(a), np.broadcast_to(colour.numpy(), (H, W, 3)), rtol=1e-5)
    np.testing.assert_allclose(a.alpha.numpy(), 1.0, rtol=1e-4)
    assert a.bank.model == "lommel" and float(a.bank.coc_radius_px.max()) > 1.5
    assert torch.equal(a.image, proc(buf, _camera()).image)


@pytest.mark.parametrize("mode", ["paper", "layered"])
def test_the_focus_stage_runs_on_every_device(device, mode):
    """The same frame on each device present (the CPU always, CUDA when there is one): the image comes back
    on the samples' device, equal to the CPU's to float rounding, premultiplied with a true alpha."""
    buf = grid_samples(
        W,
        H,
        per_px=2,
        margin_px=4,
        rgb_fn=lambda X, Y: torch.stack([X / W, Y / H, X * 0 + 1], 1),
        depth_fn=lambda X, Y: 250.0 + 5 * X.double(),
    )
    cpu = _proc(mode=mode)(buf, _camera())
    got = _proc(mode=mode)(buf.to(device), _camera())
    assert got.image.device.type == device.type
    torch.testing.assert_close(got.image.cpu(), cpu.image, rtol=1e-4, atol=1e-5)
    alpha = got.alpha.cpu()
    assert float(alpha.min()) >= 0.0 and float(alpha.max()) <= 1.0
    assert bool((got.rgb.cpu() <= alpha * 1.0001 + 1e-6).all())  # colours in [0, 1]: premultiplied


def test_chunking_of_the_sample_passes_changes_nothing(monkeypatch):
    from cinelens.focus import execution

    buf = grid_samples(
        W,
        H,
        per_px=2,
        margin_px=4,
        rgb_fn=lambda X, Y: torch.stack([X / W, Y / H, X * 0 + 1], 1),
        depth_fn=lambda X, Y: 300.0 + 10 * X.double(),
    )
    whole = _proc(mode="paper")(buf, _camera())
    # chunks cut through table runs (the chunk size is the device's execution policy's)
    monkeypatch.setitem(
        execution.POLICIES, "cpu", dataclasses.replace(execution.CPU_POLICY, chunk_samples=333)
    )
    chunked = _proc(mode="paper")(buf, _camera())
    torch.testing.assert_close(chunked.image, whole.image, rtol=1e-5, atol=1e-6)


def test_layered_hole_fill_shows_the_background_through_a_blurred_fringe():
    """Focus on the background: inside a blurred foreground's silhouette, near its edge, the fringe is
    semi-transparent; the background behind it was never sampled (first hits), and the hole fill lets it
    show through instead of renormalising to the foreground's colour."""
    buf = _occlusion_scene()  # dark square at 300 mm (|x - 20| < 8) before a white background at 3000 mm
    cam = _camera(focus=3000.0)
    filled = _img(_proc(mode="layered")(buf, cam))
    plain = _img(_proc(mode="layered", hole_fill=False)(buf, cam))
    inside = (slice(8, 24), W // 2 - 7)  # one pixel inside the square's edge
    assert plain[inside][:, 0].max() < 1e-6  # the fringe renormalised to the square's own colour
    assert filled[inside][:, 0].min() > 0.1  # the white background shows through
    np.testing.assert_allclose(filled[:, W // 2], plain[:, W // 2], atol=1e-6)  # the centre is opaque


def test_keeping_freed_memory_changes_no_pixel():
    """The heap policy of cinelens._heap (kept between frames or only within one) leaves results alone,
    and its calls nest and undo cleanly."""
    from cinelens import _heap

    buf = grid_samples(W, H, per_px=2, depth_fn=lambda X, Y: 300.0 + 10 * X.double())
    kept = _proc(mode="paper", keep_memory=True)(buf, _camera())
    _heap.release_memory()
    with _heap.reuse_freed_memory(), _heap.reuse_freed_memory():
        _heap.retain_freed_memory()
        _heap.release_memory()
    plain = _proc(mode="paper", keep_memory=False)(buf, _camera())
    assert torch.equal(kept.image, plain.image)
    assert _heap._depth == 0 and not _heap._retained


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("mode", ["paper", "layered"])
@pytest.mark.parametrize("chromatic", [False, True])
def test_output_is_a_weighted_mean_of_the_input_colours(seed, mode, chromatic):
    """Eq. (20) and the layered composite are weighted means: every channel of every reached pixel lies
    within the samples' range (a chromatic channel may be 0 where only other wavelengths reach), finite,
    and exactly 0 where nothing reaches. Random scattered samples, HDR colours, fringes with tiny coverage
    (where 1 - transmittance would cancel in float32), motion, both films."""
    g = torch.Generator().manual_seed(seed)
    w, h, n = 48, 45, 215
    xy = torch.rand(n, 2, generator=g) * torch.tensor([w + 10.0, h + 10.0]) - 5
    rgb = torch.rand(n, 3, generator=g) * torch.tensor([1.0, 10.0, 0.01]) + 0.001
    z = torch.rand(n, generator=g) * 2000.0 + 200.0
    mv = (torch.rand(n, 2, generator=g) - 0.5) * 8.0
    buf = SampleBuffer(xy, rgb, z, torch.zeros(n, dtype=torch.int32), w, h, motion=mv, shutter=(0.0, 1.0))
    cam = Camera(Lens(50.0, 1.4, 300.0), Filmback(36.0, 36.0 * h / w, w, h), Shutter(0.0, 0.5))
    for film in ("fixed-fov", "paper"):
        res = FocusProcessor(mode=mode, film=film, psf_options={"chromatic": chromatic})(buf, cam)
        img, alpha = res.rgb[0], res.alpha[0, 0]
        assert torch.isfinite(img).all() and torch.isfinite(alpha).all()
        reached = alpha > 0
        assert (img[:, ~reached] == 0).all()
        lo, hi = rgb.min(0).values, rgb.max(0).values
        straight = img / torch.where(reached, alpha, torch.ones_like(alpha))
        for c in range(3):
            v = straight[c][reached]
            floor = 0.0 if chromatic else float(lo[c]) * (1 - 1e-5)
            assert float(v.min()) >= floor and float(v.max()) <= float(hi[c]) * (1 + 1e-5), (film, c)
