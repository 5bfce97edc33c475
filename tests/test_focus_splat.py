"""Eq. (20)'s accumulation: the fast batched splat against the per-sample reference, and its invariants."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from cinelens.focus import splat as splat_module
from cinelens.focus.convolution import clusters, tile_grid
from cinelens.focus.execution import CPU_POLICY
from tests._splat_util import points_of, splat_arrays
from tests.fake_bank import disk_bank
from tests.reference.focus import reference_splat


def _compare(fast: np.ndarray, ref: np.ndarray, tol: float = 1e-6, scale: float | None = None) -> None:
    """Every value within ``tol`` of ``scale`` (by default the reference's largest value), and exactly 0
    wherever the reference is exactly 0 (where nothing reaches). The FFTs are float32: their rounding is
    ~1e-7 of a tile's values, and a tile spans the PSFs' whole extent, also where it leaves the frame: where
    only a PSF's faint edge reaches the frame, pass the largest value of the uncropped accumulation
    (:func:`_uncropped_peak`)."""
    if scale is None:
        scale = np.abs(ref).max()
    err = np.abs(fast - ref)
    bad = err > tol * scale
    assert not bad.any(), f"{bad.sum()} values differ; worst {err.max()} (scale {scale})"
    stray = int((fast[ref == 0] != 0).sum())
    assert stray == 0, f"{stray} values not 0 where nothing reaches"


def _uncropped_peak(x, y, rgb, z, wt, bank, h, w, **kw) -> float:
    """The largest value the accumulation reaches on a canvas wide enough to hold every PSF whole."""
    beyond = max(0.0, -float(x.min()), -float(y.min()), float(x.max()) - w, float(y.max()) - h)
    pad = int(np.ceil(beyond)) + max(t.shape[-1] for t in bank.tables) + 2
    wide = reference_splat(x + pad, y + pad, rgb, z, wt, bank, h + 2 * pad, w + 2 * pad, **kw)
    return float(np.abs(wide).max())


def _ratio(acc: np.ndarray) -> np.ndarray:
    den = acc[3, 0]
    return np.where(den > 0, acc[0:3, 0] / np.where(den > 0, den, 1), 0)


def _compare_ratio(fast: np.ndarray, ref: np.ndarray, tol: float = 1e-6) -> None:
    """Eq. (20)'s ratio (colour / denominator) of two accumulations agrees within what :func:`_compare`'s
    bound on each implies: ``|d(n/d)| <= tol (max |n| + |n/d| max |d|) / d`` (a pixel that only a PSF's
    faint edge reaches divides two small numbers: its ratio is as uncertain as they are, and its alpha, the
    denominator, is as small)."""
    r_f, r_r = _ratio(fast), _ratio(ref)
    den = ref[3, 0]
    bound = tol * (np.abs(ref[0:3, 0]).max() + np.abs(r_r) * np.abs(den).max()) / np.where(den > 0, den, 1)
    bad = (np.abs(r_f - r_r) > bound * 1.5) & (den > 0)
    assert not bad.any(), f"{bad.sum()} ratios differ beyond the bound"
    assert (r_f[np.broadcast_to(den == 0, r_r.shape)] == 0).all()


def _random_set(seed, n, h, w, zlo=90.0, zhi=420.0, margin=8.0):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, generator=g, dtype=torch.float64) * (w + 2 * margin) - margin
    y = torch.rand(n, generator=g, dtype=torch.float64) * (h + 2 * margin) - margin
    rgb = torch.rand(n, 3, generator=g, dtype=torch.float64)
    z = torch.rand(n, generator=g, dtype=torch.float64) * (zhi - zlo) + zlo
    wt = torch.rand(n, generator=g, dtype=torch.float64) + 0.05
    return x, y, rgb, z, wt


BANK = disk_bank([100.0, 200.0, 250.0, 300.0, 400.0], [0.0, 2.3, 0.4, 6.7, 14.5])


@pytest.mark.parametrize("method", ["direct", "fft", "auto"])
def test_fast_matches_reference_random(method, device):
    """On every device present: the same accumulation as the per-sample reference, on the points' device."""
    x, y, rgb, z, wt = _random_set(1, 300, 36, 44)
    ref = reference_splat(x, y, rgb, z, wt, BANK, 36, 44)
    on = [t.to(device) for t in (x, y, rgb, z, wt)]
    acc = splat_arrays(*on, BANK, 36, 44, method=method, tile_px=24)
    assert acc.device.type == device.type
    fast = acc.double().cpu().numpy()
    _compare(fast, ref)
    _compare_ratio(fast, ref)


def test_fast_matches_reference_adversarial():
    """Depth discontinuities, samples on and beyond the frame edges, huge and tiny CoCs, on-table depths."""
    h, w = 30, 34
    xs, ys, zs = [], [], []
    for k in range(60):  # a sharp edge between an in-focus and a very blurred layer
        xs += [10.0 + k * 0.25, 10.0 + k * 0.25]
        ys += [15.0, 15.5]
        zs += [100.0, 400.0]
    xs += [0.0, -0.49, w - 0.01, w + 14.0, -14.9, 17.0, 17.5, 3.2]  # corners, edges, beyond the frame
    ys += [0.0, 12.0, h - 0.01, 5.0, h + 14.0, -14.0, 0.0, 29.99]
    zs += [400.0, 300.0, 200.0, 400.0, 400.0, 400.0, 250.0, 199.9999999]
    n = len(xs)
    g = torch.Generator().manual_seed(3)
    x, y, z = (torch.tensor(v, dtype=torch.float64) for v in (xs, ys, zs))
    rgb = torch.rand(n, 3, generator=g, dtype=torch.float64) * torch.tensor([1.0, 1e-3, 50.0])
    wt = torch.rand(n, generator=g, dtype=torch.float64) + 0.01
    ref = reference_splat(x, y, rgb, z, wt, BANK, h, w)
    for method in ("direct", "fft", "auto"):
        fast = splat_arrays(x, y, rgb, z, wt, BANK, h, w, method=method).double().numpy()
        _compare(fast, ref)
        _compare_ratio(fast, ref)


def test_fast_matches_reference_chromatic_and_grid1():
    bank3 = disk_bank([100.0, 300.0], [1.5, 5.0], grid=2, channels=3)
    x, y, rgb, z, wt = _random_set(5, 150, 20, 26, 100.0, 300.0)
    _compare(
        splat_arrays(x, y, rgb, z, wt, bank3, 20, 26).double().numpy(),
        reference_splat(x, y, rgb, z, wt, bank3, 20, 26),
    )
    bank1 = disk_bank([100.0, 300.0], [1.5, 5.0], grid=1)
    _compare(
        splat_arrays(x, y, rgb, z, wt, bank1, 20, 26, method="fft").double().numpy(),
        reference_splat(x, y, rgb, z, wt, bank1, 20, 26),
    )


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 60), method=st.sampled_from(["direct", "fft", "auto"]))
def test_fast_matches_reference_property(seed, n, method):
    x, y, rgb, z, wt = _random_set(seed, n, 16, 18)
    _compare(
        splat_arrays(x, y, rgb, z, wt, BANK, 16, 18, method=method).double().numpy(),
        reference_splat(x, y, rgb, z, wt, BANK, 16, 18),
        scale=_uncropped_peak(x, y, rgb, z, wt, BANK, 16, 18),  # a few samples may all lie off the frame
    )


