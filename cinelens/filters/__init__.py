"""Image-space effects on scene-linear ``(B, C, H, W)`` tensors (P&C 1981 §1, §5: "fade in, fade out, ...
lens distortions and filtering").

Colour is premultiplied by alpha (RGBA images): glare, exposure, vignetting and fades change the light and
keep A, distortion moves A with the picture, dissolves mix RGBA (docs/filters.md §0).

Kernel builders (:mod:`cinelens.filters.kernels`) are kept apart from the code that applies them
(:mod:`cinelens.filters.convolve`, :mod:`cinelens.filters.star`).
"""

from cinelens.filters.convolve import fft_convolve
from cinelens.filters.distortion import (
    BrownConrady,
    LensDistortion,
    apply_st_map,
    cos4_factor,
    distort_image,
    source_map,
    st_map,
    undistort_image,
    vignette,
)
from cinelens.filters.frame import apply_frame_filters
from cinelens.filters.grade import cross_dissolve, dissolve_plan, exposure, fade, fade_amount
from cinelens.filters.kernels import (
    KERNEL_CACHE,
    KernelCache,
    diffraction_kernel,
    spectral_weights,
    star_kernel,
)
from cinelens.filters.star import DiffractionFilter, StarFilter, apply_kernel, diffraction_filter, star_filter

__all__ = [
    "BrownConrady",
    "DiffractionFilter",
    "LensDistortion",
    "StarFilter",
    "apply_frame_filters",
    "apply_st_map",
    "cos4_factor",
    "cross_dissolve",
    "dissolve_plan",
    "distort_image",
    "exposure",
    "fade",
    "fade_amount",
    "source_map",
    "st_map",
    "undistort_image",
    "vignette",
    "KERNEL_CACHE",
    "KernelCache",
    "apply_kernel",
    "diffraction_filter",
    "diffraction_kernel",
    "fft_convolve",
    "spectral_weights",
    "star_filter",
    "star_kernel",
]
