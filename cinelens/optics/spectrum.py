"""Wavelengths: the default wavelength, the visible band and the CIE weights of each wavelength in RGB.

One place for every wavelength constant of the diffraction PSF (P&C 1981, §3: eq. (15)'s ``k = 2π/λ``)
and of the star and diffraction filters, and the one function that weighs wavelengths into linear-sRGB
channels.

References
----------
CIE 015:2018, *Colorimetry*, 4th ed. (the CIE 1931 2° standard observer), through colour-science's
``MSDS_CMFS["CIE 1931 2 Degree Standard Observer"]`` and ``XYZ_to_RGB(..., "sRGB")`` (IEC 61966-2-1).
"""

from __future__ import annotations

import atexit
import functools
import math
import sys
import warnings
from typing import TYPE_CHECKING

from cinelens.errors import OptionError

if TYPE_CHECKING:  # numpy is imported where it is used: cinelens.optics stays free of its start-up
    import numpy as np

#: The default wavelength, nm (the paper's monochromatic case; green). Pattern scales and star
#: spacings are stated at this wavelength.
DEFAULT_WAVELENGTH_NM: float = 550.0

#: Per-channel wavelengths of the simple chromatic PSF, nm (R, G, B).
RGB_WAVELENGTHS_NM: tuple[float, float, float] = (610.0, 550.0, 465.0)

#: Spectral sampling of the visible band, nm (start, stop, step): the spectral PSF and the star and
#: diffraction filters integrate over these wavelengths.
VISIBLE_BAND_NM: tuple[float, float, float] = (380.0, 780.0, 20.0)

#: Wavelengths a monochromatic or per-channel PSF accepts, nm (inclusive).
WAVELENGTH_RANGE_NM: tuple[float, float] = (200.0, 2000.0)

#: Wavelengths the CIE 1931 observer tabulates, nm: the range :func:`spectral_weights` accepts.
CIE_RANGE_NM: tuple[float, float] = (360.0, 830.0)


def check_wavelength(name: str, value) -> float:
    """``value`` as a float if it lies in :data:`WAVELENGTH_RANGE_NM`; else :class:`OptionError`."""
    lo, hi = WAVELENGTH_RANGE_NM
    try:
        w = float(value)
    except (TypeError, ValueError):
        w = math.nan
    if not (math.isfinite(w) and lo <= w <= hi):
        raise OptionError(name, value, f"a wavelength in nm between {lo:g} and {hi:g}")
    return w


def band_wavelengths(band_nm: tuple[float, float, float] = VISIBLE_BAND_NM) -> np.ndarray:
    """Wavelengths ``start, start + step, ..., stop`` (inclusive), nm, shape (L,) float64."""
    import numpy as np

    start, stop, step = (float(x) for x in band_nm)
    if not (step > 0 and stop >= start):
        raise OptionError("band", band_nm, "(start, stop, step) with stop >= start and step > 0")
    return start + step * np.arange(int(math.floor((stop - start) / step + 1e-9)) + 1)


def spectral_weights(wavelengths_nm) -> np.ndarray:
    """Linear-sRGB weights of each wavelength for an equal-energy spectrum.

    The weight of wavelength λ in channel c is the linear-sRGB (Rec. 709) colour-matching function
    ``M_XYZ→RGB · [x̄, ȳ, z̄](λ)`` of the CIE 1931 2° observer, with the negative lobes of
    out-of-gamut spectral colours clipped to zero (a kernel with negative light would ring in HDR).

    Parameters
    ----------
    wavelengths_nm : sequence of float, shape (L,)
        Wavelengths, nm, inside :data:`CIE_RANGE_NM`.

    Returns
    -------
    numpy.ndarray, shape (L, 3) float64
        ``w[l, c] >= 0``; each column sums to 1, so a white point stays white and every channel's
        kernel keeps unit energy.
    """
    import numpy as np

    wl = tuple(float(w) for w in np.atleast_1d(np.asarray(wavelengths_nm, dtype=np.float64)))
    lo, hi = CIE_RANGE_NM
    if not wl or min(wl) < lo or max(wl) > hi:
        raise OptionError("wavelengths", list(wl), f"wavelengths between {lo:g} and {hi:g} nm")
    return _spectral_weights_cached(wl).copy()