@pytest.mark.parametrize("method", ["direct", "fft"])
@pytest.mark.parametrize("phase", [(0, 0), (1, 1), (0, 1), (1, 0)])
def test_point_sample_gives_its_table(method, phase):
    """A point sample (no footprint) at a table's depth and a cell centre: the denominator is that table."""
    h = w = 41
    iy, ix = phase
    x = torch.tensor([20.0 + (ix + 0.5) / 2])
    y = torch.tensor([20.0 + (iy + 0.5) / 2])
    acc = splat_arrays(
        x,
        y,
        torch.tensor([[0.5, 1.0, 2.0]]),
        torch.tensor([300.0]),
        torch.tensor([1.0]),
        BANK,
        h,
        w,
        footprint=torch.zeros(1, 4),
        attenuation=False,
        method=method,
    )
    table = BANK.tables[3][0, iy, ix]
    S = table.shape[-1]
    r = S // 2
    got = acc[3, 0, 20 - r : 20 + r + 1, 20 - r : 20 + r + 1]
    torch.testing.assert_close(got, table, rtol=1e-6, atol=1e-7)
    assert float(acc[3, 0].sum()) == pytest.approx(1.0, rel=1e-6)
    mask = torch.ones(h, w, dtype=torch.bool)
    mask[20 - r : 20 + r + 1, 20 - r : 20 + r + 1] = False
    assert bool((acc[:, :, mask] == 0).all()), "exact zeros outside the table's support"
    torch.testing.assert_close(acc[1, 0], acc[3, 0])  # green = 1.0 x the table


def test_linear_interpolation_between_tables():
    """A sample a third of the way from table 1 to table 2 splats (2/3) T1 + (1/3) T2 (the paper's lookup)."""
    acc = splat_arrays(
        torch.tensor([20.75]),
        torch.tensor([20.75]),
        torch.ones(1, 3),
        torch.tensor([200.0 + 50.0 / 3]),
        torch.ones(1),
        BANK,
        41,
        41,
        footprint=torch.zeros(1, 4),
        attenuation=False,
    )
    t1, t2 = BANK.tables[1][0, 1, 1], BANK.tables[2][0, 1, 1]
    s = t1.shape[-1]
    expect = (2 / 3) * t1.double()
    o = (s - t2.shape[-1]) // 2
    expect[o : o + t2.shape[-1], o : o + t2.shape[-1]] += (1 / 3) * t2.double()
    r = s // 2
    torch.testing.assert_close(
        acc[3, 0, 20 - r : 21 + r, 20 - r : 21 + r].double(), expect, rtol=1e-5, atol=1e-7
    )


def test_attenuation_is_one_over_z_squared():
    one = dict(attenuation=True, z_ref_mm=100.0)
    a = splat_arrays(
        torch.tensor([20.5]),
        torch.tensor([20.5]),
        torch.ones(1, 3),
        torch.tensor([400.0]),
        torch.ones(1),
        BANK,
        41,
        41,
        **one,
    )
    assert float(a[3, 0].sum()) == pytest.approx((100.0 / 400.0) ** 2, rel=1e-6)  # eq. (20): f / z^2
    assert float(a[4, 0].sum()) == pytest.approx(1.0, rel=1e-6)  # the coverage is not attenuated


