"""Diffraction inside the circle of confusion: a lens, a depth and a wavelength mapped to the
Airy and Lommel patterns, and the chromatic channels the PSF tables are built for.

Potmesil, M., & Chakravarty, I. (1981), §2.4, equations (12)-(19). The dimensionless patterns
themselves (``lommel_intensity(u, v)``, ``airy_intensity``, ``axial_intensity``, the encircled
energies) live in :mod:`cinelens.optics.lommel` and are importable from here too.

Notes on the paper's text
-------------------------
* ``I0 = k d^2 / (8 F^2)`` under eq. (13) differs from eq. (12)'s ``(k d^2 / 8F)^2``; only the
  normalised shape matters here (tables are normalised to unit energy).
* Eqs. (15)-(18) write ``u = k (d/2F)^2 z`` with the image-side defocus z. That is the
  first-order form. :func:`defocus` uses the Fresnel form for a wave converging to ``V_P`` and
  observed on a film at ``V_U``: ``u = k a^2 |1/V_U - 1/V_P| = k a^2 |1/P - 1/U|`` (a = d/2) and
  ``v = k a r / V_U``; it puts the geometric shadow's edge (v = u) exactly on the circle of
  confusion of eq. (8) for both film conventions. It reduces to the paper's form when
  ``V_U ≈ V_P ≈ F``.
"""

from __future__ import annotations

import math

import numpy as np

from cinelens.errors import OptionError
from cinelens.optics.lommel import (
    AIRY_FIRST_ZERO,
    TOTAL_ENERGY,
    airy_intensity,
    axial_intensity,
    encircled_energy,
    encircled_energy_airy,
    lommel_intensity,
)
from cinelens.optics.spectrum import (
    DEFAULT_WAVELENGTH_NM,
    RGB_WAVELENGTHS_NM,
    WAVELENGTH_RANGE_NM,
    band_wavelengths,
    check_wavelength,
    spectral_weights,
)
from cinelens.optics.thin_lens import (
    DEFAULT_FILM,
    Film,
    coc_radius_on_film,
    film_distance,
    image_distance,
    require_beyond_focal,
    require_positive,
)

__all__ = [
    "AIRY_FIRST_ZERO",
    "TOTAL_ENERGY",
    "airy_intensity",
    "axial_intensity",
    "airy_radius_on_film",
    "chromatic_channels",
    "defocus",
    "encircled_energy",
    "encircled_energy_airy",
    "lommel_intensity",
    "radial_profile",
    "v_per_mm",
    "wavenumber",
]


# --------------------------------------------------------------------------------------------
# physical mapping, P&C 1981 eqs. (15)-(18)


def wavenumber(wavelength_nm=DEFAULT_WAVELENGTH_NM):
    """k = 2π / λ in 1/mm for a wavelength in nanometres."""
    return 2.0 * math.pi / (np.asarray(wavelength_nm, dtype=np.float64) * 1e-6)


def defocus(
    depth, focus, focal_length, f_number, *, wavelength_nm=DEFAULT_WAVELENGTH_NM, film: Film = DEFAULT_FILM
):
    """The dimensionless defocus and radius scale of a point at ``depth``.

    Parameters
    ----------
    depth, focus, focal_length : float or array, mm
        Object distance P, focused distance U, focal length F (all > F).
    f_number : float
        n; the lens diameter is d = F/n (a = d/2).
    wavelength_nm : float or array
        λ, nm.
    film : {"fixed-fov", "paper"}
        Where the film sits: at the focal length (fixed field of view; default) or at the focused
        image distance V_U (eq. (8) literally).

    Returns
    -------
    dict of float64 arrays (broadcast):
        ``z_mm``: image-side defocus V_P - V_U, mm (signed; eq. (17)'s z);
        ``u``: |u| = k a^2 |1/P - 1/U| (eqs. (15), (17); Fresnel form, see module notes);
        ``v_per_mm``: v per millimetre of radius on the chosen film (eqs. (16), (18));
        ``coc_radius_mm``: geometric CoC radius on that film (eq. (8) / 2; equals u / v_per_mm);
        ``airy_radius_mm``: radius of the first dark ring at focus, ``AIRY_FIRST_ZERO / v_per_mm``.
    """
    P = np.asarray(depth, dtype=np.float64)
    U = np.asarray(focus, dtype=np.float64)
    F = np.asarray(focal_length, dtype=np.float64)
    n = np.asarray(f_number, dtype=np.float64)
    film_dist = film_distance(U, F, film)
    require_positive("focal length", F)
    require_positive("f-stop", n)
    require_beyond_focal("depth", P, F)
    require_beyond_focal("focus distance", U, F)
    k = wavenumber(wavelength_nm)
    a = F / n / 2.0
    V_U = film_distance(U, F, "paper")  # eq. (1)
    V_P = image_distance(P, F)  # eq. (1)
    u = k * a * a * np.abs(1.0 / P - 1.0 / U)  # eqs. (15)/(17), Fresnel form
    v = v_per_mm(F, n, film_dist, wavelength_nm)
    return {
        "z_mm": V_P - V_U,
        "u": u,
        "v_per_mm": v,
        "coc_radius_mm": coc_radius_on_film(P, U, 2.0 * a, film_dist),
        "airy_radius_mm": AIRY_FIRST_ZERO / v,
    }


