"""Thin-lens optics: Table 1 of the paper, the coc criterion, and properties (hypothesis)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from cinelens.errors import LensError, OptionError
from cinelens.optics import (
    coc_diameter,
    coc_diameter_at_infinity,
    depth_of_field,
    hyperfocal_distance,
    image_distance,
    object_distance,
)

# P&C 1981, Table 1: (f-stop, focus, U+, U-, depth of field); focal length 55 mm.
TABLE_1 = [
    (5.6, 2000, 2511, 1662, 849),
    (5.6, 980, 1089, 891, 198),
    (5.6, 550, 583, 521, 62),
    (5.6, 290, 299, 282, 17),
    (11, 2000, 3333, 1429, 1904),
    (11, 980, 1219, 819, 400),
    (11, 550, 618, 495, 123),
    (11, 290, 308, 274, 34),
    (22, 2000, 10000, 1111, 8889),
    (22, 980, 1612, 704, 908),
    (22, 550, 705, 451, 254),
    (22, 290, 328, 260, 68),
]


@pytest.mark.parametrize(("n", "U", "far", "near", "dof"), TABLE_1)
def test_table_1_row(n, U, far, near, dof):
    got_near, got_far, H = depth_of_field(U, 55.0, n, criterion="paper")
    assert round(got_far) == far
    assert round(got_near) == near
    # The paper's depth-of-field column is U+ - U- of its rounded values.
    assert round(got_far) - round(got_near) == dof
    assert H == pytest.approx(1000 * 55 / n)


def test_table_1_lens_diameters():
    # "Lens diameter is 9.82 mm at f/5.6, 5.00 mm at f/11, 2.50 mm at f/22"
    assert [round(55 / n, 2) for n in (5.6, 11, 22)] == [9.82, 5.00, 2.50]


def test_lens_law_round_trip():
    V = image_distance(290.0, 55.0)
    assert V == pytest.approx(55 * 290 / 235)
    assert 1 / 290 + 1 / V == pytest.approx(1 / 55)  # eq. (1)
    assert object_distance(V, 55.0) == pytest.approx(290.0)


def test_coc_criterion_against_independent_formula():
    # Independent derivation: the far limit is where the CoC of eq. (8) equals c behind the focus,
    # the near limit where it equals c in front. Solve numerically with bisection.
    F, n, c = 50.0, 2.8, 0.03
    for U in (1000.0, 3000.0, 10000.0):
        near, far, H = depth_of_field(U, F, n, criterion="coc", coc=c)
        assert H == pytest.approx(F * F / (n * c) + F)

        def solve(lo, hi, U=U):
            for _ in range(200):
                mid = 0.5 * (lo + hi)
                if (coc_diameter(mid, U, F, n, film="paper") - c) * (
                    coc_diameter(lo, U, F, n, film="paper") - c
                ) <= 0:
                    hi = mid
                else:
                    lo = mid
            return 0.5 * (lo + hi)

        assert near == pytest.approx(solve(F * 1.001, U), rel=1e-9)
        assert far == pytest.approx(solve(U, 1e12), rel=1e-6)


def test_far_limit_is_infinite_at_and_beyond_hyperfocal():
    H = hyperfocal_distance(35.0, 8.0, criterion="coc", coc=0.03)
    for U in (H, H * 1.5):
        near, far, _ = depth_of_field(U, 35.0, 8.0, criterion="coc", coc=0.03)
        assert math.isinf(far)
    near, _, _ = depth_of_field(H, 35.0, 8.0, criterion="coc", coc=0.03)
    assert near == pytest.approx(H / 2, rel=0.01)  # focused at H, sharp from about H/2


def test_paper_hyperfocal_near_limit_is_half():
    # Observation 1 after eq. (4): at U = 1000F/n, U+ -> inf and U- -> 500F/n.
    H = 1000 * 55 / 5.6
    near, far, _ = depth_of_field(H, 55.0, 5.6, criterion="paper")
    assert math.isinf(far) and near == pytest.approx(500 * 55 / 5.6)


def test_coc_standard_form_and_limit():
    F, n, U = 55.0, 5.6, 290.0
    P = np.array([150.0, 290.0, 980.0, 1e9])
    c = coc_diameter(P, U, F, n, film="paper")
    expected = (F / n) * np.abs(P - U) / P * F / (U - F)
    np.testing.assert_allclose(c, expected, rtol=1e-12)
    assert c[1] == 0
    assert coc_diameter_at_infinity(U, F, n, film="paper") == pytest.approx(c[-1], rel=1e-6)
    # Fixed-fov film is smaller by (U - F)/U: 1.23x at the paper's 290 mm focus.
    ratio = coc_diameter(980.0, U, F, n, film="paper") / coc_diameter(980.0, U, F, n, film="fixed-fov")
    assert ratio == pytest.approx(U / (U - F)) and round(ratio, 2) == 1.23
    assert coc_diameter_at_infinity(U, F, n, film="fixed-fov") == pytest.approx(F * F / (n * U))


def test_same_kind_out_as_in():
    assert isinstance(coc_diameter(500.0, 290.0, 55.0, 5.6, film="paper"), float)
    a = coc_diameter(np.array([500.0, 600.0]), 290.0, 55.0, 5.6, film="paper")
    assert isinstance(a, np.ndarray) and a.shape == (2,)
    t = coc_diameter(torch.tensor([500.0, 600.0], dtype=torch.float64), 290.0, 55.0, 5.6, film="paper")
    assert isinstance(t, torch.Tensor) and t.dtype == torch.float64
    np.testing.assert_allclose(t.numpy(), a)
    near, far, _ = depth_of_field(torch.tensor([2000.0, 20000.0], dtype=torch.float64), 55.0, 5.6)
    assert isinstance(far, torch.Tensor) and math.isinf(float(far[1]))


@pytest.mark.parametrize(
    ("call", "msg"),
    [
        (lambda: image_distance(50.0, 55.0), "object distance"),
        (lambda: depth_of_field(55.0, 55.0, 2.0), "focus distance"),
        (lambda: depth_of_field(500.0, 55.0, 0.0), "f-stop"),
        (lambda: depth_of_field(500.0, -1.0, 2.0), "focal length"),
        (lambda: hyperfocal_distance(55.0, 2.0, criterion="coc", coc=0.0), "circle of confusion"),
        (lambda: hyperfocal_distance(55.0, 2.0, criterion="eye"), "criterion"),
        (lambda: coc_diameter(np.array([500.0, 40.0]), 290.0, 55.0, 5.6, film="paper"), "depth"),
    ],
)
def test_impossible_lenses_raise(call, msg):
    with pytest.raises(LensError, match=msg):
        call()


def test_an_unknown_film_is_an_option_error():
    with pytest.raises(OptionError, match="film: invalid value 'anamorphic'"):
        coc_diameter(500.0, 290.0, 55.0, 5.6, film="anamorphic")


lenses = st.tuples(
    st.floats(8.0, 300.0),  # focal length
    st.floats(1.0, 32.0),  # f-number
    st.sampled_from(["coc", "paper"]),
    st.floats(0.005, 0.1),  # c
)


@settings(max_examples=60, deadline=None)
@given(lens=lenses, k=st.floats(0.001, 0.98))
def test_near_focus_far_ordering(lens, k):
    F, n, criterion, c = lens
    H = hyperfocal_distance(F, n, criterion=criterion, coc=c)
    U = F + k * (H - F)  # anywhere between F and just under H
    near, far, _ = depth_of_field(U, F, n, criterion=criterion, coc=c)
    assert near < U < far


@settings(max_examples=40, deadline=None)
@given(lens=lenses)
def test_far_grows_without_bound_as_focus_approaches_hyperfocal(lens):
    F, n, criterion, c = lens
    H = hyperfocal_distance(F, n, criterion=criterion, coc=c)
    fars = [depth_of_field(H * (1 - eps), F, n, criterion=criterion, coc=c)[1] for eps in (1e-1, 1e-2, 1e-3)]
    assert fars[0] < fars[1] < fars[2]
    assert fars[2] > 100 * H


@settings(max_examples=50, deadline=None)
@given(F=st.floats(10.0, 200.0), n=st.floats(1.0, 22.0), s=st.floats(1.2, 50.0))
def test_coc_zero_at_focus_monotone_and_asymmetric(F, n, s):
    U = F * s
    assert coc_diameter(U, U, F, n, film="paper") == 0
    behind = np.linspace(U, U * 20, 200)
    front = np.linspace(U, F * 1.01, 200)
    assert np.all(np.diff(coc_diameter(behind, U, F, n, film="paper")) > 0)
    assert np.all(np.diff(coc_diameter(front, U, F, n, film="paper")) > 0)
    # Fig. 5: for the same distance from the focus, the CoC in front is larger than behind.
    d = (U - F) * 0.5
    assert coc_diameter(U - d, U, F, n, film="paper") > coc_diameter(U + d, U, F, n, film="paper")


@pytest.mark.parametrize("film", ["fixed-fov", "paper"])
def test_the_lens_s_signed_coc_and_airy_radius_are_its_unsigned_coc_and_defocus_s(film):
    """``Lens.signed_coc_radius_px`` is ± ``coc_radius_px`` (negative in front of the focus), increasing with
    depth; ``Lens.airy_radius_px`` is :func:`defocus`'s Airy radius in px at every depth; a pinhole has 0."""
    from cinelens.camera import Filmback, Lens
    from cinelens.optics.diffraction import defocus

    lens, fb = Lens(55.0, 2.8, 600.0), Filmback(36.0, 24.0, 1920, 1280)
    z = np.array([100.0, 300.0, 600.0, 2000.0, 1e6])
    s = lens.signed_coc_radius_px(z, fb, film)
    np.testing.assert_allclose(np.abs(s), lens.coc_radius_px(z, fb, film), rtol=1e-12)
    assert np.all(np.sign(s) == [-1, -1, 0, 1, 1]) and np.all(np.diff(s) > 0)
    assert lens.coc_scale_px(fb, film) * (1 / 600.0 - 1 / 2000.0) == s[3]
    p = defocus(z, 600.0, 55.0, 2.8, wavelength_nm=610.0, film=film)
    np.testing.assert_array_equal(
        p["airy_radius_mm"] / fb.pixel_pitch_mm, lens.airy_radius_px(fb, film, 610.0)
    )
    assert Lens(55.0, 0.0, 600.0).airy_radius_px(fb, film) == 0.0
    assert float(lens.defocus(2000.0, film, 610.0)["u"]) == float(p["u"][3])