def test_determinism():
    x, y, rgb, z, wt = _random_set(9, 400, 30, 30)
    a = splat_arrays(x, y, rgb, z, wt, BANK, 30, 30)
    b = splat_arrays(x, y, rgb, z, wt, BANK, 30, 30)
    assert torch.equal(a, b)


def test_fft_and_direct_agree_on_a_big_kernel():
    bank = disk_bank([500.0], [40.0])
    g = torch.Generator().manual_seed(2)
    n = 500
    x = torch.rand(n, generator=g) * 120
    y = torch.rand(n, generator=g) * 100
    rgb = torch.rand(n, 3, generator=g)
    z = torch.full((n,), 500.0)
    wt = torch.ones(n)
    a = splat_arrays(x, y, rgb, z, wt, bank, 100, 120, method="direct").double().numpy()
    b = splat_arrays(x, y, rgb, z, wt, bank, 100, 120, method="fft").double().numpy()
    _compare(b, a)
    for method in ("fft", "direct"):  # tiles much smaller than the kernel radius (41 px)
        c = splat_arrays(x, y, rgb, z, wt, bank, 100, 120, method=method, tile_px=16).double().numpy()
        _compare(c, a)


@pytest.mark.parametrize("model", ["lommel", "disk", "gaussian"])
def test_fast_matches_reference_on_real_banks(model):
    """``build_psf_bank``'s tables (diffraction tails, exact disk edges) through both implementations."""
    from cinelens.camera import Filmback, Lens
    from cinelens.focus import build_psf_bank

    bank = build_psf_bank(Lens(55.0, 5.6, 300.0), Filmback(6.0, 5.0, 36, 30), 200.0, 900.0, model=model)
    x, y, rgb, z, wt = _random_set(11, 200, 30, 36, 200.0, 900.0)
    ref = reference_splat(x, y, rgb, z, wt, bank, 30, 36, z_ref_mm=300.0)
    for method in ("direct", "fft"):
        fast = splat_arrays(x, y, rgb, z, wt, bank, 30, 36, z_ref_mm=300.0, method=method).double().numpy()
        _compare(fast, ref)
        _compare_ratio(fast, ref)
    assert max(t.shape[-1] for t in bank.tables) > 5


def test_psf_floor_keeps_each_table_sum():
    from cinelens.camera import Filmback, Lens
    from cinelens.focus import build_psf_bank
    from cinelens.focus.tables import prepare_tables

    bank = build_psf_bank(Lens(55.0, 5.6, 300.0), Filmback(6.0, 5.0, 36, 30), 200.0, 900.0)
    for t, p in zip(bank.tables, prepare_tables(bank, 1e-4), strict=True):
        torch.testing.assert_close(
            p.double().sum(dim=(-1, -2)), t.double().sum(dim=(-1, -2)), rtol=1e-6, atol=0
        )
        assert p.shape[-1] <= t.shape[-1] and p.shape[-1] % 2 == 1
        for sl in p.reshape(-1, *p.shape[-2:]):  # per (channel, offset) slice
            assert float(sl[sl > 0].min()) >= 1e-4 * float(sl.max()) * 0.999


@pytest.mark.parametrize("method", ["direct", "fft"])
def test_fast_matches_reference_on_table_depths_strips_and_zero_weights(method):
    """Samples exactly on table depths (t = 0 and t = 1, so a run gives one table nothing), a tall strip and
    a wide strip (FFT regions much longer than wide), zero-weight samples alone in a corner (they reach
    pixels with nothing: exact zeros), and per-sample chunks that cut through table runs."""
    h, w = 40, 48
    g = torch.Generator().manual_seed(11)
    ys, xs = torch.meshgrid(torch.arange(4.0, 36.0, 0.5), torch.tensor([20.0, 20.5, 21.0]), indexing="ij")
    tall = (xs.flatten(), ys.flatten(), torch.full((xs.numel(),), 400.0))  # on the last table's depth
    xw, yw = torch.meshgrid(torch.arange(6.0, 42.0, 0.5), torch.tensor([8.0, 8.5]), indexing="xy")
    wide = (xw.flatten(), yw.flatten(), torch.full((xw.numel(),), 300.0))  # on a middle table's depth
    lone = (torch.tensor([44.0, 45.5]), torch.tensor([36.0, 37.0]), torch.tensor([250.0, 260.0]))
    x, y, z = (torch.cat([a[k] for a in (tall, wide, lone)]).double() for k in range(3))
    n = len(z)
    rgb = torch.rand(n, 3, generator=g, dtype=torch.float64)
    wt = torch.rand(n, generator=g, dtype=torch.float64) + 0.1
    wt[-2:] = 0.0
    points = torch.zeros(n, 4)  # point samples: the strips' samples land on exact table phases
    ref = reference_splat(x, y, rgb, z, wt, BANK, h, w, footprint=points)
    for chunk in (7, 1 << 20):
        fast = (
            splat_arrays(
                x, y, rgb, z, wt, BANK, h, w, footprint=points, method=method, tile_px=16, chunk=chunk
            )
            .double()
            .numpy()
        )
        _compare(fast, ref)
        _compare_ratio(fast, ref)
        assert (fast[:, :, 38:, 46:] == 0).all() and (ref[:, :, 38:, 46:] == 0).all()