def v_per_mm(focal_length, f_number, film_distance_mm, wavelength_nm=DEFAULT_WAVELENGTH_NM):
    """Lommel's v per millimetre of radius on a film ``film_distance_mm`` behind the lens, 1/mm.

    ``v = k a r / D`` (eqs. (16), (18), with the film at D; module notes): ``k a / D`` with
    k = 2π / λ (:func:`wavenumber`) and a = d / 2 = F / (2 n). It does not depend on the depth.
    """
    a = focal_length / f_number / 2.0
    return wavenumber(wavelength_nm) * a / film_distance_mm  # eqs. (16)/(18)


def airy_radius_on_film(focal_length, f_number, film_distance_mm, wavelength_nm=DEFAULT_WAVELENGTH_NM):
    """Radius of the Airy pattern's first dark ring on a film ``film_distance_mm`` behind the lens, mm.

    ``AIRY_FIRST_ZERO / v_per_mm`` (eqs. (16), (18), (19): the first zero of J1 at v = 3.8317);
    :func:`defocus`'s ``airy_radius_mm``, without a depth.
    """
    return AIRY_FIRST_ZERO / v_per_mm(focal_length, f_number, film_distance_mm, wavelength_nm)


def radial_profile(
    depth,
    focus,
    focal_length,
    f_number,
    r,
    *,
    wavelength_nm=DEFAULT_WAVELENGTH_NM,
    film="fixed-fov",
    normalise="energy",
    filmback=None,
):
    """The PSF of a point at ``depth`` as a function of the radius on the film, in mm or in pixels.

    Parameters
    ----------
    depth, focus, focal_length, f_number : float
        As :func:`defocus`.
    r : array
        Radii on the film: mm, or pixels when ``filmback`` is given.
    normalise : {"energy", "peak"}
        ``"energy"``: per unit area (mm², or px² with ``filmback``) so that ``∫ PSF 2πr dr = 1``;
        ``"peak"``: I/I0 (1 at an in-focus centre).
    filmback : Filmback, optional
        Measure ``r`` in pixels of this filmback (its mean pixel pitch).

    Returns
    -------
    array like ``r``.
    """
    p = defocus(depth, focus, focal_length, f_number, wavelength_nm=wavelength_nm, film=film)
    scale = float(p["v_per_mm"]) * (filmback.pixel_pitch_mm if filmback is not None else 1.0)  # v per unit r
    i = lommel_intensity(float(p["u"]), np.asarray(r, dtype=np.float64) * scale)
    if normalise == "peak":
        return i
    if normalise == "energy":
        return i * scale**2 / TOTAL_ENERGY
    raise OptionError("normalise", normalise, "one of energy, peak")


# --------------------------------------------------------------------------------------------
# chromatic weights


def chromatic_channels(chromatic, wavelength_nm=DEFAULT_WAVELENGTH_NM):
    """Resolve the ``chromatic`` option into wavelengths and per-channel weights.

    Parameters
    ----------
    chromatic : bool, str or sequence of 3 floats
        ``False``: one channel at ``wavelength_nm``. ``True`` or ``"rgb"``: three channels at
        610 / 550 / 465 nm. ``"spectral"``: three channels, each a CIE-weighted integral over
        the visible band (:data:`cinelens.optics.spectrum.VISIBLE_BAND_NM`, :func:`spectral_weights`).
        Three numbers: per-channel wavelengths, nm.

    Returns
    -------
    wavelengths_nm : (L,) float64
    weights : (C, L) float64, C = 1 or 3, rows summing to 1.
    """
    if chromatic is False or chromatic is None or chromatic == "off" or chromatic == "mono":
        return np.array([check_wavelength("wavelength", wavelength_nm)]), np.ones((1, 1))
    if chromatic is True or chromatic == "rgb":
        return np.array(RGB_WAVELENGTHS_NM), np.eye(3)
    if chromatic == "spectral":
        wl = band_wavelengths()
        return wl, spectral_weights(wl).T
    expected = "off, rgb, spectral or three wavelengths in nm"
    if isinstance(chromatic, str):
        try:
            chromatic = [float(x) for x in chromatic.split(",")]
        except ValueError:
            raise OptionError("chromatic", chromatic, expected) from None
    try:
        wl = np.asarray(chromatic, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise OptionError("chromatic", chromatic, expected) from None
    lo, hi = WAVELENGTH_RANGE_NM
    if wl.size != 3 or not np.all((wl >= lo) & (wl <= hi)):
        raise OptionError(
            "chromatic", chromatic, f"off, rgb, spectral or three wavelengths in nm ({lo:g}-{hi:g})"
        )
    return wl, np.eye(3)
