"""Pure lens maths, no I/O (P&C 1981, §2): thin lens, depth of field, circle of confusion, diffraction.

Works on floats, numpy arrays and torch tensors.
"""

from cinelens.optics.spectrum import DEFAULT_WAVELENGTH_NM, VISIBLE_BAND_NM, spectral_weights
from cinelens.optics.thin_lens import (
    CRITERIA,
    DEFAULT_CRITERION,
    DEFAULT_FILM,
    FILMS,
    Film,
    acceptable_coc,
    check_lens,
    coc_diameter,
    coc_diameter_at_infinity,
    depth_of_field,
    hyperfocal_distance,
    image_distance,
    object_distance,
)

__all__ = [
    "CRITERIA",
    "DEFAULT_CRITERION",
    "DEFAULT_FILM",
    "DEFAULT_WAVELENGTH_NM",
    "FILMS",
    "Film",
    "VISIBLE_BAND_NM",
    "acceptable_coc",
    "check_lens",
    "coc_diameter",
    "coc_diameter_at_infinity",
    "depth_of_field",
    "hyperfocal_distance",
    "image_distance",
    "object_distance",
    "spectral_weights",
]
