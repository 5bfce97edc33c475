"""Applying kernels: FFT convolution of (B, C, H, W) images.

Borders: ``border="zero"`` is the linear convolution of the frame alone: light from outside the frame does
not enter it, light spread beyond the frame leaves it; for a kernel that sums to 1 and an image whose light
stays inside the frame the total is conserved exactly (to rounding). ``"reflect"`` (the filters' default)
stands in for the world outside the frame by mirroring the image across its edges, so a uniform field stays
uniform up to the border instead of darkening there; an image with a black margin as wide as the kernel is
treated exactly as with ``"zero"``. ``"replicate"`` repeats the edge pixels.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from cinelens.errors import InputError

_FFT_CACHE: dict[tuple, tuple[torch.Tensor, torch.Tensor]] = {}
_FFT_CACHE_MAX = 8


def check_image(image: torch.Tensor, name: str = "image") -> None:
    """Raise :class:`InputError` unless ``image`` is a floating (B, C, H, W) tensor."""
    if not isinstance(image, torch.Tensor) or image.ndim != 4 or not image.is_floating_point():
        shape = tuple(image.shape) if isinstance(image, torch.Tensor) else type(image).__name__
        raise InputError(f"{name}: expected a floating-point (B, C, H, W) tensor, got {shape}")


def next_fast_len(n: int) -> int:
    """Smallest integer >= n whose prime factors are 2, 3 and 5 (fast FFT sizes)."""
    m = max(1, int(n))
    while True:
        k = m
        for p in (2, 3, 5):
            while k % p == 0:
                k //= p
        if k == 1:
            return m
        m += 1


def _check_kernel(image: torch.Tensor, kernel: torch.Tensor) -> torch.Tensor:
    if kernel.ndim == 2:
        kernel = kernel[None]
    if kernel.ndim != 3 or kernel.shape[-1] % 2 != 1 or kernel.shape[-2] % 2 != 1:
        raise InputError(f"kernel: expected (C, k, k) with odd k, got {tuple(kernel.shape)}")
    if kernel.shape[0] not in (1, image.shape[1]):
        raise InputError(
            f"kernel has {kernel.shape[0]} channels, the image {image.shape[1]}: expected 1 or equal"
        )
    return kernel


_TRIM_CACHE: dict[tuple, tuple[torch.Tensor, torch.Tensor]] = {}


def _trimmed(kernel: torch.Tensor) -> torch.Tensor:
    """:func:`trim_kernel`, the same view object for the same kernel (so its spectrum stays cached)."""
    key = (id(kernel), kernel._version, tuple(kernel.shape), str(kernel.device))
    hit = _TRIM_CACHE.get(key)
    if hit is not None and hit[0] is kernel:
        return hit[1]
    out = trim_kernel(kernel)
    if len(_TRIM_CACHE) >= _FFT_CACHE_MAX:
        _TRIM_CACHE.pop(next(iter(_TRIM_CACHE)))
    _TRIM_CACHE[key] = (kernel, out)
    return out


def _kernel_spectrum(kernel: torch.Tensor, fh: int, fw: int, device, dtype) -> torch.Tensor:
    # Keyed by the kernel object itself (the entry holds a reference, so its id cannot be reused while
    # cached) and its version counter (an in-place change invalidates it).
    key = (id(kernel), kernel._version, tuple(kernel.shape), fh, fw, str(device), dtype)
    hit = _FFT_CACHE.get(key)
    if hit is not None and hit[0] is kernel:
        return hit[1]
    # rfft2 in two passes so the zero padding costs nothing in the first: along W over the kernel's k
    # rows only, then along H (zero-padded to fh) over every column.
    rows = torch.fft.rfft(kernel.to(device=device, dtype=dtype), n=fw, dim=-1)
    spec = torch.fft.fft(rows, n=fh, dim=-2)
    if len(_FFT_CACHE) >= _FFT_CACHE_MAX:
        _FFT_CACHE.pop(next(iter(_FFT_CACHE)))
    _FFT_CACHE[key] = (kernel, spec)
    return spec


BORDERS: tuple[str, ...] = ("zero", "reflect", "replicate")


def trim_kernel(kernel: torch.Tensor) -> torch.Tensor:
    """``kernel`` (C, k, k) without the all-zero ring around it (the same rings on every side, so the
    centre stays the centre): convolving with either is the same sum, on a smaller FFT."""
    k = kernel.shape[-1]
    if kernel.shape[-2] != k or k < 3:
        return kernel
    nz = kernel.detach().abs().amax(dim=0) > 0
    if not bool(nz.any()):
        return kernel[..., k // 2 : k // 2 + 1, k // 2 : k // 2 + 1]
    rows = torch.nonzero(nz.any(dim=1)).flatten()
    cols = torch.nonzero(nz.any(dim=0)).flatten()
    t = min(int(rows[0]), k - 1 - int(rows[-1]), int(cols[0]), k - 1 - int(cols[-1]))
    return kernel[..., t : k - t, t : k - t] if t > 0 else kernel


def fft_convolve(image: torch.Tensor, kernel: torch.Tensor, border: str = "zero") -> torch.Tensor:
    """Convolve every image of a batch with a per-channel kernel by FFT; output has the input's size.

    Parameters
    ----------
    image : torch.Tensor, (B, C, H, W) float
    kernel : torch.Tensor, (C, k, k), (1, k, k) or (k, k)
        Odd sides; the kernel centre ``(k//2, k//2)`` is the output pixel itself.
    border : {"zero", "reflect", "replicate"}
        What lies outside the frame (module notes). ``reflect`` falls back to ``replicate`` when the kernel
        is wider than the image.

    Returns
    -------
    torch.Tensor, (B, C, H, W), the dtype and device of ``image``.

    Notes
    -----
    A zero ring around the kernel is dropped first (:func:`trim_kernel`: the sub-pixel diffraction kernel
    is mostly zeros). Padded to a fast size of at least ``H + k - 1`` by ``W + k - 1`` (linear, not
    circular), computed in float32 (float64 inputs stay float64). The kernel's spectrum is cached per
    FFT size and device, so a sequence of frames pays for it once. Cost ``O(HW log HW)`` whatever the
    kernel size: prefer it to direct convolution for kernels over ~15 px.
    """
    check_image(image)
    kernel = _check_kernel(image, kernel)
    if border not in BORDERS:
        raise InputError(f"border: invalid value {border!r}: expected one of {', '.join(BORDERS)}")
    kernel = _trimmed(kernel)
    _, _, h, w = image.shape
    kh, kw = kernel.shape[-2:]
    ph, pw = kh // 2, kw // 2
    fh, fw = next_fast_len(h + kh - 1), next_fast_len(w + kw - 1)
    dtype = torch.float64 if image.dtype == torch.float64 else torch.float32
    x = image.to(dtype)
    if border == "zero":
        oy, ox = ph, pw
    else:
        mode = "reflect" if (border == "reflect" and ph < h and pw < w) else "replicate"
        x = F.pad(x, (pw, pw, ph, ph), mode=mode)
        # The padded signal has length h + 2 ph <= fh: the outputs for the frame (full[2ph : 2ph + h]) use
        # no wrapped-around samples, so the FFT size is the same as for the zero border.
        oy, ox = 2 * ph, 2 * pw
    spec = _kernel_spectrum(kernel, fh, fw, image.device, dtype)
    img = torch.fft.rfft2(x, s=(fh, fw))
    img *= spec
    full = torch.fft.irfft2(img, s=(fh, fw))
    return full[..., oy : oy + h, ox : ox + w].to(image.dtype)
