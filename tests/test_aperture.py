"""The n-blade iris: equal area, pupil masks, polygon bokeh shape/orientation, Fraunhofer PSF, spikes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.ndimage import gaussian_filter1d
from scipy.signal import find_peaks

from cinelens.camera.lens import ApertureShape
from cinelens.errors import LensError, OptionError
from cinelens.optics.aperture import (
    aperture_vertices,
    boundary_radius,
    coc_kernel,
    equal_area_scale,
    fraunhofer_psf,
    pattern_scale_px,
    pupil_mask,
    spike_angles_deg,
)
from tests.reference.optics import coc_kernel_reference, fraunhofer_psf_reference, polygon_fourier_transform


def _polar(size: int):
    c = np.arange(size) - size // 2
    x, y = np.meshgrid(c, -c)  # display axes: y up
    return np.hypot(x, y), np.degrees(np.arctan2(y, x)) % 360.0


def count_spikes(kernel: np.ndarray, rmin: float, rmax: float) -> np.ndarray:
    """Angles (deg) of the angular peaks of r²·I in an annulus, by circular peak finding."""
    r, t = _polar(kernel.shape[0])
    m = (r > rmin) & (r < rmax)
    idx = t[m].astype(int) % 360
    prof = np.bincount(idx, weights=(kernel * r**2)[m], minlength=360) / np.maximum(
        np.bincount(idx, minlength=360), 1
    )
    p = gaussian_filter1d(prof, 2.0, mode="wrap")
    ext = np.concatenate([p, p, p])
    pk, _ = find_peaks(ext, prominence=0.25 * (p.max() - np.median(p)))
    return pk[(pk >= 360) & (pk < 720)] - 360 + 0.5


class TestShape:
    def test_equal_area(self):
        for shape in [ApertureShape(), ApertureShape(5), ApertureShape(6, 13.0), ApertureShape(7, 0, 0.4)]:
            th = (np.arange(200_000) + 0.5) * (2 * math.pi / 200_000)
            area = 0.5 * np.sum(boundary_radius(th, shape) ** 2) * (2 * math.pi / 200_000)
            assert area == pytest.approx(math.pi, rel=1e-6)
            v = aperture_vertices(shape)
            x, y = v[:, 0], v[:, 1]
            assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) == pytest.approx(math.pi, rel=1e-9)

    def test_curvature_one_is_circle_and_zero_is_polygon(self):
        th = np.linspace(0, 2 * math.pi, 97)
        assert np.allclose(boundary_radius(th, ApertureShape(6, 0.0, 1.0)), 1.0)
        # straight hexagon: vertex at the rotation angle, apothem cos(pi/6) of the circumradius
        s = equal_area_scale(ApertureShape(6))
        assert boundary_radius(np.array([0.0]), ApertureShape(6))[0] == pytest.approx(s)
        assert boundary_radius(np.array([math.pi / 6]), ApertureShape(6))[0] == pytest.approx(
            s * math.cos(math.pi / 6)
        )

    def test_invalid_shapes(self):
        with pytest.raises(LensError, match="blades"):
            ApertureShape(2)
        with pytest.raises(LensError, match="curvature"):
            ApertureShape(5, 0, 1.5)

    def test_pupil_mask_area(self):
        for shape in [ApertureShape(), ApertureShape(5, 20.0), ApertureShape(8, 0, 0.5)]:
            m = pupil_mask(shape, 257, 0.02, dtype=torch.float64)
            assert float(m.sum()) * 0.02**2 == pytest.approx(math.pi, rel=2e-3)
            assert float(m.min()) >= 0.0 and float(m.max()) <= 1.0


class TestBokeh:
    """A polygon aperture's geometric CoC has the polygon's shape and orientation."""

    @pytest.mark.parametrize("blades,rot", [(5, 0.0), (6, 15.0), (7, 40.0)])
    def test_fast_matches_reference(self, blades, rot):
        shape = ApertureShape(blades, rot)
        fast = coc_kernel(shape, 7.3, size=19, offset=(0.25, -0.25), dtype=torch.float64).numpy()
        ref = coc_kernel_reference(shape, 7.3, 19, offset=(0.25, -0.25))
        assert fast.sum() == pytest.approx(1.0)
        assert np.abs(fast - ref).sum() < 0.02

    def test_vertices_point_where_rotation_says(self):
        # A 5-blade iris with a vertex straight up (90°): the bokeh of a far point reaches higher above its
        # centre than below it; a near point's bokeh is point-reflected (vertex down).
        shape = ApertureShape(5, 90.0)
        k = coc_kernel(shape, 20.0, size=51, dtype=torch.float64).numpy()
        rows = np.nonzero(k.sum(axis=1) > 1e-6)[0]
        c = 25
        up, down = c - rows.min(), rows.max() - c  # raster rows: up is smaller index
        assert up > down
        kn = coc_kernel(shape, 20.0, size=51, near=True, dtype=torch.float64).numpy()
        rows = np.nonzero(kn.sum(axis=1) > 1e-6)[0]
        assert rows.max() - c > c - rows.min()
        assert np.allclose(kn, k[::-1, ::-1], atol=1e-12)

    @pytest.mark.parametrize("blades,rot", [(6, 0.0), (6, 20.0), (5, 10.0), (8, 33.0)])
    def test_extent_follows_polygon(self, blades, rot):
        """The support's radial extent along each angle is the polygon's radial function."""
        shape = ApertureShape(blades, rot)
        radius = 30.0
        k = coc_kernel(shape, radius, size=81, supersample=2, dtype=torch.float64).numpy()
        r, t = _polar(81)
        inside = k > 0.5 * k.max()
        for ang in np.arange(0, 360, 7.5):
            sel = inside & (np.abs((t - ang + 180) % 360 - 180) < 2.0)
            expected = radius * boundary_radius(np.array([math.radians(ang)]), shape)[0]
            assert r[sel].max() == pytest.approx(expected, abs=1.6)

    def test_small_radius_is_one_pixel(self):
        k = coc_kernel(6, 0.05)
        assert k.shape == (3, 3) and float(k[1, 1]) == 1.0

    def test_errors(self):
        with pytest.raises(OptionError, match="radius_px"):
            coc_kernel(6, -1.0)
        with pytest.raises(OptionError, match="size"):
            coc_kernel(6, 3.0, size=8)


class TestFraunhofer:
    def test_polygon_transform_closed_forms(self):
        # square of side 2: F(q) = 4 sinc(2qx) sinc(2qy)
        sq = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
        qx, qy = np.meshgrid(np.linspace(-2, 2, 17) + 0.013, np.linspace(-2, 2, 17))
        got = polygon_fourier_transform(sq, qx, qy)
        assert np.allclose(got, 4 * np.sinc(2 * qx) * np.sinc(2 * qy), atol=1e-12)
        assert polygon_fourier_transform(sq, np.zeros(1), np.zeros(1))[0] == pytest.approx(4.0)

    @pytest.mark.parametrize("shape", [ApertureShape(), ApertureShape(5, 10.0), ApertureShape(6, 0.0, 0.3)])
    def test_fft_matches_exact_transform(self, shape):
        fast = fraunhofer_psf(shape, 61, 3.0, dtype=torch.float64).numpy()
        ref = fraunhofer_psf_reference(shape, 61, 3.0)
        assert fast.sum() == pytest.approx(1.0)
        assert np.abs(fast - ref).sum() < 0.02
        assert np.abs(fast - ref).max() < 0.015 * ref.max()  # the pupil has ~40 samples across here

    def test_airy_first_zero(self):
        # circle: the first dark ring at 1.22 λ n, i.e. 0.6098 scale_px pixels
        scale = 40.0
        k = fraunhofer_psf(None, 101, scale, dtype=torch.float64).numpy()
        prof = k[50, 50:]
        first_min = int(np.argmin(prof[:40]))
        assert first_min == pytest.approx(0.6098 * scale, abs=1.0)

    @pytest.mark.parametrize("blades", [3, 4, 5, 6, 7, 8, 9])
    @pytest.mark.parametrize("rot", [0.0, 17.0])
    def test_spike_rule(self, blades, rot):
        """n spikes for even n, 2n for odd n, along the edge normals, measured from |FFT(pupil)|²."""
        shape = ApertureShape(blades, rot)
        k = fraunhofer_psf(shape, 201, 3.0, dtype=torch.float64).numpy()
        peaks = count_spikes(k, 20, 95)
        expected = blades if blades % 2 == 0 else 2 * blades
        assert len(peaks) == expected
        want = spike_angles_deg(shape)
        assert len(want) == expected
        for p in peaks:
            assert np.min(np.abs((want - p + 180) % 360 - 180)) < 2.0

    def test_circle_and_curved_blades_have_no_spikes(self):
        k = fraunhofer_psf(ApertureShape(6, 0.0, 1.0), 201, 3.0, dtype=torch.float64).numpy()
        r, t = _polar(201)
        m = (r > 20) & (r < 95)
        idx = t[m].astype(int) % 360
        prof = np.bincount(idx, weights=(k * r**2)[m], minlength=360) / np.bincount(idx, minlength=360)
        assert prof.max() / np.median(prof) < 1.5  # nearly isotropic

    def test_wavelength_scaling(self):
        """Pattern radius ∝ λ: the scale is 2λn/p and the Airy ring moves with it."""
        assert pattern_scale_px(650, 8, 0.005) / pattern_scale_px(450, 8, 0.005) == pytest.approx(650 / 450)
        assert pattern_scale_px(550, 8, 0.0055) == pytest.approx(1.6)

    def test_pattern_finer_than_the_fft_allows(self, monkeypatch):
        import cinelens.optics.aperture as ap

        monkeypatch.setattr(ap, "MAX_FFT_SIZE", 256)
        k = fraunhofer_psf(6, 41, 0.1, dtype=torch.float64)  # needs 25x sub-sampling: 9 px computed
        assert k.shape == (41, 41) and float(k.sum()) == pytest.approx(1.0)
        assert float(k[:16].abs().sum()) == 0.0 and float(k[20, 20]) > 0.9
        with pytest.raises(OptionError, match="size"):
            fraunhofer_psf(6, 10, 3.0)


@settings(max_examples=30, deadline=None)
@given(
    blades=st.sampled_from([0, 3, 5, 6, 8]),
    rot=st.floats(0, 360),
    curv=st.floats(0, 1),
    radius=st.floats(0.5, 12.0),
    dx=st.floats(-0.5, 0.5),
    dy=st.floats(-0.5, 0.5),
)
def test_coc_kernel_conserves_energy(blades, rot, curv, radius, dx, dy):
    k = coc_kernel(ApertureShape(blades, rot, curv), radius, offset=(dx, dy), dtype=torch.float64)
    assert float(k.sum()) == pytest.approx(1.0, abs=1e-12)
    assert float(k.min()) >= 0.0


class TestPolygonPsfModel:
    """The "polygon" model in the PSF registry: bokeh highlights take the iris's shape and orientation."""

    @staticmethod
    def _spec(depth, radius, aperture):
        from cinelens.camera import Lens
        from cinelens.focus import PsfSpec

        lens = Lens(50.0, 2.0, 2000.0, aperture=aperture)
        return PsfSpec(depth, radius, 0.0, 1.0, 550.0, lens)

    def test_registered(self):
        from cinelens.focus import PSF_MODELS

        assert "polygon" in PSF_MODELS and not PSF_MODELS["polygon"].radial

    @pytest.mark.parametrize("ox,oy", [(0.0, 0.0), (0.5, 0.5), (0.25, 0.75)])
    def test_tables_match_the_density_by_brute_force(self, ox, oy):
        from cinelens.focus import PSF_MODELS
        from tests.reference.focus import reference_table

        model = PSF_MODELS["polygon"]
        spec = self._spec(5000.0, 4.3, ApertureShape(5, 18.0))
        t = model.tables([spec], np.array([ox]), energy_tol=1e-4, radial_step_px=0.03)[0][0, 0]
        half = t.shape[-1] // 2
        ref = reference_table(model, spec, ox, oy, half, nodes=48) if ox == oy else None
        if ref is None:  # offsets differ per axis: build the (G, G) pair and take [iy, ix]
            tt = model.tables([spec], np.array([ox, oy]), energy_tol=1e-4, radial_step_px=0.03)[0]
            t = tt[1, 0]  # sample at (offsets[0], offsets[1]) = (ox, oy)
            ref = reference_table(model, spec, ox, oy, half, nodes=48)
        assert t.sum() == pytest.approx(1.0)
        assert np.abs(t - ref).sum() < 0.02

    def test_bank_far_and_near_bokeh_orientation(self):
        from cinelens.camera import Filmback, Lens
        from cinelens.focus import build_psf_bank

        lens = Lens(50.0, 1.4, 2000.0, aperture=ApertureShape(5, 90.0))  # a vertex straight up
        bank = build_psf_bank(
            lens, Filmback(36.0, 24.0, 384, 256), 700.0, 50000.0, model="polygon", offsets=1, cache=False
        )
        far = bank.tables[-1][0, 0, 0].numpy()
        near = bank.tables[0][0, 0, 0].numpy()
        for k in (far, near):
            assert k.sum() == pytest.approx(1.0, abs=1e-5)
        c = far.shape[0] // 2
        rows = np.nonzero(far.sum(axis=1) > 1e-6)[0]
        assert c - rows.min() > rows.max() - c  # far: vertex up, as the iris
        c = near.shape[0] // 2
        rows = np.nonzero(near.sum(axis=1) > 1e-6)[0]
        assert rows.max() - c > c - rows.min()  # near: point-reflected


