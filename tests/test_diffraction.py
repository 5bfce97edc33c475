"""Lommel / Airy intensities against arbitrary-precision references, energy, and the physical mapping."""

from __future__ import annotations

import math

import mpmath as mp
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from cinelens.errors import LensError, OptionError
from cinelens.optics import coc_diameter
from cinelens.optics.diffraction import (
    AIRY_FIRST_ZERO,
    airy_intensity,
    axial_intensity,
    chromatic_channels,
    defocus,
    encircled_energy,
    encircled_energy_airy,
    lommel_intensity,
    radial_profile,
)
from cinelens.optics.spectrum import spectral_weights

# ---------------------------------------------------------------------------------------------
# arbitrary-precision references


def _bessel_all(v: mp.mpf, m_max: int) -> list:
    """J_0..J_m_max(v) at the working precision: upward recurrence from mpmath's J0, J1.

    The recurrence loses about log10(J_m_max / J_v) digits; the callers set a precision that
    leaves > 25 digits, and test_reference_bessel_orders checks it against mpmath.besselj.
    """
    j = [mp.besselj(0, v), mp.besselj(1, v)]
    for m in range(1, m_max):
        j.append(2 * m / v * j[m] - j[m - 1])
    return j


def mp_lommel(u: float, v: float) -> float:
    """I(u, v)/I0 by Born & Wolf's series (U outside the shadow, V inside) at 120 digits."""
    with mp.workdps(120):
        u, v = mp.mpf(u), mp.mpf(v)
        if v == 0:
            return 1.0 if u == 0 else float((mp.sin(u / 4) / (u / 4)) ** 2)
        if u == 0:
            return float((2 * mp.besselj(1, v) / v) ** 2)
        m_max = int(v + 14 * mp.cbrt(v) + 40)
        if v < 10:  # the recurrence would lose too many digits; orders are few here
            j = [mp.besselj(m, v) for m in range(m_max + 1)]
        else:
            j = _bessel_all(v, m_max)
        inside = v < u
        t = v / u if inside else u / v

        def s(n):
            return mp.fsum((-1) ** k * t ** (n + 2 * k) * j[n + 2 * k] for k in range((m_max - n) // 2))

        if inside:
            v0, v1 = s(0), s(1)
            psi = (u + v * v / u) / 2
            out = (2 / u) ** 2 * (1 + v0**2 + v1**2 - 2 * v0 * mp.cos(psi) - 2 * v1 * mp.sin(psi))
        else:
            out = (2 / u) ** 2 * (s(1) ** 2 + s(2) ** 2)
        return float(out)


def mp_lommel_quad(u: float, v: float) -> float:
    """I = |2 ∫0^1 J0(v ρ) exp(-i u ρ²/2) ρ dρ|² by mpmath quadrature (independent of the series)."""
    with mp.workdps(20):
        u, v = mp.mpf(u), mp.mpf(v)
        n = int(4 + (u / 6 + v / 3))
        pts = mp.linspace(0, 1, n + 1)
        re = mp.quad(lambda r: mp.besselj(0, v * r) * mp.cos(u * r * r / 2) * r, pts)
        im = mp.quad(lambda r: mp.besselj(0, v * r) * mp.sin(u * r * r / 2) * r, pts)
        return float(4 * (re * re + im * im))


def test_reference_bessel_orders():
    with mp.workdps(120):
        v = mp.mpf(1550)
        j = _bessel_all(v, 1760)
        for m in (3, 800, 1549, 1700, 1760):
            assert abs(j[m] - mp.besselj(m, v)) < mp.mpf(10) ** -40


@pytest.mark.parametrize(
    ("u", "v"), [(1.0, 0.5), (3.0, 3.0), (5.0, 8.0), (12.0, 4.0), (0.3, 0.2), (20.0, 19.9995)]
)
def test_series_reference_matches_quadrature(u, v):
    # The B&W V-form (inside) and U-form (outside) agree with direct quadrature of the integral.
    assert mp_lommel(u, v) == pytest.approx(mp_lommel_quad(u, v), abs=1e-14)


def _points():
    rng = np.random.default_rng(20261212)
    pts = []
    for _ in range(22):
        u = float(rng.uniform(0, 1000))
        pts.append((u, float(rng.uniform(0, 1.5 * u + 50))))
    for u in (0.7, 37.0, 400.0, 1000.0):  # within 1e-3 of the shadow's edge v = u
        pts += [(u, u), (u, u - 9e-4), (u, u + 9e-4), (u, u + 1e-4)]
    pts += [
        (0.0, 7.0),
        (0.0, 1500.0),
        (500.0, 0.0),
        (0.01, 0.005),
        (0.2, 40.0),
        (1000.0, 1550.0),
        (250.0, 50.0),
    ]
    return pts


def test_accuracy_against_mpmath():
    pts = _points()
    u = np.array([p[0] for p in pts])
    v = np.array([p[1] for p in pts])
    got = lommel_intensity(u, v)  # one vectorised call
    want = np.array([mp_lommel(a, b) for a, b in pts])
    err = np.abs(got - want)
    assert err.max() <= 1e-6, pts[int(err.argmax())]
    # and in fact far better than the 1e-6 target, relative to (2/u)^2, the level inside the CoC
    scale = np.minimum(1.0, (2.0 / np.maximum(u, 1e-9)) ** 2)
    assert (err / scale).max() < 1e-5


def test_special_cases_exact():
    v = np.linspace(0, 60, 301)
    assert np.array_equal(lommel_intensity(0.0, v), airy_intensity(v))
    u = np.linspace(0, 300, 301)
    np.testing.assert_allclose(lommel_intensity(u, 0.0), axial_intensity(u), rtol=0, atol=1e-15)
    assert lommel_intensity(0.0, 0.0) == 1.0
    assert isinstance(lommel_intensity(3.0, 2.0), float)


def test_axial_eq19_and_its_zeros():
    u = np.array([1.0, 7.0, 30.0])
    np.testing.assert_allclose(axial_intensity(u), (np.sin(u / 4) / (u / 4)) ** 2, rtol=1e-14)
    for zero in (4 * math.pi, -4 * math.pi, 8 * math.pi):  # u/4 = ±π, ±2π
        assert lommel_intensity(zero, 0.0) < 1e-28
        assert lommel_intensity(zero, 1e-6) < 1e-12  # continuous next to the axis
    # the series at a small v joins eq. (19) continuously
    assert lommel_intensity(30.0, 1e-4) == pytest.approx(float(axial_intensity(30.0)), abs=1e-9)


def test_airy_first_zero_and_encircled_energy():
    assert airy_intensity(AIRY_FIRST_ZERO) < 1e-25
    assert abs(AIRY_FIRST_ZERO - 3.8317) < 1e-4
    # 83.8 % of the energy inside the first dark ring (Rayleigh: 1 - J0^2 - J1^2)
    assert float(encircled_energy_airy(AIRY_FIRST_ZERO)) == pytest.approx(0.838, abs=5e-4)
    assert encircled_energy(0.0, [AIRY_FIRST_ZERO])[0] == pytest.approx(0.8378, abs=1e-4)
    v = np.array([1.0, 5.0, 20.0, 200.0])
    np.testing.assert_allclose(encircled_energy(0.0, v), encircled_energy_airy(v), atol=1e-9)


@pytest.mark.parametrize("u", [0.0, 0.3, 4.0, 25.0, 100.0, 317.0, 674.0, 1000.0])
def test_energy_is_the_same_for_every_u(u):
    far = u + 20000.0
    total = encircled_energy(u, [far])[0] + 2.0 / (math.pi * far)  # Airy-like tail beyond `far`
    assert total == pytest.approx(1.0, rel=1e-6)


def test_continuous_across_the_shadow_edge_and_symmetric_in_u():
    for u in (2.0, 90.0, 640.0):
        a = lommel_intensity(u, u - 1e-10)  # V-form
        b = lommel_intensity(u, u + 1e-10)  # U-form
        assert abs(a - b) < 1e-10
        assert lommel_intensity(-u, u / 2) == lommel_intensity(u, u / 2)


def test_torch_in_torch_out():
    u = torch.tensor([0.0, 50.0, 300.0], dtype=torch.float32)
    v = torch.tensor([1.0, 40.0, 310.0], dtype=torch.float32)
    out = lommel_intensity(u, v)
    assert isinstance(out, torch.Tensor) and out.dtype == torch.float32 and out.device == u.device
    np.testing.assert_allclose(
        out.numpy(), lommel_intensity(u.double().numpy(), v.double().numpy()), rtol=1e-6
    )


def test_non_finite_input_is_an_option_error():
    with pytest.raises(OptionError):
        lommel_intensity(np.nan, 1.0)


# ---------------------------------------------------------------------------------------------
# physical mapping, eqs. (15)-(18)


@pytest.mark.parametrize("film", ["fixed-fov", "paper"])
def test_geometric_edge_is_the_coc_of_eq8(film):
    depth = np.array([270.0, 400.0, 980.0, 5000.0])
    p = defocus(depth, 290.0, 55.0, 5.6, film=film)
    np.testing.assert_allclose(
        2 * p["coc_radius_mm"], coc_diameter(depth, 290.0, 55.0, 5.6, film=film), rtol=1e-12
    )
    # the paper's film is U/(U - F) times farther: that much more blur, same u
    if film == "paper":
        q = defocus(depth, 290.0, 55.0, 5.6, film="fixed-fov")
        np.testing.assert_allclose(p["coc_radius_mm"] / q["coc_radius_mm"], 290.0 / (290.0 - 55.0))
        np.testing.assert_allclose(p["u"], q["u"])
    assert np.all(np.sign(p["z_mm"]) == np.sign(290.0 - depth))  # nearer objects focus behind the film


def test_u_at_the_papers_settings_and_airy_radius():
    p = defocus(1000.0, 290.0, 55.0, 5.6)  # 550 nm
    k = 2 * math.pi / 550e-6
    a = 55.0 / 5.6 / 2
    assert float(p["u"]) == pytest.approx(k * a * a * (1 / 290 - 1 / 1000), rel=1e-12)
    assert 600 < float(p["u"]) < 700  # hundreds: dozens of rings inside one CoC
    # first dark ring at 1.22 λ N on the fixed-fov film
    assert float(p["airy_radius_mm"]) == pytest.approx(1.2197 * 550e-6 * 5.6, rel=1e-4)
    # at focus, u = 0; the paper's first-order u = k (d/2F)^2 z agrees to first order near focus
    near = defocus(291.0, 290.0, 55.0, 5.6)
    vz = near["z_mm"]
    assert float(near["u"]) == pytest.approx(float(k * (a / 55.0) ** 2 * abs(vz)), rel=0.5)
    with pytest.raises(LensError):
        defocus(50.0, 290.0, 55.0, 5.6)
    with pytest.raises(OptionError, match="film"):
        defocus(500.0, 290.0, 55.0, 5.6, film="sideways")


@pytest.mark.parametrize("u", [0.0, 10.0, 100.0, 674.0])
def test_energy_lies_inside_the_geometric_circle_plus_a_few_airy_radii(u):
    inside = encircled_energy(u, [u + 3 * AIRY_FIRST_ZERO, u + 5 * AIRY_FIRST_ZERO])
    assert inside[0] > 0.94  # docs/psf.md: >= 94 % within 3 Airy radii of the geometric edge
    assert inside[1] > 0.967
    if u >= 100:
        assert encircled_energy(u, [u])[0] > 0.94  # most of it inside the geometric circle itself


def test_radial_profile_integrates_to_one():
    r = np.linspace(0, 3.0, 60001)
    f = radial_profile(980.0, 290.0, 55.0, 5.6, r)
    total = np.trapezoid(f * 2 * np.pi * r, r)
    assert total == pytest.approx(1.0, abs=2e-3)  # the rest is the faint tail beyond 3 mm
    assert radial_profile(290.0, 290.0, 55.0, 5.6, [0.0], normalise="peak")[0] == pytest.approx(1.0)
    # in pixels of a filmback: the same curve, per px²
    from cinelens.camera import Filmback

    fb = Filmback(30.0, 30.0, 512, 512)
    rp = np.array([0.0, 3.0, 10.0])
    px = radial_profile(980.0, 290.0, 55.0, 5.6, rp, filmback=fb)
    mm = radial_profile(980.0, 290.0, 55.0, 5.6, rp * fb.pixel_pitch_mm)
    np.testing.assert_allclose(px, mm * fb.pixel_pitch_mm**2, rtol=1e-12)
    with pytest.raises(OptionError):
        radial_profile(980.0, 290.0, 55.0, 5.6, rp, normalise="max")


@settings(max_examples=40, deadline=None)
@given(st.floats(0.0, 1000.0), st.floats(0.0, 1.0))
def test_intensity_is_between_zero_and_the_focus_peak(u, frac):
    v = frac * (1.5 * u + 50.0)
    i = lommel_intensity(u, v)
    assert 0.0 <= i <= 1.0 + 1e-12
    assert i <= float(axial_intensity(0.0)) + 1e-12  # (float64 rounding of the series near u = v = 0)


def test_chromatic_channels():
    wl, w = chromatic_channels(False, 550.0)
    assert wl.tolist() == [550.0] and w.shape == (1, 1)
    wl, w = chromatic_channels("rgb")
    assert wl.tolist() == [610.0, 550.0, 465.0] and np.array_equal(w, np.eye(3))
    wl, w = chromatic_channels("620,540,450")
    assert wl.tolist() == [620.0, 540.0, 450.0]
    wl, w = chromatic_channels("spectral")
    np.testing.assert_array_equal(w, spectral_weights(wl).T)
    assert w.shape == (3, wl.size) and np.allclose(w.sum(axis=1), 1.0) and np.all(w >= 0)
    # red weighs long wavelengths, blue short ones
    mean = (w * wl).sum(axis=1)
    assert mean[0] > mean[1] > mean[2]
    for bad in ("purple", "500,600", (100.0, 550.0, 450.0)):
        with pytest.raises(OptionError):
            chromatic_channels(bad)