def test_chromatic_fft_zeros_each_channel_where_its_support_ends():
    """A chromatic bank's channels have different supports; where one channel's PSF reaches and another's
    does not, the other channel must be an exact 0 (not FFT noise: eq. (20) divides channel by channel)."""
    bank3 = disk_bank([110.0, 491.0], [3.0, 5.0], grid=1, channels=3)
    x, y, rgb, z, wt = _random_set(17, 26, 35, 37, 105.0, 496.0)
    points = torch.zeros(len(z), 4)
    ref = reference_splat(x, y, rgb, z, wt, bank3, 35, 37, footprint=points)
    fast = splat_arrays(x, y, rgb, z, wt, bank3, 35, 37, footprint=points, method="fft").double().numpy()
    _compare(fast, ref)
    assert (ref == 0).any() and (fast[ref == 0] == 0).all()


def test_fft_colour_and_opacity_are_exact_zeros_where_only_transparent_film_reaches():
    """The layered composite's transparent film samples (no colour, no opacity, a denominator weight)
    reach farther than a layer's own: there the colour and opacity channels must be exact zeros, not the
    float32 FFTs' rounding (the layer's colour is their quotient), while the denominator is not 0."""
    bank = disk_bank([500.0], [9.0])
    g = torch.Generator().manual_seed(4)
    n = 60
    x = torch.cat([10 + torch.rand(n, generator=g) * 6, 10 + torch.rand(n, generator=g) * 40])
    y = torch.cat([12 + torch.rand(n, generator=g) * 6, 10 + torch.rand(n, generator=g) * 30])
    rgb = torch.cat([torch.rand(n, 3, generator=g), torch.zeros(n, 3)])
    alpha = torch.cat([torch.ones(n), torch.zeros(n)])
    z, wt = torch.full((2 * n,), 500.0), torch.ones(2 * n)
    kw = dict(alpha=alpha, last="denominator")
    ref = reference_splat(x, y, rgb, z, wt, bank, 50, 60, **kw)
    fast = splat_arrays(x, y, rgb, z, wt, bank, 50, 60, method="fft", **kw).double().numpy()
    _compare(fast, ref)
    only_film = (ref[3, 0] == 0) & (ref[4, 0] > 0)
    assert only_film.sum() > 100  # the film samples reach where the opaque ones do not
    assert (fast[0:4, 0][:, only_film] == 0).all()


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10**6),
    grid=st.sampled_from([1, 2, 3]),
    channels=st.sampled_from([1, 3]),
    radii=st.lists(st.sampled_from([0.0, 0.3, 1.0, 2.5, 7.5, 12.0]), min_size=2, max_size=5),
    size=st.tuples(st.integers(1, 30), st.integers(1, 30)),
    n=st.integers(1, 200),
    on_tables=st.booleans(),
    zero_weights=st.booleans(),
    chunk=st.sampled_from([1, 7, 1 << 20]),
    tile=st.sampled_from([16, 1024]),
)
def test_fast_matches_reference_on_random_banks(
    seed, grid, channels, radii, size, n, on_tables, zero_weights, chunk, tile
):
    """Random banks (G = 1..3, mono and chromatic, 1x1 tables), depths on the tables' own depths, zero
    weights, chunks and tiles of any size: fast = reference, and exactly 0 wherever the reference is."""
    depths = [100.0 + 80.0 * k for k in range(len(radii))]
    bank = disk_bank(depths, radii, grid=grid, channels=channels)
    h, w = size
    x, y, rgb, z, wt = _random_set(seed, n, h, w, depths[0] - 5, depths[-1] + 5)
    g = torch.Generator().manual_seed(seed)
    if on_tables:
        pick = torch.randint(0, len(depths), (n,), generator=g)
        z = torch.where(torch.rand(n, generator=g) < 0.5, torch.tensor(depths, dtype=torch.float64)[pick], z)
    if zero_weights:
        wt = torch.where(torch.rand(n, generator=g) < 0.2, torch.zeros_like(wt), wt)
    ref = reference_splat(x, y, rgb, z, wt, bank, h, w)
    peak = _uncropped_peak(x, y, rgb, z, wt, bank, h, w)  # a frame of 1 px can hold only a PSF's edge
    for method in ("direct", "fft"):
        fast = (
            splat_arrays(x, y, rgb, z, wt, bank, h, w, method=method, tile_px=tile, chunk=chunk)
            .double()
            .numpy()
        )
        _compare(fast, ref, scale=peak)
        assert (fast[ref == 0] == 0).all()


