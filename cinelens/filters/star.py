"""Star and diffraction filters: image -> image on scene-linear (B, C, H, W) tensors.

``out = I - s·H + s·(H ⊛ K)`` where ``K`` is a unit-energy kernel from :mod:`cinelens.filters.kernels`,
``s`` the strength (the fraction of light the filter diffracts) and ``H`` the light that reaches the filter:
the whole image by default (no threshold is needed: a highlight a thousand times brighter than its
surroundings grows spikes a thousand times brighter, while dim areas only lose the fraction ``s`` and get
it back from their neighbours). An artistic ``threshold`` keeps light below a luminance out of ``H``.
Total light is conserved: ``ΣH ⊛ K = ΣH``.
"""

from __future__ import annotations

import math

import torch

from cinelens.budget import check_memory
from cinelens.camera.lens import ApertureShape
from cinelens.errors import OptionError
from cinelens.filters.convolve import check_image, fft_convolve, next_fast_len
from cinelens.filters.kernels import (
    KERNEL_CACHE,
    KernelCache,
    default_star_size,
    diffraction_kernel,
    star_kernel,
)
from cinelens.optics.spectrum import VISIBLE_BAND_NM

#: Rec.709 luminance weights (linear RGB), for the threshold.
LUMA_709 = (0.2126, 0.7152, 0.0722)


def _strength(value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and 0.0 <= value <= 1.0):
        raise OptionError("strength", value, "a fraction between 0 and 1")
    return value


def _threshold(value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value >= 0):
        raise OptionError("threshold", value, "a number >= 0")
    return value


def diffracted_part(image: torch.Tensor, threshold: float = 0.0) -> torch.Tensor:
    """The light the filter acts on: all of it, or above a luminance ``threshold`` (soft, hue-preserving).

    ``H = I · max(0, 1 - t / Y)`` with ``Y`` the Rec.709 luminance of the first three channels (per channel
    for other channel counts): a pixel of luminance ``Y > t`` gives ``Y - t`` of its light, with its colour.
    """
    threshold = _threshold(threshold)
    if threshold == 0.0:
        return image
    if image.shape[1] >= 3:
        w = torch.tensor(LUMA_709, dtype=image.dtype, device=image.device)[None, :, None, None]
        y = (image[:, :3] * w).sum(dim=1, keepdim=True)
    else:
        y = image
    frac = torch.clamp(1.0 - threshold / torch.clamp(y, min=1e-30), min=0.0)
    return image * frac


def apply_kernel(
    image: torch.Tensor,
    kernel: torch.Tensor,
    strength: float = 1.0,
    threshold: float = 0.0,
    border: str = "reflect",
) -> torch.Tensor:
    """Mix the fraction ``strength`` of the light through a unit-energy ``kernel``.

    Parameters
    ----------
    image : torch.Tensor, (B, C, H, W)
        Scene-linear.
    kernel : torch.Tensor, (C, k, k) or (1, k, k)
        Sums to 1 per channel.
    strength : float
        In [0, 1]; 0 returns the image unchanged.
    threshold : float
        Luminance below which light is left alone (0: all light).
    border : {"reflect", "zero", "replicate"}
        The world outside the frame (:func:`cinelens.filters.convolve.fft_convolve`): ``zero`` conserves the
        frame's total exactly; ``reflect`` keeps uniform areas uniform up to the edges.

    Returns
    -------
    torch.Tensor, (B, C, H, W)
    """
    check_image(image)
    s = _strength(strength)
    if s == 0.0:
        return image.clone()
    b, c, ih, iw = image.shape
    ks = int(kernel.shape[-1])
    fh, fw = next_fast_len(ih + ks - 1), next_fast_len(iw + ks - 1)
    # the padded image, its spectrum, the kernel's spectrum and the product (complex64), the result
    check_memory("image", "the convolution", 24.0 * b * c * fh * fw + 8.0 * c * fh * fw)
    h = diffracted_part(image, threshold)
    k = kernel.to(image.device)
    spread = fft_convolve(h, k, border)
    # Non-negative light through a non-negative kernel is non-negative; the FFT's roundoff is not (~1e-6
    # of the brightest pixel, where the frame is dark): such channels are clamped at 0.
    light = (h >= 0).flatten(2).all(dim=2) & (k >= 0).flatten(1).all(dim=1)[None, :]  # (B, C)
    spread = torch.where(light[:, :, None, None], spread.clamp(min=0.0), spread)
    return image - s * h + s * spread


