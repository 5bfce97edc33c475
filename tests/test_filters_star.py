"""Star and diffraction filters: energy, spike counts and lengths per colour, kernel cache, FFT twin."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from cinelens.camera.lens import ApertureShape
from cinelens.errors import InputError, OptionError
from cinelens.filters import (
    KernelCache,
    apply_kernel,
    diffraction_filter,
    diffraction_kernel,
    fft_convolve,
    spectral_weights,
    star_filter,
    star_kernel,
)
from cinelens.filters.kernels import band_wavelengths, star_order_weights
from tests.reference.filters import direct_convolve_reference
from tests.test_aperture import count_spikes

BAND = (400.0, 700.0, 50.0)  # coarse spectral sampling keeps the tests fast


def _point_image(h=96, w=96, value=1000.0, background=0.01):
    img = torch.full((1, 3, h, w), background)
    img[0, :, h // 2, w // 2] = value
    return img


def test_spectral_weights():
    wl = band_wavelengths((380, 780, 20))
    w = spectral_weights(wl)
    assert w.shape == (21, 3) and np.all(w >= 0)
    assert np.allclose(w.sum(axis=0), 1.0)
    # red weight peaks in the red, blue in the blue
    assert 580 <= wl[np.argmax(w[:, 0])] <= 640 and 420 <= wl[np.argmax(w[:, 2])] <= 480
    with pytest.raises(OptionError, match="wavelengths"):
        spectral_weights([300.0])


def test_order_weights_sum_to_one():
    m = np.arange(-200_000, 200_001)
    w = star_order_weights(m, 0.05, 0.2)
    assert w.sum() == pytest.approx(1.0, abs=1e-5)
    assert w[200_000] == pytest.approx(0.8)
    assert abs(w[200_000 + 20]) < 1e-30  # first zero of the envelope at m = 1/d


class TestConvolve:
    def test_fft_matches_direct(self):
        g = torch.Generator().manual_seed(1)
        img = torch.rand(2, 3, 23, 31, generator=g)
        k = torch.rand(3, 9, 9, generator=g)
        fast = fft_convolve(img, k)
        ref = direct_convolve_reference(img, k)
        assert torch.allclose(fast.double(), ref, atol=1e-4)
        # a single-channel kernel is broadcast over channels
        assert torch.allclose(
            fft_convolve(img, k[0]).double(), direct_convolve_reference(img, k[:1]), atol=1e-4
        )
        for border in ("reflect", "replicate"):
            got = fft_convolve(img, k, border).double()
            assert torch.allclose(got, direct_convolve_reference(img, k, border), atol=1e-4)
        # a kernel wider than the image: reflect falls back to replicate
        wide = torch.rand(3, 51, 51, generator=g)
        assert torch.allclose(
            fft_convolve(img, wide, "reflect").double(),
            direct_convolve_reference(img, wide, "replicate"),
            atol=1e-3,
        )

    def test_reflect_keeps_uniform_field(self):
        flat = torch.ones(1, 3, 40, 50)
        k = torch.rand(3, 15, 15)
        k = k / k.sum(dim=(1, 2), keepdim=True)
        assert torch.allclose(fft_convolve(flat, k, "reflect"), flat, atol=1e-5)

    def test_impulse_lands_at_centre(self):
        img = torch.zeros(1, 1, 9, 9)
        img[0, 0, 4, 4] = 1
        k = torch.zeros(1, 5, 5)
        k[0, 2, 3] = 1.0  # one pixel right of centre
        out = fft_convolve(img, k)
        assert out[0, 0, 4, 5] == pytest.approx(1.0, abs=1e-6)

    def test_errors(self):
        with pytest.raises(InputError, match="B, C, H, W"):
            fft_convolve(torch.zeros(3, 4, 4), torch.ones(1, 3, 3))
        with pytest.raises(InputError, match="odd"):
            fft_convolve(torch.zeros(1, 1, 4, 4), torch.ones(1, 4, 4))
        with pytest.raises(InputError, match="channels"):
            fft_convolve(torch.zeros(1, 3, 4, 4), torch.ones(2, 3, 3))
        with pytest.raises(InputError, match="border"):
            fft_convolve(torch.zeros(1, 1, 4, 4), torch.ones(1, 3, 3), "wrap")


class TestDiffraction:
    def test_kernel_energy_and_shape(self):
        k = diffraction_kernel(6, size=63, scale_px=3.0, band_nm=BAND, cache=None)
        assert k.shape == (3, 63, 63) and k.dtype == torch.float32
        assert torch.allclose(k.sum(dim=(1, 2)), torch.ones(3), atol=1e-5)
        assert float(k.min()) >= 0

    @pytest.mark.parametrize("blades", [5, 6])
    def test_rgb_kernel_keeps_the_spike_rule(self, blades):
        k = diffraction_kernel(ApertureShape(blades, 10.0), size=161, scale_px=3.0, band_nm=BAND, cache=None)
        peaks = count_spikes(k.sum(dim=0).double().numpy(), 15, 75)
        assert len(peaks) == (blades if blades % 2 == 0 else 2 * blades)

    def test_red_pattern_larger_than_blue(self):
        k = diffraction_kernel(None, size=63, scale_px=8.0, band_nm=BAND, cache=None).double().numpy()
        c = np.arange(63) - 31
        r2 = c[None, :] ** 2 + c[:, None] ** 2
        core = r2 < 15**2
        m2 = [(k[ch] * r2)[core].sum() / k[ch][core].sum() for ch in range(3)]
        assert m2[0] > m2[1] > m2[2]

    def test_filter_conserves_energy(self):
        img = _point_image(background=0.0)
        for border in ("zero", "reflect"):  # light well inside the frame: both borders conserve it
            out = diffraction_filter(img, 6, scale_px=3.0, size=31, border=border)
            assert float(out.sum()) == pytest.approx(float(img.sum()), rel=1e-5)
        # a uniform field stays uniform away from the borders
        flat = torch.ones(1, 3, 64, 64)
        o = diffraction_filter(flat, 6, scale_px=3.0, size=31)
        assert torch.allclose(o[..., 20:44, 20:44], flat[..., 20:44, 20:44], atol=1e-4)


class TestStar:
    @pytest.mark.parametrize("points", [4, 6, 8])
    def test_points_and_rotation(self, points):
        k = star_kernel(
            points, rotation_deg=10.0, length_px=40, spacing_px=2.5, strength=0.1, band_nm=BAND, cache=None
        )
        assert torch.allclose(k.sum(dim=(1, 2)), torch.ones(3), atol=1e-5)
        assert float(k.min()) >= 0
        peaks = count_spikes(k.sum(dim=0).double().numpy(), 8, 40)
        assert len(peaks) == points
        want = (10.0 + np.arange(points) * 360.0 / points) % 360
        for p in peaks:
            assert np.min(np.abs((want - p + 180) % 360 - 180)) < 2.5

    def test_red_spikes_longer_than_blue(self):
        k = star_kernel(4, length_px=40, spacing_px=2.5, band_nm=(380, 780, 20), cache=None).double().numpy()
        c = k.shape[1] // 2
        arm = k[:, c, c + 1 :]  # the spike along +x
        r = np.arange(1, arm.shape[1] + 1)
        mean_r = (arm * r).sum(axis=1) / arm.sum(axis=1)
        assert mean_r[0] > mean_r[1] > mean_r[2]
        # orders move with λ: the red mean radius is ~ λ_R/λ_B times the blue one (~600/450)
        assert 1.15 < mean_r[0] / mean_r[2] < 1.6

    def test_length_control(self):
        short = star_kernel(4, length_px=20, spacing_px=2.0, band_nm=BAND, size=121, cache=None)
        long = star_kernel(4, length_px=50, spacing_px=2.0, band_nm=BAND, size=121, cache=None)
        r = np.arange(1, 61)

        def mean_r(k):
            arm = k.sum(dim=0)[60, 61:].double().numpy()
            return (arm * r).sum() / arm.sum()

        assert mean_r(long) > 1.5 * mean_r(short)

    def test_filter_conserves_energy_and_grows_spikes(self):
        img = _point_image(h=128, w=128, background=0.0)
        out = star_filter(img, 6, strength=0.2, length_px=20, spacing_px=2.0, border="zero")
        assert float(out.sum()) == pytest.approx(float(img.sum()), rel=1e-5)
        assert float(out[0, 1, 64, 64]) == pytest.approx(0.8 * 1000, rel=1e-3)
        spike = float(out[0, 1, 64, 64 + 10])  # a spike along +x (rotation 0)
        assert spike > 0.05
        assert abs(float(out[0, 1, 64 + 7, 64 + 7])) < 0.3 * spike  # between the spikes: far less

    def test_dim_areas_barely_touched(self):
        img = _point_image(h=128, w=128, value=1000.0, background=0.01)
        out = star_filter(img, 4, strength=0.1, length_px=20, spacing_px=2.0)
        far = (slice(None), slice(None), slice(0, 20), slice(0, 20))
        assert torch.allclose(out[far], img[far], rtol=0.02, atol=1e-5)

    def test_threshold_conserves_energy_and_spares_dim_light(self):
        img = _point_image(h=96, w=96, value=100.0, background=0.0)
        img[0, :, 10, 10] = 0.5
        out = star_filter(img, 4, strength=0.3, length_px=15, spacing_px=2.0, threshold=1.0, border="zero")
        assert float(out.sum()) == pytest.approx(float(img.sum()), rel=1e-5)
        assert float(out[0, 0, 10, 10]) == pytest.approx(0.5, abs=1e-4)
        assert float(out[0, 0, 48, 48]) == pytest.approx(100.0 - 0.3 * 99.0, rel=1e-3)

    def test_strength_zero_is_identity(self):
        img = torch.rand(1, 3, 16, 16)
        assert torch.equal(star_filter(img, 6, strength=0.0), img)
        assert torch.equal(apply_kernel(img, torch.ones(1, 3, 3) / 9, 0.0), img)

    def test_errors(self):
        with pytest.raises(OptionError, match="points"):
            star_kernel(5)
        with pytest.raises(OptionError, match="strength"):
            star_filter(torch.zeros(1, 3, 8, 8), 4, strength=1.5)
        with pytest.raises(OptionError, match="spacing_px"):
            star_kernel(4, length_px=5, spacing_px=6)
        with pytest.raises(OptionError, match="threshold"):
            star_filter(torch.zeros(1, 3, 8, 8), 4, threshold=-1)
        with pytest.raises(OptionError, match="channels"):
            star_filter(torch.zeros(1, 4, 8, 8), 4)


def test_kernel_cache_memory_and_disk(tmp_path):
    cache = KernelCache(maxsize=2, directory=tmp_path)
    a = star_kernel(4, length_px=12, spacing_px=2.0, band_nm=BAND, cache=cache)
    assert cache.misses == 1 and len(list(tmp_path.glob("star-*.npy"))) == 1
    b = star_kernel(4, length_px=12, spacing_px=2.0, band_nm=BAND, cache=cache)
    assert cache.hits == 1 and torch.equal(a, b)
    fresh = KernelCache(directory=tmp_path)  # a new process: from disk
    c = star_kernel(4, length_px=12, spacing_px=2.0, band_nm=BAND, cache=fresh)
    assert fresh.hits == 1 and torch.equal(a, c)
    star_kernel(4, length_px=13, spacing_px=2.0, band_nm=BAND, cache=cache)  # another key
    assert cache.misses == 2


def test_module_twins_match_functions():
    from cinelens.filters import BrownConrady, DiffractionFilter, LensDistortion, StarFilter, distort_image

    img = torch.rand(1, 3, 40, 48)
    kw = dict(strength=0.2, length_px=10, spacing_px=1.5)
    assert torch.equal(StarFilter(4, **kw)(img), star_filter(img, 4, **kw))
    assert torch.equal(
        DiffractionFilter(6, scale_px=3.0, size=15)(img), diffraction_filter(img, 6, scale_px=3.0, size=15)
    )
    m = BrownConrady(-0.05)
    assert torch.equal(LensDistortion(m)(img), distort_image(img, m))


@settings(max_examples=20, deadline=None)
@given(
    points=st.sampled_from([4, 6, 8]),
    strength=st.floats(0.01, 1.0),
    rot=st.floats(0, 360),
    threshold=st.floats(0, 5),
    seed=st.integers(0, 2**16),
)
def test_star_energy_property(points, strength, rot, threshold, seed):
    g = torch.Generator().manual_seed(seed)
    img = torch.zeros(1, 3, 64, 64)
    img[..., 20:44, 20:44] = torch.rand(1, 3, 24, 24, generator=g) ** 8 * 100
    out = star_filter(
        img,
        points,
        strength=strength,
        rotation_deg=rot,
        length_px=8,
        spacing_px=1.5,
        threshold=threshold,
        band_nm=BAND,
        border="zero",
    )
    assert float(out.double().sum()) == pytest.approx(float(img.double().sum()), rel=1e-5)


def test_falloff_keeps_energy_and_shortens_spikes():
    m = np.arange(-300_000, 300_001)
    w = star_order_weights(m, 0.05, 0.2, falloff_orders=4.0)
    assert w.sum() == pytest.approx(1.0, abs=1e-9) and w[300_000] == pytest.approx(0.8)
    plain = star_kernel(4, length_px=40, spacing_px=2.0, band_nm=BAND, size=121, cache=None)
    soft = star_kernel(4, length_px=40, spacing_px=2.0, falloff_px=6.0, band_nm=BAND, size=121, cache=None)
    assert torch.allclose(soft.sum(dim=(1, 2)), torch.ones(3), atol=1e-5)
    r = np.arange(1, 61)

    def mean_r(k):
        arm = k.sum(dim=0)[60, 61:].double().numpy()
        return (arm * r).sum() / arm.sum()

    assert mean_r(soft) < 0.6 * mean_r(plain)
    with pytest.raises(OptionError, match="falloff_px"):
        star_kernel(4, falloff_px=-1.0)


def test_grating_spacing_in_physical_units():
    from cinelens.filters.kernels import grating_spacing_px

    # 10 lines/mm on a 50 mm lens, 18.75 µm pixels (36 mm / 1920): 0.55e-3 * 50 / (0.1 * 0.01875) = 14.67 px
    assert grating_spacing_px(0.1, 50.0, 36.0 / 1920) == pytest.approx(14.6667, rel=1e-4)
    assert grating_spacing_px(0.1, 50.0, 0.01875, 700.0) > grating_spacing_px(0.1, 50.0, 0.01875, 450.0)
    with pytest.raises(OptionError, match="period_mm"):
        grating_spacing_px(0.0, 50.0, 0.01)
