"""The diffraction kernel's fast builds and the convolution's kernel trim against their plain twins.

The kernel builder computes each wavelength's pattern with pupil grids shared across the band and, for
large patterns, a matrix Fourier transform over the pupil's support; both must be the same discrete
transform as :func:`~cinelens.optics.aperture.fraunhofer_psf`. The convolution drops a kernel's zero
ring; it must give the direct convolution's sum.
"""

from __future__ import annotations

import math

import pytest
import torch

from cinelens.camera.lens import ApertureShape
from cinelens.filters import diffraction_kernel, fft_convolve
from cinelens.filters.convolve import trim_kernel
from cinelens.filters.kernels import (
    _fraunhofer_fast,
    _PolarGrids,
    _psf_plan,
    _pupil_support,
    spectral_weights,
)
from cinelens.optics.aperture import fraunhofer_psf
from cinelens.optics.spectrum import DEFAULT_WAVELENGTH_NM, band_wavelengths
from tests.reference.filters import direct_convolve_reference
from tests.reference.optics import fraunhofer_psf_reference

BAND = (400.0, 700.0, 50.0)
IRISES = [ApertureShape(0), ApertureShape(6, 15.0), ApertureShape(5, 7.0, 0.4)]


def _uses_mft(size: int, scale_px: float, shape: ApertureShape) -> bool:
    o, n, grid, nfft = _psf_plan(size, scale_px)
    p = _pupil_support(shape, grid / nfft)
    return p < nfft and n * p * (n + p) < 4.0 * nfft * nfft * math.log2(nfft)


@pytest.mark.parametrize("shape", IRISES, ids=["circle", "6-blade", "5-curved"])
@pytest.mark.parametrize(
    ("size", "scale_px"),
    [(9, 0.0587), (55, 0.469), (63, 4.0), (63, 20.0)],
    ids=["f1-subpixel", "f8-subpixel", "scale4", "scale20"],
)
def test_fast_pattern_is_fraunhofer_psf(shape, size, scale_px):
    grids = _PolarGrids(shape, None)
    worst = 0.0
    for lam in band_wavelengths(BAND):  # one grid set across the band, as the builder uses it
        s = scale_px * lam / DEFAULT_WAVELENGTH_NM
        fast = _fraunhofer_fast(grids, size, s)
        ref = fraunhofer_psf(shape, size, s, dtype=torch.float64)
        assert fast.shape == (size, size)
        assert abs(float(fast.sum()) - 1.0) < 1e-12
        worst = max(worst, float((fast - ref).abs().max() / ref.max()))
    assert worst < 1e-6  # the same DFT (float32 pupil, complex64 FFT against complex128 MFT)


def test_both_transforms_are_exercised():
    assert _uses_mft(63, 20.0, IRISES[1])
    assert _uses_mft(31, 60.0, IRISES[0])
    assert not _uses_mft(55, 0.469, IRISES[1])
    assert not _uses_mft(63, 4.0, IRISES[1])


def test_large_pattern_against_the_analytic_twin():
    # A pattern whose FFT grid would be 4097 wide (MIN_PUPIL_SAMPLES): the matrix transform is the
    # discrete pattern of the sampled pupil, within its sampling of the exact polygon transform.
    shape = ApertureShape(6, 10.0)
    fast = _fraunhofer_fast(_PolarGrids(shape, None), 31, 138.0)
    ref = torch.as_tensor(fraunhofer_psf_reference(shape, 31, 138.0))
    assert float((fast - ref).abs().max() / ref.max()) < 0.02


def test_kernel_is_the_band_sum_of_fraunhofer_psfs():
    shape = ApertureShape(6, 15.0)
    size, scale = 63, 20.0
    k = diffraction_kernel(shape, size=size, scale_px=scale, band_nm=BAND, cache=None).double()
    wl = band_wavelengths(BAND)
    w = torch.as_tensor(spectral_weights(wl))
    acc = sum(
        w[i][:, None, None] * fraunhofer_psf(shape, size, scale * lam / 550.0, dtype=torch.float64)
        for i, lam in enumerate(wl)
    )
    acc = acc / acc.sum(dim=(1, 2), keepdim=True)
    assert torch.allclose(k, acc, atol=1e-7)


def test_trim_keeps_the_convolution():
    g = torch.Generator().manual_seed(3)
    core = torch.rand(3, 7, 7, generator=g, dtype=torch.float64)
    kernel = torch.nn.functional.pad(core, (6, 6, 6, 6))  # 19 px with a 6 px zero ring
    kernel[1, 9, 15] = 0.5  # one tap off-centre: the ring kept is the narrowest side's
    assert trim_kernel(kernel).shape[-1] == 13
    assert trim_kernel(torch.zeros(1, 5, 5)).shape[-1] == 1
    img = torch.rand(1, 3, 40, 52, generator=g, dtype=torch.float64)
    for border in ("zero", "reflect", "replicate"):
        got = fft_convolve(img, kernel, border)
        assert torch.allclose(got, direct_convolve_reference(img, kernel, border), atol=1e-9)


def test_default_band_weights_are_colour_sciences():
    from cinelens.optics.spectrum import VISIBLE_BAND_NM, _weights_from_colour

    wl = tuple(float(w) for w in band_wavelengths(VISIBLE_BAND_NM))
    tabulated = spectral_weights(list(wl))
    assert tabulated.shape == (21, 3)
    assert (tabulated == _weights_from_colour(wl)).all()


def test_default_kernel_builds_without_colour_science():
    import subprocess
    import sys

    code = (
        "import sys; from cinelens.filters import diffraction_kernel; "
        "diffraction_kernel(6, size=15, scale_px=0.5, cache=None); print('colour' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