def test_monochromatic_pattern_radius_scales_with_wavelength():
    """The Airy ring of the computed PSF moves ∝ λ at fixed f-number and pitch; each λ has unit energy."""
    rings = []
    for lam in (450.0, 650.0):
        s = pattern_scale_px(lam, 16.0, 0.0002)  # large patterns: 72 and 104 px per pupil frequency
        k = fraunhofer_psf(None, 151, s, dtype=torch.float64).numpy()
        assert k.sum() == pytest.approx(1.0)
        prof = k[75, 75:]
        rings.append(int(np.argmin(prof[:75])))
    assert rings[1] / rings[0] == pytest.approx(650.0 / 450.0, rel=0.05)


def test_polygon_model_wide_coc_matches_brute_force():
    """Wide CoCs use one sample per pixel plus the edge ramp: within 0.5 % (L1) of eq. (21) by brute force."""
    from cinelens.camera import Lens
    from cinelens.focus import PSF_MODELS, PsfSpec
    from tests.reference.focus import reference_table

    model = PSF_MODELS["polygon"]
    spec = PsfSpec(9000.0, 40.0, 0.0, 1.0, 550.0, Lens(50.0, 1.4, 3000.0, aperture=ApertureShape(7, 33.0)))
    t = model.tables([spec], np.array([0.5]), energy_tol=1e-4, radial_step_px=0.03)[0][0, 0]
    ref = reference_table(model, spec, 0.5, 0.5, t.shape[-1] // 2, nodes=12)
    assert np.abs(t - ref).sum() < 0.005
