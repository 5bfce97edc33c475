"""The sRGB transfer function (IEC 61966-2-1), on numpy arrays and torch tensors.

The one definition of the display encoding: PNG previews and contact sheets
(:func:`cinelens.image.io.to_display`), sRGB textures read as linear (:func:`cinelens.image.io.read_texture`)
and the adaptive sampler's contrast test, measured on display values (:mod:`cinelens.trace.sampler`).

numpy input is computed in float64 (the previews' 8-bit values are rounded from it); a torch tensor
given to :func:`encode_srgb` stays a tensor of its own dtype and device (the sampler's float32, on its
device). OpenImageIO's colour
conversion (``ImageBufAlgo.colorconvert``) is not used: it differs from this one by one 8-bit level in
about 0.1 % of the values of a ramp, and previews are compared byte for byte.
"""

from __future__ import annotations

import sys

import numpy as np

#: Linear values at or below this are encoded by the linear segment.
LINEAR_CUT = 0.0031308
#: Encoded values at or below this are decoded by the linear segment (12.92 x LINEAR_CUT, rounded).
ENCODED_CUT = 0.04045
#: Slope of the linear segment.
SLOPE = 12.92
#: The power segment ``(1 + OFFSET) x^(1 / GAMMA) - OFFSET``.
GAMMA = 2.4
OFFSET = 0.055


def _tensor_module(x):
    """torch, when ``x`` is a tensor (torch is then already loaded), else None."""
    torch = sys.modules.get("torch")
    return torch if torch is not None and isinstance(x, torch.Tensor) else None


def encode_srgb(linear):
    """Linear Rec.709 -> sRGB-encoded display values in [0, 1]; the input clipped to [0, 1] first.

    Parameters
    ----------
    linear : array-like or torch tensor, any shape

    Returns
    -------
    float64 numpy array, or a tensor of the input's dtype and device, of the same shape.
    """
    torch = _tensor_module(linear)
    if torch is not None:
        x = linear.clamp(0.0, 1.0)
        return torch.where(x <= LINEAR_CUT, SLOPE * x, (1 + OFFSET) * x.pow(1 / GAMMA) - OFFSET)
    x = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= LINEAR_CUT, SLOPE * x, (1 + OFFSET) * np.power(x, 1 / GAMMA) - OFFSET)


def decode_srgb(encoded) -> np.ndarray:
    """sRGB-encoded values -> linear, float64 (the inverse of :func:`encode_srgb` on [0, 1]; not clipped).

    ``encoded``: array-like, any shape; the result has its shape.
    """
    x = np.asarray(encoded, dtype=np.float64)
    return np.where(x <= ENCODED_CUT, x / SLOPE, np.power((x + OFFSET) / (1 + OFFSET), GAMMA))
