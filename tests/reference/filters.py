"""Reference twins of :mod:`cinelens.filters`: spatial convolution and the exact distortion map."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from cinelens.filters.convolve import _check_kernel, check_image
from cinelens.filters.distortion import BrownConrady, _exact_map, _frame


def direct_convolve_reference(
    image: torch.Tensor, kernel: torch.Tensor, border: str = "zero"
) -> torch.Tensor:
    """Slow float64 twin of :func:`~cinelens.filters.convolve.fft_convolve` (spatial convolution)."""
    check_image(image)
    kernel = _check_kernel(image, kernel)
    if border != "zero":
        ph, pw = kernel.shape[-2] // 2, kernel.shape[-1] // 2
        mode = (
            "reflect"
            if (border == "reflect" and ph < image.shape[2] and pw < image.shape[3])
            else "replicate"
        )
        padded = F.pad(image.to(torch.float64), (pw, pw, ph, ph), mode=mode)
        return direct_convolve_reference(padded, kernel)[
            ..., ph : ph + image.shape[2], pw : pw + image.shape[3]
        ]
    c = image.shape[1]
    k = kernel.to(torch.float64)
    if k.shape[0] == 1:
        k = k.expand(c, -1, -1)
    weight = torch.flip(k, dims=(-2, -1))[:, None]  # conv2d correlates; flip for convolution
    out = F.conv2d(image.to(torch.float64), weight, padding=(k.shape[-2] // 2, k.shape[-1] // 2), groups=c)
    return out


def source_map_reference(
    height: int,
    width: int,
    model: BrownConrady,
    direction: str = "distort",
    *,
    focal_px: float | None = None,
    centre_px: tuple[float, float] | None = None,
    supersample: int = 1,
) -> torch.Tensor:
    """Slow twin of :func:`~cinelens.filters.distortion.source_map`: the exact map at every sample
    (float64, CPU)."""
    f, cx, cy = _frame(height, width, focal_px, centre_px)
    s = int(supersample)
    px = (torch.arange(width * s, dtype=torch.float64) + 0.5) / s
    py = (torch.arange(height * s, dtype=torch.float64) + 0.5) / s
    return _exact_map(px, py, model, direction, f, cx, cy)
