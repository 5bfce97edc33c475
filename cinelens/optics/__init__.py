"""Pure lens maths, no I/O (P&C 1981, §2): thin lens, depth of field, circle of confusion, diffraction.

Works on floats, numpy arrays and torch tensors.
"""

from cinelens.optics.thin_lens import (
    CRITERIA,
    DEFAULT_CRITERION,
    FILM_CONVENTIONS,
    acceptable_coc,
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
    "FILM_CONVENTIONS",
    "acceptable_coc",
    "coc_diameter",
    "coc_diameter_at_infinity",
    "depth_of_field",
    "hyperfocal_distance",
    "image_distance",
    "object_distance",
]