@functools.cache
def _release_colour_oiio_at_exit() -> None:
    """Drop colour-science's module-level OpenImageIO objects when the interpreter exits.

    ``colour.io.image`` keeps OpenImageIO's ``ImageSpec`` and pixel types as globals; with torch
    loaded they outlive OpenImageIO's nanobind module at exit, which then prints "nanobind: leaked
    ..." lines on stderr. Released first, they go with the module.
    """

    def release() -> None:
        image = sys.modules.get("colour.io.image")
        if image is not None:
            for name in ("ImageSpec", "DOUBLE", "FLOAT", "HALF", "UINT8", "UINT16", "MAPPING_BIT_DEPTH"):
                image.__dict__.pop(name, None)

    atexit.register(release)


#: :func:`spectral_weights` of :data:`VISIBLE_BAND_NM`'s 21 wavelengths (rows 380, 400, ..., 780 nm; R, G, B),
#: as colour-science 0.4.7 computes them (``_weights_from_colour``; the tests check the two agree): the
#: default band's filter kernels are built without importing colour-science (seconds per process).
_VISIBLE_BAND_WEIGHTS: tuple[tuple[float, float, float], ...] = (
    (0.0001310409238840951, 0.0, 0.0012620355489593835),
    (0.0013514063746669824, 0.0, 0.013275542312821185),
    (0.012164776013249003, 0.0, 0.12629132698782433),
    (0.025161024609957307, 0.0, 0.3411452227687404),
    (0.0020237124613196136, 0.0, 0.32409159508838875),
    (0.0, 0.03488335287878161, 0.153267557176202),
    (0.0, 0.10584030843332982, 0.040666720117063924),
    (0.0, 0.2201342902886611, 0.0),
    (0.0, 0.2607861772115563, 0.0),
    (0.04473775893872815, 0.22303920846601594, 0.0),
    (0.18471058471309015, 0.12861610854338976, 0.0),
    (0.27990028635725567, 0.02670055417826549, 0.0),
    (0.24721638297967147, 0.0, 0.0),
    (0.13389737612715477, 0.0, 0.0),
    (0.04989319931818021, 0.0, 0.0),
    (0.0142034623542068, 0.0, 0.0),
    (0.0034543059532882686, 0.0, 0.0),
    (0.000881681595616656, 0.0, 0.0),
    (0.0002098520112282984, 0.0, 0.0),
    (5.052614964034553e-05, 0.0, 0.0),
    (1.2623118862114368e-05, 0.0, 0.0),
)


@functools.lru_cache(maxsize=8)
def _spectral_weights_cached(wavelengths: tuple[float, ...]) -> np.ndarray:
    import numpy as np

    if wavelengths == tuple(float(w) for w in band_wavelengths(VISIBLE_BAND_NM)):
        return np.array(_VISIBLE_BAND_WEIGHTS, dtype=np.float64)
    return _weights_from_colour(wavelengths)


def _weights_from_colour(wavelengths: tuple[float, ...]) -> np.ndarray:
    """The CIE 1931 2° colour-matching functions in linear sRGB, clipped at 0, each channel summing to 1."""
    import numpy as np

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*Matplotlib.*")
        # colour-science takes about a second to import; only spectral weights need it, so it is
        # imported here rather than with cinelens.optics.
        import colour

        _release_colour_oiio_at_exit()
        with colour.utilities.suppress_warnings(colour_runtime_warnings=True, colour_usage_warnings=True):
            cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"]
            xyz = np.asarray(cmfs[np.asarray(wavelengths, dtype=np.float64)], dtype=np.float64).reshape(-1, 3)
            rgb = np.asarray(colour.XYZ_to_RGB(xyz, "sRGB"), dtype=np.float64)
    rgb = np.clip(rgb, 0.0, None)
    total = rgb.sum(axis=0)
    if np.any(total <= 0):
        raise OptionError(
            "wavelengths", list(wavelengths), "a band that reaches every RGB channel (380-780 nm)"
        )
    return rgb / total