def image_star_size(image: torch.Tensor, length_px: float, band_nm=VISIBLE_BAND_NM) -> int | None:
    """The default star kernel side for ``image``: :func:`~cinelens.filters.kernels.default_star_size`, but
    no wider than twice the image's diagonal (no spike can reach farther into the frame); None when
    ``length_px`` is invalid (the kernel builder reports it)."""
    try:
        length = float(length_px)
    except (TypeError, ValueError):
        return None
    if not (math.isfinite(length) and length > 0):
        return None
    frame = 2 * int(math.ceil(math.hypot(image.shape[-2], image.shape[-1]))) + 1
    return min(default_star_size(min(length, frame), band_nm), frame)  # (1e308 px would overflow the size)


def star_filter(
    image: torch.Tensor,
    points: int = 6,
    *,
    strength: float = 0.1,
    rotation_deg: float = 0.0,
    length_px: float = 60.0,
    spacing_px: float = 3.0,
    threshold: float = 0.0,
    falloff_px: float = 0.0,
    aperture: ApertureShape | int | None = None,
    scale_px: float = 0.5,
    size: int | None = None,
    border: str = "reflect",
    band_nm: tuple[float, float, float] = VISIBLE_BAND_NM,
    cache: KernelCache | None = KERNEL_CACHE,
) -> torch.Tensor:
    """Cross-screen star filter (4-, 6- or 8-point) on a scene-linear image.

    See :func:`cinelens.filters.kernels.star_kernel` for the physics and the parameters; ``strength`` is
    the fraction of light diffracted into the spikes, ``threshold`` an optional luminance floor. The default
    ``size`` is :func:`image_star_size` (the kernel builder's default, at most twice the image's diagonal).

    Shape: input (B, C, H, W) with C = 3 (RGB; use ``image[:, :3]`` for RGBA), output the same.
    """
    check_image(image)
    if image.shape[1] != 3:
        raise OptionError("image channels", image.shape[1], "3 (R, G, B)")
    s = _strength(strength)
    _threshold(threshold)
    if s == 0.0:
        return image.clone()
    if size is None:
        size = image_star_size(image, length_px, band_nm)
    k = star_kernel(
        points,
        rotation_deg=rotation_deg,
        length_px=length_px,
        spacing_px=spacing_px,
        strength=s,
        falloff_px=falloff_px,
        aperture=aperture,
        scale_px=scale_px,
        size=size,
        band_nm=band_nm,
        device=image.device,
        cache=cache,
    )
    return apply_kernel(image, k, s, threshold, border)


def diffraction_filter(
    image: torch.Tensor,
    aperture: ApertureShape | int | None = None,
    *,
    scale_px: float = 4.0,
    size: int = 127,
    strength: float = 1.0,
    threshold: float = 0.0,
    border: str = "reflect",
    band_nm: tuple[float, float, float] = VISIBLE_BAND_NM,
    cache: KernelCache | None = KERNEL_CACHE,
    progress=None,
) -> torch.Tensor:
    """Convolve with the band-integrated Fraunhofer PSF of the iris (Airy for a circle, spikes for blades).

    ``scale_px`` is ``2 λ n / p`` at 550 nm (:func:`cinelens.optics.aperture.pattern_scale_px`); the Airy
    first dark ring lies at ``0.61 scale_px`` pixels. ``strength`` 1 is the physical lens (all light passes
    the iris); less mixes in the undiffracted image. ``progress(done, total)`` is called during a kernel
    build (:func:`~cinelens.filters.kernels.diffraction_kernel`, which also documents the sub-pixel fast
    path).

    Shape: input (B, 3, H, W), output the same.
    """
    check_image(image)
    if image.shape[1] != 3:
        raise OptionError("image channels", image.shape[1], "3 (R, G, B)")
    s = _strength(strength)
    _threshold(threshold)
    if s == 0.0:
        return image.clone()
    k = diffraction_kernel(
        aperture,
        size=size,
        scale_px=scale_px,
        band_nm=band_nm,
        device=image.device,
        cache=cache,
        progress=progress,
    )
    return apply_kernel(image, k, s, threshold, border)


class StarFilter(torch.nn.Module):
    """Module twin of :func:`star_filter` (the kornia pattern): parameters fixed at construction."""

    def __init__(self, points: int = 6, **kwargs):
        super().__init__()
        self.points = points
        self.kwargs = kwargs

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return star_filter(image, self.points, **self.kwargs)


class DiffractionFilter(torch.nn.Module):
    """Module twin of :func:`diffraction_filter`."""

    def __init__(self, aperture: ApertureShape | int | None = None, **kwargs):
        super().__init__()
        self.aperture = aperture
        self.kwargs = kwargs

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return diffraction_filter(image, self.aperture, **self.kwargs)
