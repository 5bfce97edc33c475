"""PSF tables: one model's pixel tables at given depths, mixed into channels (P&C 1981, §3.2, eq. (21)).

:func:`tabulate` builds the tables of a bank (:mod:`cinelens.focus.psf_bank`) or of one depth
(:func:`psf_table`): for each depth and wavelength a :class:`~cinelens.focus.psf_models.PsfSpec` (the CoC
radius, Lommel's u and the diffraction scale v per px of :meth:`cinelens.camera.Lens.defocus`), the model's
monochrome tables, and the chromatic mix of their channels.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from cinelens.camera import Filmback, Lens
from cinelens.errors import InputError, OptionError, check_choice
from cinelens.focus.psf_budget import estimate_psf_bank
from cinelens.focus.psf_models import PSF_MODELS, PsfSpec
from cinelens.optics.diffraction import chromatic_channels
from cinelens.optics.spectrum import DEFAULT_WAVELENGTH_NM
from cinelens.optics.thin_lens import DEFAULT_FILM, FILMS, Film

#: Default energy a table may leave out beyond its support.
DEFAULT_ENERGY_TOL = 1e-4
#: Default cap on a table's radius, px (the Lommel tail is wide; see build_psf_bank).
DEFAULT_MAX_RADIUS_PX = 256.0
#: Default width of the annuli over which the radial PSF is shared among pixels, px.
DEFAULT_RADIAL_STEP_PX = 1.0 / 32.0


def tabulate(
    lens,
    pitch,
    depths,
    r_px,
    wavelengths,
    weights,
    offs,
    model,
    film,
    *,
    energy_tol,
    radial_step_px,
    max_radius_px,
) -> Iterator[np.ndarray]:
    """(C, G, G, S, S) float64 tables, one per depth, made one at a time (a generator): monochrome model
    tables mixed into channels.

    ``depths`` (K,) mm and ``r_px`` (K,) their CoC radii, px; ``pitch`` the pixel pitch, mm; ``wavelengths``
    (L,) nm and ``weights`` (C, L) (:func:`~cinelens.optics.diffraction.chromatic_channels`); ``offs`` (G,)
    the sub-pixel offsets. Each table sums to 1 per channel (eq. (21)'s integral, normalised). The model's
    tables of a depth are let go as its table is given, so a caller that keeps each in float32 holds at
    most the model's float64 tables at once (:func:`~cinelens.focus.psf_budget.estimate_psf_bank`).
    """
    specs = []
    for z, r in zip(depths, r_px, strict=True):
        for wl in wavelengths:
            if lens.is_pinhole:
                specs.append(PsfSpec(float(z), 0.0, 0.0, 0.0, float(wl), lens))
            else:
                p = lens.defocus(z, film, wavelength_nm=wl)
                specs.append(
                    PsfSpec(float(z), float(r), float(p["u"]), float(p["v_per_mm"]) * pitch, float(wl), lens)
                )
    mono = PSF_MODELS[model].tables(
        specs, offs, energy_tol=energy_tol, radial_step_px=radial_step_px, max_radius_px=max_radius_px
    )
    n_wl = len(wavelengths)
    for k in range(len(depths)):
        per_wl = mono[k * n_wl : (k + 1) * n_wl]
        mono[k * n_wl : (k + 1) * n_wl] = [None] * n_wl
        s = max(t.shape[-1] for t in per_wl)
        if len(per_wl) == 1 and weights.shape == (1, 1):
            chans = per_wl[0][None]  # (1, G, G, S, S), already normalised
        else:
            stack = np.stack([_pad_np(t, s) for t in per_wl])  # (L, G, G, S, S)
            chans = np.einsum("cl,l...->c...", weights, stack)  # (C, G, G, S, S)
            chans /= chans.sum(axis=(-1, -2), keepdims=True)
        del per_wl
        yield chans


def psf_table(
    lens: Lens,
    filmback: Filmback,
    depth_mm: float,
    *,
    offset=(0.5, 0.5),
    model: str = "lommel",
    film: Film = DEFAULT_FILM,
    wavelength_nm=DEFAULT_WAVELENGTH_NM,
    chromatic: bool | str = False,
    energy_tol: float = DEFAULT_ENERGY_TOL,
    radial_step_px: float = DEFAULT_RADIAL_STEP_PX,
    max_radius_px: float = DEFAULT_MAX_RADIUS_PX,
) -> np.ndarray:
    """The PSF of one depth integrated over pixel squares (eq. (21)) for a sample at any offset.

    Parameters
    ----------
    offset : (float, float)
        Sample position inside its pixel, ``(x, y)`` in [0, 1) px from the pixel's top-left corner.
    Others as :func:`~cinelens.focus.psf_bank.build_psf_bank` (no cache: one table is cheap).

    Returns
    -------
    (C, S, S) float64 array summing to 1 per channel; entry (S//2, S//2) is the sample's pixel.
    """
    check_choice("psf model", model, PSF_MODELS)
    check_choice("film", film, FILMS)
    ox, oy = _offset(offset)
    z = _depth(lens, depth_mm)
    wavelengths, weights = chromatic_channels(chromatic, wavelength_nm)
    offs = np.array([ox]) if ox == oy else np.array([ox, oy])
    estimate_psf_bank(
        lens,
        filmback,
        z,
        z,
        model=model,
        film=film,
        wavelengths=wavelengths,
        channels=int(weights.shape[0]),
        offsets=offs.size,
        spacing="uniform",
        max_step_px=1.0,
        uniform_step_mm=1.0,
        energy_tol=energy_tol,
        max_radius_px=max_radius_px,
        where="psf table",
    )
    r = lens.coc_radius_px(z, filmback, film)
    (t,) = tabulate(
        lens,
        filmback.pixel_pitch_mm,
        [z],
        [r],
        wavelengths,
        weights,
        offs,
        model,
        film,
        energy_tol=energy_tol,
        radial_step_px=radial_step_px,
        max_radius_px=max_radius_px,
    )
    return t[:, -1, 0] if offs.size == 2 else t[:, 0, 0]  # [iy -> oy, ix -> ox]


def _offset(offset) -> tuple[float, float]:
    """``offset`` as ``(ox, oy)`` floats, px; :class:`OptionError` unless two numbers in [0, 1)."""
    try:
        ox, oy = (float(o) for o in offset)
    except (TypeError, ValueError):
        raise OptionError("offset", offset, "two numbers in [0, 1)") from None
    if not (0.0 <= ox < 1.0 and 0.0 <= oy < 1.0):
        raise OptionError("offset", offset, "two numbers in [0, 1)")
    return ox, oy


def _depth(lens: Lens, depth_mm) -> float:
    """``depth_mm`` as a float, mm; :class:`InputError` unless finite and beyond the focal length."""
    z = float(depth_mm)
    if not (math.isfinite(z) and z > lens.focal_length_mm):
        raise InputError(
            f"depth: invalid value {depth_mm} mm: expected more than the focal length "
            f"{lens.focal_length_mm} mm"
        )
    return z


def _pad_np(t: np.ndarray, s: int) -> np.ndarray:
    p = (s - t.shape[-1]) // 2
    return np.pad(t, [(0, 0)] * (t.ndim - 2) + [(p, p), (p, p)]) if p else t