@settings(max_examples=200, deadline=None)
@given(
    h=st.integers(1, 3000),
    w=st.integers(1, 3000),
    r=st.integers(0, 200),
    tile=st.sampled_from([1, 16, 37, 256, 1024]),
)
def test_tiles_cover_the_region_within_the_area_bound(h, w, r, tile):
    ny, nx = tile_grid(CPU_POLICY, h, w, r, tile, 4, 1)
    th, tw = -(-h // ny), -(-w // nx)
    assert 1 <= ny <= h and 1 <= nx <= w
    assert th * tw <= tile * tile  # the memory bound
    assert th * ny >= h and tw * nx >= w  # equal tiles cover the region


def test_a_tall_depth_band_stays_one_tile():
    """The receding cube face at 2048^2: each table's band is ~1000 x 100 px with a 141 px kernel. Cutting
    it at 1024 rows would transform a second tile of 100 rows plus the kernel's border (30% more FFT)."""
    assert tile_grid(CPU_POLICY, 1125, 240, 70, 1024, 4, 1) == (1, 1)
    assert tile_grid(CPU_POLICY, 2048, 2048, 89, 1024, 4, 1) == (2, 2)  # 1024^2 px at most


@pytest.mark.parametrize("method", ["direct", "fft"])
def test_fast_matches_reference_when_box_and_cell_phases_mix(method):
    """The tracer's pattern: unrefined corners (2-cell boxes on pixel corners: a box phase), pixel-centre
    boxes (another box phase) and refined samples with unequal quadrants (cell phases) in the same tables:
    the fast path splits the boxes into their cells there, the reference always does."""
    g = torch.Generator().manual_seed(5)
    h, w = 30, 34
    cy, cx = torch.meshgrid(torch.arange(-2.0, h + 3.0), torch.arange(-2.0, w + 3.0), indexing="ij")
    corners = torch.stack([cx.flatten(), cy.flatten()], 1)
    centres = corners[::7] + 0.5
    refined = torch.rand(60, 2, generator=g, dtype=torch.float64) * torch.tensor([w, h])
    refined = torch.floor(refined * 4) / 4  # on the 1/4 px lattice of a level-2 refinement
    xy = torch.cat([corners.double(), centres.double(), refined])
    n = len(xy)
    fp = torch.full((n, 4), 0.5, dtype=torch.float64)
    quads = torch.tensor([0.25, 0.125, 0.25, 0.0], dtype=torch.float64)
    fp[-60:] = quads[torch.randint(0, 4, (60, 4), generator=g)]
    fp[-60:, 0] = 0.25  # never all zero
    wt = (fp**2).sum(1)
    rgb = torch.rand(n, 3, generator=g, dtype=torch.float64)
    z = torch.rand(n, generator=g, dtype=torch.float64) * 300.0 + 100.0
    ref = reference_splat(xy[:, 0], xy[:, 1], rgb, z, wt, BANK, h, w, footprint=fp)
    fast = (
        splat_arrays(xy[:, 0], xy[:, 1], rgb, z, wt, BANK, h, w, footprint=fp, method=method).double().numpy()
    )
    _compare(fast, ref)
    assert abs(ref[4, 0, 4:-4, 4:-4] - 1.0).max() > 0  # not trivially uniform


@pytest.mark.parametrize("method", ["direct", "fft"])
@pytest.mark.parametrize("mix", ["boxes", "boxes+cells"])
@pytest.mark.parametrize("fold", ["cost", "none", "planes", "impulses"])
def test_fast_matches_reference_on_off_lattice_boxes(method, mix, fold, monkeypatch):
    """Motion paths' points and magnified pixels: 2-cell boxes and boxes of at most a cell anywhere on the
    film (the fast path's four bilinear impulses each, or the nine cell impulses of a 2-cell box), beside
    boxes on the lattice (box phases), quadrant footprints narrower than a cell and a few wider boxes (the
    general split); each way of folding box phases into cell phases (as the cost model picks, and each
    forced)."""
    from cinelens.focus.execution import ExecutionPolicy

    if fold != "cost":
        monkeypatch.setattr(ExecutionPolicy, "fold_choice", lambda self, *a: fold)
    g = torch.Generator().manual_seed(11)
    h, w = 26, 31
    n = 700
    x = torch.rand(n, generator=g, dtype=torch.float64) * (w + 8) - 4
    y = torch.rand(n, generator=g, dtype=torch.float64) * (h + 8) - 4
    x[:50] = torch.round(x[:50] * 2) / 2  # some on the lattice in x only (a zero bilinear share)
    y[:25] = torch.round(y[:25] * 2) / 2  # and some on it in both (a box phase's one impulse)
    side = torch.tensor([0.25, 0.5, 0.1, 0.07], dtype=torch.float64)[torch.randint(0, 4, (n,), generator=g)]
    fp = side[:, None].expand(n, 4).clone()  # centred boxes of 2, 1 and less than a cell (G = 2)
    if mix == "boxes+cells":
        fp[-150:] = torch.tensor([0.25, 0.125, 0.5, 0.0], dtype=torch.float64)[
            torch.randint(0, 4, (150, 4), generator=g)
        ]
        fp[-150:, 1] = 0.125
        fp[-20:] = 0.9  # wider than a cell
    wt = (fp**2).sum(1)
    rgb = torch.rand(n, 3, generator=g, dtype=torch.float64)
    z = torch.rand(n, generator=g, dtype=torch.float64) * 300.0 + 100.0
    ref = reference_splat(x, y, rgb, z, wt, BANK, h, w, footprint=fp)
    fast = splat_arrays(x, y, rgb, z, wt, BANK, h, w, footprint=fp, method=method).double().numpy()
    _compare(fast, ref)


def test_clusters_cut_a_table_along_empty_bands_and_keep_every_impulse():
    """A band of impulses and a few strays far from it (a fill's in-between depths): the region is cut
    between them, and the rectangles hold every impulse; a dense region stays one rectangle."""
    occ = torch.zeros(300, 400, dtype=torch.bool)
    occ[:, 300:340] = True  # the band
    occ[150:153, 5:8] = True  # strays
    rects = clusters(CPU_POLICY, occ, 300, 400, 41, 1, 1)
    assert len(rects) == 2
    held = torch.zeros_like(occ)
    for a0, a1, b0, b1 in rects:
        held[a0:a1, b0:b1] = True
    assert bool(held[occ].all())
    assert sum((a1 - a0) * (b1 - b0) for a0, a1, b0, b1 in rects) < 0.5 * 300 * 400
    assert clusters(CPU_POLICY, torch.ones(300, 400, dtype=torch.bool), 300, 400, 41, 1, 1) == [
        (0, 300, 0, 400)
    ]
    assert clusters(CPU_POLICY, None, 30, 40, 41, 1, 1) == [(0, 30, 0, 40)]


@pytest.mark.parametrize("method", ["direct", "fft"])
def test_fast_matches_reference_when_a_table_is_cut_into_clusters(method):
    """One table's impulses in two clusters far apart (cut by
    :func:`cinelens.focus.convolution.clusters`): the same accumulation as the per-sample reference."""
    g = torch.Generator().manual_seed(5)
    n = 400
    x = torch.cat([torch.rand(n, generator=g, dtype=torch.float64) * 12 + 150, torch.tensor([4.5, 6.0])])
    y = torch.cat([torch.rand(n, generator=g, dtype=torch.float64) * 150, torch.tensor([70.5, 72.0])])
    z = torch.full_like(x, 300.0)  # one table (CoC radius 6.7 px)
    rgb = torch.rand(len(x), 3, generator=g, dtype=torch.float64)
    wt = torch.rand(len(x), generator=g, dtype=torch.float64) + 0.05
    h, w = 150, 170
    assert len(clusters(CPU_POLICY, torch.ones(h, w, dtype=torch.bool), h, w, 15, 1, 1)) == 1
    ref = reference_splat(x, y, rgb, z, wt, BANK, h, w)
    fast = splat_arrays(x, y, rgb, z, wt, BANK, h, w, method=method).double().numpy()
    _compare(fast, ref)


@pytest.mark.parametrize("method", ["direct", "fft"])
def test_rows_shift_and_more_point_sets_are_the_splat_of_their_union(method):
    """A layer splatted as rows of a frame's arrays (no copy), moved onto a window, together with other
    point sets (the continuation and complement): the same image as the union of copies splatted once,
    and as the per-sample reference of that union. Off-lattice boxes, split footprints and cell phases in
    every set; their tables shared."""
    g = torch.Generator().manual_seed(23)
    h, w = 28, 33
    n = 900
    x = torch.rand(n, generator=g, dtype=torch.float64) * (w + 30) - 10
    y = torch.rand(n, generator=g, dtype=torch.float64) * (h + 30) - 10
    fp = torch.tensor([0.25, 0.5, 0.9, 0.1], dtype=torch.float64)[torch.randint(0, 4, (n,), generator=g)]
    fp = fp[:, None].expand(n, 4).clone()
    fp[::7, 1] = 0.125  # unequal quadrants
    wt = (fp**2).sum(1)
    rgb = torch.rand(n, 3, generator=g, dtype=torch.float64)
    z = torch.rand(n, generator=g, dtype=torch.float64) * 300.0 + 100.0
    alpha = torch.rand(n, generator=g, dtype=torch.float64)
    rows = torch.randperm(n, generator=g)[:500].to(torch.int32)
    extra = torch.arange(n - 120, n)  # two more sets: a continuation and a complement
    dx, dy = -7.0, -4.0
    sets = [
        points_of(x[e] + dx, y[e] + dy, rgb[e], z[e], wt[e], alpha[e], fp[e])
        for e in (extra[:60], extra[60:])
    ]
    got = splat_arrays(
        x,
        y,
        rgb,
        z,
        wt,
        BANK,
        h,
        w,
        alpha=alpha,
        footprint=fp,
        method=method,
        rows=rows,
        shift=(dx, dy),
        more=sets,
        chunk=97,
    )
    u = torch.cat([rows.long(), extra])
    want = splat_arrays(
        x[u] + dx, y[u] + dy, rgb[u], z[u], wt[u], BANK, h, w, alpha=alpha[u], footprint=fp[u], method=method
    )
    np.testing.assert_allclose(got.numpy(), want.numpy(), rtol=1e-5, atol=1e-7 * float(want.abs().max()))
    ref = reference_splat(
        x[u] + dx, y[u] + dy, rgb[u], z[u], wt[u], BANK, h, w, alpha=alpha[u], footprint=fp[u]
    )
    _compare(got.double().numpy(), ref)
    assert float(got[4].sum()) > 0


def test_fft_tiles_split_into_channels_match_the_batched_transform():
    """A large FFT transforms its six channels one at a time: the same image as the six together (and
    as the per-sample reference)."""
    x, y, rgb, z, wt = _random_set(7, 400, 40, 48)
    batched = splat_arrays(x, y, rgb, z, wt, BANK, 40, 48, method="fft", tile_px=32).double().numpy()
    every = dataclasses.replace(CPU_POLICY, fft_split_px=0)  # every FFT split into its channels
    split = (
        splat_arrays(x, y, rgb, z, wt, BANK, 40, 48, method="fft", tile_px=32, policy=every).double().numpy()
    )
    np.testing.assert_allclose(split, batched, rtol=1e-6, atol=1e-9 * np.abs(batched).max())
    _compare(split, reference_splat(x, y, rgb, z, wt, BANK, 40, 48))


@pytest.mark.parametrize("depth", [250.0, 400.0])
def test_a_table_whose_impulses_all_lie_beyond_its_reach_adds_nothing(depth):
    """Split footprints beyond the frame's bottom and right edges, farther than their table's light
    reaches: the table's region spans the whole frame (rows from the right-hand samples, columns from the
    bottom ones) but every impulse in it is clipped. Nothing is added, as in the per-sample reference (a
    frame of the focus pull met this)."""
    h = w = 128
    far = 40.0  # beyond every table's reach (the largest radius is 14.5 px)
    side = torch.arange(-20.0, 150.0, 0.5, dtype=torch.float64)
    x = torch.cat([side, torch.full_like(side, w + far)])
    y = torch.cat([torch.full_like(side, h + far), side])
    n = x.numel()
    fp = torch.full((n, 4), 0.9, dtype=torch.float64)  # wider than a cell: split over cells
    fp[:, 1] = 0.7
    wt = (fp**2).sum(1)
    rgb = torch.ones(n, 3, dtype=torch.float64)
    z = torch.full((n,), depth, dtype=torch.float64)
    ref = reference_splat(x, y, rgb, z, wt, BANK, h, w, footprint=fp)
    assert not ref.any()
    for method in ("direct", "fft"):
        fast = splat_arrays(x, y, rgb, z, wt, BANK, h, w, footprint=fp, method=method).double().numpy()
        assert not fast.any()


@pytest.mark.parametrize("radius", [80.0, 110.0])
def test_large_blurs_on_a_coarser_grid_keep_energy_coverage_and_a_lone_disc(radius):
    """A table whose CoC radius is over 70 px is convolved on a grid 2-3x coarser: a field of pixel boxes
    still covers its interior exactly 1 and keeps its total light, and a lone sample's encircled energy
    stays within 1 % of the frame-grid convolution's at every radius."""
    from cinelens.focus.convolution import coarse_factor

    assert coarse_factor(radius) > 1
    bank = disk_bank([300.0, 400.0], [radius, radius])
    n = int(2 * radius) + 64  # the field, in a frame with room for all its light
    pad = int(radius) + 8
    N = n + 2 * pad
    ys, xs = torch.meshgrid(torch.arange(n) + 0.5 + pad, torch.arange(n) + 0.5 + pad, indexing="ij")
    x, y = xs.flatten().double(), ys.flatten().double()
    m = x.numel()
    rgb, z, wt = torch.rand(m, 3, dtype=torch.float64), torch.full((m,), 350.0), torch.ones(m)
    fp = torch.full((m, 4), 0.5)
    coarse = splat_arrays(x, y, rgb, z, wt, bank, N, N, footprint=fp)
    exact = splat_arrays(x, y, rgb, z, wt, bank, N, N, footprint=fp, coarse=False)
    e = pad + int(radius) + 4  # the interior: every pixel's whole disc inside the field
    inner = coarse[4, 0, e:-e, e:-e]
    torch.testing.assert_close(inner, torch.ones_like(inner), rtol=0, atol=3e-5)
    torch.testing.assert_close(coarse.double().sum((2, 3)), exact.double().sum((2, 3)), rtol=2e-5, atol=0)
    n = N
    # a lone sample off the lattice
    c = n / 2 + 0.3
    one = [torch.tensor([v], dtype=torch.float64) for v in (c, c - 0.6)]
    lone = [
        splat_arrays(*one, torch.ones(1, 3), torch.tensor([350.0]), torch.ones(1), bank, n, n, coarse=k)[4, 0]
        for k in (True, False)
    ]
    yy, xx = np.mgrid[0:n, 0:n]
    ring = (np.hypot(xx + 0.5 - c, yy + 0.5 - (c - 0.6)) // 0.5).astype(int).ravel()
    ee = [np.cumsum(np.bincount(ring, a.double().numpy().ravel(), ring.max() + 1)) for a in lone]
    assert np.abs(ee[0] - ee[1]).max() < 0.01 * ee[1][-1]
    assert ee[0][-1] == pytest.approx(ee[1][-1], rel=1e-5)


def test_box_phases_fold_the_same_way_into_a_large_blur_on_a_coarser_grid(monkeypatch):
    """A table on a coarser grid (CoC radius 80 px) holding box phases beside cell phases (moving boxes
    off the lattice, pixel boxes on it, quadrants): folding the box phases' planes or each box impulse
    gives the same accumulation; convolving the box phases themselves (on the coarse grid, at their own
    points) agrees to the coarse grid's discretisation."""
    from cinelens.focus.execution import ExecutionPolicy

    bank = disk_bank([300.0, 400.0], [80.0, 80.0])
    g = torch.Generator().manual_seed(21)
    n, N = 3000, 220
    x = torch.rand(n, generator=g, dtype=torch.float64) * 60 + 80
    y = torch.rand(n, generator=g, dtype=torch.float64) * 60 + 80
    x[:1000], y[:1000] = torch.round(x[:1000] * 2) / 2, torch.round(y[:1000] * 2) / 2  # box phases
    fp = torch.full((n, 4), 0.5, dtype=torch.float64)
    fp[-500:] = torch.tensor([0.25, 0.125, 0.5, 0.0], dtype=torch.float64)[
        torch.randint(0, 4, (500, 4), generator=g)
    ]
    rgb, z, wt = torch.rand(n, 3, generator=g, dtype=torch.float64), torch.full((n,), 350.0), (fp**2).sum(1)
    out = {}
    for fold in ("planes", "impulses", "none"):
        monkeypatch.setattr(ExecutionPolicy, "fold_choice", lambda self, *a, f=fold: f)
        out[fold] = splat_arrays(x, y, rgb, z, wt, bank, N, N, footprint=fp).double()
    peak = float(out["planes"].abs().max())
    assert float((out["planes"] - out["impulses"]).abs().max()) <= 1e-6 * peak
    assert float((out["planes"] - out["none"]).abs().max()) <= 1e-3 * peak


def _large_footprints(seed: int, n: int, h: int, w: int):
    """Samples of a sub-pixel raster: footprints a few pixels wide (boxes and quadrants), beside boxes."""
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, generator=g, dtype=torch.float64) * (w + 6) - 3
    y = torch.rand(n, generator=g, dtype=torch.float64) * (h + 6) - 3
    fp = (torch.rand(n, 4, generator=g, dtype=torch.float64) * 3.0).round(decimals=2)
    fp[: n // 3] = fp[: n // 3, :1]  # centred boxes up to 6 px across
    fp[-n // 4 :] = 0.25  # pixel boxes (on or off the lattice)
    wt = (fp**2).sum(1)
    rgb = torch.rand(n, 3, generator=g, dtype=torch.float64)
    z = torch.rand(n, generator=g, dtype=torch.float64) * 300.0 + 100.0
    return x, y, rgb, z, wt, fp


def test_piece_bound_bounds_the_pieces_of_every_footprint():
    from cinelens.focus.footprints import footprint_pieces, piece_bound

    x, y, _, _, _, fp = _large_footprints(3, 400, 20, 20)
    fp[:40] = torch.tensor([0.2, 0.0, 0.4, 0.1], dtype=torch.float64)  # quadrants of at most a cell
    for G in (1, 2, 4):
        src, *_ = footprint_pieces(x, y, fp, G)
        made = torch.bincount(src, minlength=len(x))
        bound = piece_bound(fp, G)
        assert bool((made <= bound).all()), G
        assert int(bound.sum()) < 3 * int(made.sum())  # and not so loose that chunks are needlessly small


def test_piece_chunks_cover_the_samples_in_order_within_both_limits():
    from cinelens.focus.footprints import piece_chunks

    bound = torch.tensor([3, 1, 50, 2, 2, 2, 9, 1, 1, 1], dtype=torch.int64)
    chunks = piece_chunks(bound, max_samples=4, max_pieces=8)
    assert chunks[0][0] == 0 and chunks[-1][1] == 10
    assert all(a1 == b0 for (_, a1), (b0, _) in zip(chunks, chunks[1:], strict=False))
    for a, b in chunks:
        assert b - a <= 4 and (b - a == 1 or int(bound[a:b].sum()) <= 8)
    assert piece_chunks(bound, 100, 1000) == [(0, 10)] and piece_chunks(bound[:0], 4, 8) == []


@pytest.mark.parametrize("method", ["direct", "fft"])
def test_footprints_split_a_few_pieces_at_a_time_and_impulses_made_once(method, monkeypatch):
    """Large footprints (a sub-pixel raster's) are split a bounded number of pieces at a time, and each
    table's impulses are made once, chunk by chunk, and scattered as they come (never held, never made
    again): the same accumulation in small chunks as in one, and the reference's."""
    from cinelens.focus import impulses

    x, y, rgb, z, wt, fp = _large_footprints(5, 900, 24, 27)
    whole = splat_arrays(x, y, rgb, z, wt, BANK, 24, 27, footprint=fp, method=method)
    real, passes = impulses.impulse_image, []

    def counting(make_chunks, *a, **k):
        made = [0]

        def counted(**kw):
            made[0] += 1
            return make_chunks(**kw)

        out = real(counted, *a, **k)
        passes.append(made[0])
        return out

    monkeypatch.setattr(splat_module, "impulse_image", counting)
    again = splat_arrays(x, y, rgb, z, wt, BANK, 24, 27, footprint=fp, method=method, chunk=37)
    assert passes and set(passes) == {1}  # every table's impulses made once
    assert float((whole - again).abs().max()) <= 1e-6 * float(whole.abs().max())
    ref = reference_splat(x, y, rgb, z, wt, BANK, 24, 27, footprint=fp)
    _compare(again.double().numpy(), ref)
