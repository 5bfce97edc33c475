"""Kernel builders: band-integrated RGB diffraction and star-filter kernels (no image in sight).

Both kernels are Fraunhofer patterns built per wavelength and summed over the visible band with the CIE 1931
2° colour-matching functions turned into linear-sRGB weights (colour-science). They are normalised per
wavelength and per channel, so a filter built from them moves light without creating or losing any.

* :func:`diffraction_kernel` — the iris alone, ``|FFT(pupil)|²``
  (:func:`cinelens.optics.aperture.fraunhofer_psf`) at the pattern scale ``s(λ) = 2 λ n / p``: the Airy
  pattern for a circle, blade spikes for a polygon.
* :func:`star_kernel` — a cross-screen star filter: ``J`` crossed line gratings (4-, 6-, 8-point stars for
  ``J = 2, 3, 4``) in front of the iris. A thin grating of period ``Λ`` sends order ``m`` to
  ``x_m = m λ F / Λ`` on the film (red farther out than blue: the colour fringes of real star filters);
  each order is a copy of the iris's own diffraction pattern. Orders are summed incoherently (the orders are
  ``D/Λ`` Airy widths apart, dozens for any real filter, so their cross terms vanish). The order weights are
  those of a thin-line phase grating, ``|c_m|² ∝ sinc²(m w/Λ)`` (lines of width ``w``): the spike fades to
  its first zero at order ``Λ/w``, which is the spike length. The undiffracted order (0, ..., 0) is removed:
  the kernel is the *diffracted* light only, and the filter mixes it in with its strength.

Kernels are cached in memory (and on disk when a cache directory is given or ``CINELENS_CACHE_DIR`` is set),
keyed by every parameter that shapes them.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from cinelens.budget import BudgetError, check_count, check_extent, check_memory, format_number
from cinelens.camera.lens import ApertureShape
from cinelens.errors import OptionError
from cinelens.filters.kernel_cache import KERNEL_CACHE, KernelCache, shared_tensor
from cinelens.optics.aperture import (
    MAX_FFT_SIZE,
    MAX_OVERSAMPLE,
    MIN_PUPIL_SAMPLES,
    as_aperture_shape,
    boundary_radius,
    equal_area_scale,
    fraunhofer_psf,
    oversample_factor,
    pupil_mask,
)
from cinelens.optics.lommel import AIRY_FIRST_ZERO
from cinelens.optics.spectrum import (
    DEFAULT_WAVELENGTH_NM,
    VISIBLE_BAND_NM,
    band_wavelengths,
    spectral_weights,
)
from cinelens.threads import torch_threads

#: Star filter point counts and the number of crossed gratings that make them.
STAR_POINTS: dict[int, int] = {4: 2, 6: 3, 8: 4}
#: Most diffraction orders one star grating may put inside its kernel.
MAX_ORDERS: int = 1 << 20
#: The Airy first dark ring in pixels is this times the pattern scale (``AIRY_FIRST_ZERO / 2π``).
AIRY_PER_SCALE: float = AIRY_FIRST_ZERO / (2.0 * math.pi)
#: Sub-pixel fast path of the diffraction kernel: the energy the pattern may put beyond the part of the
#: kernel that is computed (it is folded back in by the FFT's periodicity and the normalisation).
SUBPIXEL_TAIL_ENERGY: float = 0.005


def _aperture_params(aperture: ApertureShape | int | None) -> dict:
    if aperture is None:
        aperture = ApertureShape()
    elif not isinstance(aperture, ApertureShape):
        aperture = ApertureShape(blades=int(aperture))
    return {
        "blades": aperture.blades,
        "rotation_deg": float(aperture.rotation_deg),
        "curvature": float(aperture.curvature),
    }


def _odd(option: str, size: int) -> int:
    size = int(size)
    if size < 1 or size % 2 != 1:
        raise OptionError(option, size, "an odd number of pixels >= 1")
    return size


def _positive(option: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise OptionError(option, value, "a finite number > 0")
    return value


# --------------------------------------------------------------------------- diffraction kernel


def diffraction_kernel(
    aperture: ApertureShape | int | None = None,
    *,
    size: int = 127,
    scale_px: float = 4.0,
    band_nm: tuple[float, float, float] = VISIBLE_BAND_NM,
    device: torch.device | str | None = None,
    cache: KernelCache | None = KERNEL_CACHE,
    progress=None,
) -> torch.Tensor:
    """Band-integrated RGB Fraunhofer PSF of the iris.

    Parameters
    ----------
    aperture : ApertureShape or int
        Iris shape (a circle by default).
    size : int
        Odd kernel side, pixels.
    scale_px : float
        Pattern scale at 550 nm, pixels per unit normalised pupil frequency: ``2 λ n / p``
        (:func:`cinelens.optics.aperture.pattern_scale_px`); the Airy first dark ring is at
        ``0.61 scale_px`` pixels. Each wavelength uses ``scale_px · λ / 550``.
    band_nm : (start, stop, step)
        Spectral sampling, nm.
    device
        Device of the returned kernel.
    cache : KernelCache or None
    progress : callable, optional
        ``progress(done, total)`` after each wavelength of a build (not called on a cache hit).

    Returns
    -------
    torch.Tensor, (3, size, size) float32
        Linear-sRGB kernel; every channel sums to 1.

    Notes
    -----
    Sub-pixel fast path: when the Airy pattern of the longest wavelength lies inside the centre pixel
    (first dark ring < 0.5 px), only the centre of the kernel that holds all but
    :data:`SUBPIXEL_TAIL_ENERGY` of the light is computed (:func:`subpixel_extent`) and the rest is zero.
    The tail left out is folded back in by the FFT's periodicity and the normalisation, so no light is
    lost; any pixel of a filtered image moves by at most ``2 · strength · SUBPIXEL_TAIL_ENERGY`` of the
    image's peak against the full kernel.

    Raises :class:`~cinelens.budget.BudgetError` before building when the kernel is over the hard cap,
    the pattern is wider than the whole kernel, or the build would exceed the memory budget.
    """
    size = _odd("size", size)
    scale_px = _positive("scale_px", scale_px)
    check_diffraction_kernel(size, scale_px, band_nm)
    params = {
        "aperture": _aperture_params(aperture),
        "size": size,
        "scale_px": scale_px,
        "band": list(band_nm),
    }
    key = KernelCache.key("diffraction", params)
    arr = cache.get(key) if cache is not None else None
    if arr is None:
        with torch_threads(1, device):  # many small FFTs: one CPU thread is fastest
            arr = _build_diffraction(aperture, size, scale_px, band_nm, device, progress)
        if cache is not None:
            cache.put(key, arr)
    return shared_tensor(key, arr, device) if cache is not None else torch.as_tensor(arr, device=device)


def subpixel_extent(size: int, scale_px: float, band_nm=VISIBLE_BAND_NM) -> int:
    """Side of the part of a diffraction kernel that the sub-pixel fast path computes (``size`` if none).

    The fast path applies when the longest wavelength's Airy first dark ring lies inside the centre pixel
    (``AIRY_PER_SCALE · s_red < 0.5`` px). Beyond radius ``r`` px the pattern holds the energy
    ``1 - EE ≈ 1 / (π² ν)`` at pupil frequency ``ν = r / s`` (the Airy asymptote ``2 / (π v)``, ``v =
    2πν``); straight blades carry up to twice that (their perimeter is longer than the circle's), so the
    computed part reaches ``r = 2 s_red / (π² SUBPIXEL_TAIL_ENERGY)`` pixels.
    """
    s_red = scale_px * band_nm[1] / DEFAULT_WAVELENGTH_NM
    if AIRY_PER_SCALE * s_red >= 0.5:
        return size
    r = 2.0 * s_red / (math.pi**2 * SUBPIXEL_TAIL_ENERGY)
    return min(size, 2 * int(math.ceil(r)) + 1)


def _fraunhofer_fft_side(size: int, scale_px: float) -> int:
    """The FFT side :func:`~cinelens.optics.aperture.fraunhofer_psf` uses (its own rule, for estimates)."""
    if not scale_px * MAX_OVERSAMPLE >= 2.5:  # finer than the sub-sampling: a one-pixel kernel, no FFT
        return 1
    o = max(1, math.ceil(2.5 / scale_px))
    o += 1 - o % 2
    n = min(size * o, MAX_FFT_SIZE)
    return int(max(n, min(MAX_FFT_SIZE, math.ceil(MIN_PUPIL_SAMPLES * o * scale_px / 2.0)))) + 1


def _check_pattern_fits(where: str, size: int, scale_px: float, band_nm) -> None:
    airy = AIRY_PER_SCALE * scale_px * band_nm[0] / DEFAULT_WAVELENGTH_NM
    if airy > size:
        raise BudgetError(
            where,
            f"the iris pattern's Airy radius would be {format_number(airy)} px, more than the whole "
            f"{size} px kernel; at most {size} px is supported",
        )


def check_diffraction_kernel(size: int, scale_px: float, band_nm=VISIBLE_BAND_NM) -> None:
    """Raise :class:`~cinelens.budget.BudgetError` when :func:`diffraction_kernel` should not build."""
    check_extent(f"size {size}", "the diffraction kernel", size)
    _check_pattern_fits(f"scale_px {format_number(scale_px)}", size, scale_px, band_nm)
    inner = subpixel_extent(size, scale_px, band_nm)
    nfft = _fraunhofer_fft_side(inner, scale_px * band_nm[0] / DEFAULT_WAVELENGTH_NM)
    # the pupil and its FFT (about ten float64 planes), the float64 sum of three channels and its copies
    check_memory(f"size {size}", "the diffraction kernel", 80.0 * nfft * nfft + 60.0 * size * size)


def _psf_plan(size: int, scale_px: float) -> tuple[int, int, float, int] | None:
    """``(o, n, grid, nfft)`` of :func:`~cinelens.optics.aperture.fraunhofer_psf` for this kernel.

    Its own sampling rule, restated: ``o`` sub-samples per pixel, ``n = size · o`` frequencies kept,
    a grid of ``grid = o · scale_px`` pupil units in ``nfft`` samples. ``None`` where it takes one of
    its special paths (a one-pixel kernel, a truncated centre), which are then left to it.
    """
    o = oversample_factor(scale_px)
    if o > MAX_OVERSAMPLE or size * o > MAX_FFT_SIZE:
        return None
    n = size * o
    grid = o * scale_px
    nfft = max(n, min(MAX_FFT_SIZE, int(math.ceil(MIN_PUPIL_SAMPLES * grid / 2.0))))
    nfft += 1 - nfft % 2 if n % 2 == 1 else nfft % 2
    return o, n, grid, nfft


def _pupil_support(shape: ApertureShape, spacing: float) -> int:
    """Odd side of the centred square that holds every non-zero sample of the pupil at ``spacing``.

    The pupil's coverage is zero beyond half a sample outside its boundary, whose largest radius is the
    equal-area scale (the raw shape has circumradius 1, curved blades lie inside it).
    """
    half = int(math.ceil(equal_area_scale(shape) / spacing + 0.5)) + 1
    return 2 * half + 1


class _PolarGrids:
    """The pupil's polar grid, shared by every wavelength of one kernel build.

    :func:`~cinelens.optics.aperture.pupil_mask` at spacing ``d`` is ``clamp(0.5 + (r_b(θ) - r) / d)``
    with ``r = d ρ``, ``ρ`` the distance in samples: the angle ``θ``, hence ``r_b(θ)``, and ``ρ`` do not
    depend on ``d``, so each wavelength's mask is one fused step on grids built once per side.
    """

    def __init__(self, shape: ApertureShape, device):
        self.shape = shape
        self.device = device
        self._grids: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}

    def mask(self, side: int, spacing: float) -> torch.Tensor:
        """The same samples as ``pupil_mask(shape, side, spacing)``, float32 (side, side).

        A smaller grid of the same parity is the centre of a larger one (the centre index is
        ``side // 2`` on both), so one grid, the largest asked for, serves every wavelength.
        """
        big = next((s for s in sorted(self._grids) if s >= side and (s - side) % 2 == 0), None)
        if big is None:
            c = torch.arange(side, device=self.device, dtype=torch.float64) - side // 2
            y = (-c)[:, None].expand(side, side)
            x = c[None, :].expand(side, side)
            self._grids[side] = (boundary_radius(torch.atan2(y, x), self.shape), torch.hypot(x, y))
            big = side
        rb, rho = self._grids[big]
        o = (big - side) // 2
        rb, rho = rb[o : o + side, o : o + side], rho[o : o + side, o : o + side]
        return torch.clamp(rb / spacing + 0.5 - rho, 0.0, 1.0).to(torch.float32)


def _fraunhofer_fast(grids: _PolarGrids, size: int, scale_px: float) -> torch.Tensor:
    """:func:`~cinelens.optics.aperture.fraunhofer_psf` (float64, (size, size), sums to 1), computed faster.

    The same sampled pupil and the same frequencies, so the same discrete Fourier transform: by FFT on
    the full grid (the masks from :class:`_PolarGrids`), or, where the grid is much larger than the
    pupil's support and the kept frequencies (large patterns: the grid grows with the scale to keep
    :data:`~cinelens.optics.aperture.MIN_PUPIL_SAMPLES` across the pupil), as the matrix Fourier
    transform ``E = A P Aᵀ``, ``A[k, p] = exp(-2πi k p / nfft)`` over the support's ``P`` samples and the
    ``n`` kept frequencies only (R. Soummer et al., "Fast computation of Lyot-style coronagraph
    propagation", Optics Express 15(24), 2007): ``O(n P (n + P))`` instead of ``O(nfft² log nfft)``.
    """
    plan = _psf_plan(size, scale_px)
    device = grids.device
    if plan is None:
        return fraunhofer_psf(grids.shape, size, scale_px, device=device, dtype=torch.float64)
    o, n, grid, nfft = plan
    spacing = grid / nfft
    p_side = _pupil_support(grids.shape, spacing)
    if p_side < nfft and n * p_side * (n + p_side) < 4.0 * nfft * nfft * math.log2(nfft):
        pupil = pupil_mask(grids.shape, p_side, spacing, device=device, dtype=torch.float32)
        k = torch.arange(n, device=device, dtype=torch.float64) - n // 2
        p = torch.arange(p_side, device=device, dtype=torch.float64) - p_side // 2
        a = torch.polar(
            torch.ones(n, p_side, dtype=torch.float64, device=device),
            (-2.0 * math.pi / nfft) * k[:, None] * p[None, :],
        )
        field = a @ pupil.to(torch.complex128) @ a.T
        inten = field.real**2 + field.imag**2
    else:
        field = torch.fft.fft2(grids.mask(nfft, spacing).to(torch.complex64))
        inten = torch.fft.fftshift(field.real**2 + field.imag**2).to(torch.float64)
        c0 = nfft // 2 - n // 2
        inten = inten[c0 : c0 + n, c0 : c0 + n]
    k2 = inten.reshape(size, o, size, o).sum(dim=(1, 3))
    return k2 / k2.sum()


def _build_diffraction(aperture, size: int, scale_px: float, band_nm, device, progress=None) -> np.ndarray:
    wl = band_wavelengths(band_nm)
    w = spectral_weights(wl)
    inner = subpixel_extent(size, scale_px, band_nm)
    grids = _PolarGrids(as_aperture_shape(aperture), device)
    acc = torch.zeros(3, inner, inner, dtype=torch.float64, device=device)
    for i, lam in enumerate(wl):  # one transform per wavelength (21 by default), not a per-pixel loop
        psf = _fraunhofer_fast(grids, inner, scale_px * lam / DEFAULT_WAVELENGTH_NM)
        acc += torch.as_tensor(w[i], dtype=torch.float64, device=device)[:, None, None] * psf
        if progress is not None:
            progress(i + 1, len(wl))
    acc = acc / acc.sum(dim=(1, 2), keepdim=True)
    if inner < size:
        p = (size - inner) // 2
        acc = torch.nn.functional.pad(acc, (p, p, p, p))
    return acc.to(torch.float32).cpu().numpy()


# --------------------------------------------------------------------------- star kernel


def star_order_weights(
    orders: np.ndarray, line_fraction: float, diffracted: float, falloff_orders: float = 0.0
) -> np.ndarray:
    """Energy of each diffraction order of one thin-line grating, float64, summing to 1 over all orders.

    ``w_0 = 1 - q`` (the undiffracted light) and ``w_m = q e_m / Σ_{m'≠0} e_m'`` for ``m != 0``, with
    the thin-line envelope ``e_m = sinc²(m d)`` (``d = line_fraction``, line width over period;
    ``q = diffracted``, the fraction this grating diffracts). ``Σ_m sinc²(m d) = 1/d`` over all
    integers, so the normalisation is ``1/d - 1`` in closed form. An artistic ``falloff_orders`` > 0
    multiplies the envelope by ``exp(-|m| / falloff_orders)`` (the normalisation is then summed
    numerically); the weights of all orders still sum to exactly 1.
    """
    m = np.asarray(orders, dtype=np.float64)
    d = float(line_fraction)
    if falloff_orders and falloff_orders > 0:
        mm = np.arange(1, int(min(2_000_000, 60.0 * falloff_orders + 10.0 / d)) + 1, dtype=np.float64)
        # exp(-(|m| - 1) / f): the common factor exp(-1 / f) cancels, and the first order's term
        # stays 1, so a very short falloff cannot underflow the normalisation to 0.
        norm = 2.0 * float(np.sum(np.sinc(mm * d) ** 2 * np.exp(-(mm - 1.0) / falloff_orders)))
        fade = np.exp(-np.maximum(np.abs(m) - 1.0, 0.0) / falloff_orders)
        w = diffracted * np.sinc(m * d) ** 2 * fade / norm
    else:
        w = diffracted * np.sinc(m * d) ** 2 / (1.0 / d - 1.0)
    return np.where(m == 0, 1.0 - diffracted, w)


def _splat_comb(size_fft: int, angle_rad: float, spacing_px: float, weights_fn, device) -> torch.Tensor:
    """Bilinear splat of one grating's orders along a line through the centre of a (size_fft,)² grid."""
    c = size_fft // 2
    mmax = int(math.floor((c - 1) / spacing_px)) if spacing_px > 0 else 0
    m = np.arange(-mmax, mmax + 1)
    w = weights_fn(m)
    x = c + m * spacing_px * math.cos(angle_rad)
    y = c - m * spacing_px * math.sin(angle_rad)  # display angle CCW, raster y down
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = x - x0, y - y0
    grid = torch.zeros(size_fft * size_fft, dtype=torch.float64, device=device)
    for dx, dy, ww in (
        (0, 0, (1 - fx) * (1 - fy)),
        (1, 0, fx * (1 - fy)),
        (0, 1, (1 - fx) * fy),
        (1, 1, fx * fy),
    ):
        idx = torch.as_tensor(((y0 + dy) * size_fft + (x0 + dx)).astype(np.int64), device=device)
        grid.index_add_(0, idx, torch.as_tensor(w * ww, dtype=torch.float64, device=device))
    return grid.reshape(size_fft, size_fft)


def grating_spacing_px(
    period_mm: float,
    focal_length_mm: float,
    pixel_pitch_mm: float,
    wavelength_nm: float = DEFAULT_WAVELENGTH_NM,
) -> float:
    """First-order distance of a star-filter grating on the film, pixels: ``λ F / (Λ p)``.

    Parameters
    ----------
    period_mm : float
        Line spacing ``Λ`` of the cross-screen grating, mm (e.g. 0.1 for 10 lines per mm).
    focal_length_mm : float
        Focal length ``F`` (the grating sits in front of the lens: angle ``λ/Λ`` becomes ``F λ/Λ`` on film).
    pixel_pitch_mm : float
        Pixel pitch ``p``, mm.
    wavelength_nm : float
        Wavelength, nm (550: the ``spacing_px`` of :func:`star_kernel`).
    """
    for name, v in (
        ("period_mm", period_mm),
        ("focal_length_mm", focal_length_mm),
        ("pixel_pitch_mm", pixel_pitch_mm),
        ("wavelength_nm", wavelength_nm),
    ):
        _positive(name, v)
    return wavelength_nm * 1e-6 * focal_length_mm / (period_mm * pixel_pitch_mm)


def default_star_size(length_px: float, band_nm: tuple[float, float, float] = VISIBLE_BAND_NM) -> int:
    """Odd kernel side that holds the reddest spike to 1.25 times its length."""
    reach = 1.25 * length_px * band_nm[1] / DEFAULT_WAVELENGTH_NM
    return 2 * int(math.ceil(reach)) + 1


def star_kernel(
    points: int = 6,
    *,
    rotation_deg: float = 0.0,
    length_px: float = 60.0,
    spacing_px: float = 3.0,
    strength: float = 0.1,
    falloff_px: float = 0.0,
    aperture: ApertureShape | int | None = None,
    scale_px: float = 0.5,
    size: int | None = None,
    band_nm: tuple[float, float, float] = VISIBLE_BAND_NM,
    device: torch.device | str | None = None,
    cache: KernelCache | None = KERNEL_CACHE,
) -> torch.Tensor:
    """Band-integrated RGB kernel of the light a cross-screen star filter diffracts.

    Parameters
    ----------
    points : int
        4, 6 or 8: the star has ``points`` spikes, made by ``points / 2`` crossed gratings.
    rotation_deg : float
        Direction of the first spike, degrees counter-clockwise from image right.
    length_px : float
        Spike length at 550 nm, pixels: where the grating envelope ``sinc²(m d)`` has its first zero,
        ``length = spacing / d`` (``d`` the line fraction). Red spikes reach ``780/550`` of it.
    spacing_px : float
        Distance of the first diffraction order at 550 nm, pixels: ``λ F / (Λ p)`` for a grating of period
        ``Λ`` mm on a lens of focal length ``F`` with pixel pitch ``p``. Orders are dots this far apart; the
        spectrum smears them into continuous rainbow streaks from order ~2 on.
    strength : float
        Fraction of the light the whole filter diffracts, in (0, 1]. It shapes the kernel only through the
        weak cross-terms of crossed gratings (off-spike dots, second order in ``strength``).
    falloff_px : float
        Artistic falloff: 0 (default) is the physical ``sinc²`` envelope; > 0 also fades the spikes as
        ``exp(-r / falloff_px)`` (r at 550 nm), energy kept.
    aperture : ApertureShape or int
        The iris: each order is a copy of its diffraction pattern (:func:`diffraction_kernel`).
    scale_px : float
        Iris pattern scale at 550 nm, ``2 λ n / p`` pixels (0.5 is f/8 on a 17.6 µm pixel).
    size : int, optional
        Odd kernel side, default :func:`default_star_size`.
    band_nm, device, cache
        As for :func:`diffraction_kernel`.

    Returns
    -------
    torch.Tensor, (3, size, size) float32
        Every channel sums to 1; the undiffracted order is not in it.
    """
    if int(points) not in STAR_POINTS:
        raise OptionError("points", points, "4, 6 or 8")
    length_px = _positive("length_px", length_px)
    spacing_px = _positive("spacing_px", spacing_px)
    if not spacing_px < length_px:
        raise OptionError("spacing_px", spacing_px, f"less than the spike length {length_px} px")
    strength = float(strength)
    if not (0.0 < strength <= 1.0):
        raise OptionError("strength", strength, "a fraction in (0, 1]")
    scale_px = _positive("scale_px", scale_px)
    falloff_px = float(falloff_px)
    if not (math.isfinite(falloff_px) and falloff_px >= 0):
        raise OptionError("falloff_px", falloff_px, "a number of pixels >= 0 (0: none)")
    if size is None:
        where = f"length_px {format_number(length_px)}"
        reach = 1.25 * length_px * band_nm[1] / DEFAULT_WAVELENGTH_NM
        check_extent(where, "the star kernel", 2.0 * reach + 1.0)
        size = default_star_size(length_px, band_nm)
    else:
        size = _odd("size", size)
        where = f"size {size}"
    check_star_kernel(where, size, spacing_px, scale_px, band_nm)
    params = {
        "points": int(points),
        "rotation_deg": float(rotation_deg),
        "length_px": length_px,
        "spacing_px": spacing_px,
        "strength": strength,
        "falloff_px": falloff_px,
        "aperture": _aperture_params(aperture),
        "scale_px": scale_px,
        "size": size,
        "band": list(band_nm),
    }
    key = KernelCache.key("star", params)
    arr = cache.get(key) if cache is not None else None
    if arr is None:
        with torch_threads(1, device):  # many small FFTs: one CPU thread is fastest
            arr = _build_star(params, aperture, device).cpu().numpy()
        if cache is not None:
            cache.put(key, arr)
    return shared_tensor(key, arr, device) if cache is not None else torch.as_tensor(arr, device=device)


def check_star_kernel(
    where: str, size: int, spacing_px: float, scale_px: float, band_nm=VISIBLE_BAND_NM
) -> None:
    """Raise :class:`~cinelens.budget.BudgetError` when :func:`star_kernel` cannot or should not build.

    ``where`` names the input that set ``size`` (``size`` or ``length_px``).
    """
    check_extent(where, "the star kernel", size)
    nfft = 2 * size + 1
    half = (nfft // 2 - 1) if nfft > 2 else 0
    step = spacing_px * band_nm[0] / DEFAULT_WAVELENGTH_NM  # the bluest, densest orders
    sp = f"spacing_px {format_number(spacing_px)}"
    check_count(sp, "the diffraction orders of one grating", 2.0 * math.floor(half / step) + 1.0, MAX_ORDERS)
    red = spacing_px * band_nm[1] / DEFAULT_WAVELENGTH_NM  # every wavelength needs an order in the kernel
    if red > size // 2:
        raise BudgetError(
            sp,
            f"the first diffraction order would land {format_number(red)} px out, outside the {size} px "
            f"kernel; at most {size // 2} px is supported",
        )
    _check_pattern_fits(f"scale_px {format_number(scale_px)}", size, scale_px, band_nm)
    psf_size = min(size, 2 * int(math.ceil(8.0 * scale_px * band_nm[1] / DEFAULT_WAVELENGTH_NM)) + 1)
    fft = _fraunhofer_fft_side(max(psf_size, 3), scale_px * band_nm[0] / DEFAULT_WAVELENGTH_NM)
    # per wavelength: the comb grids, their spectra and the lattice (float64 / complex128 planes of the
    # (2 size + 1)² grid), the iris pattern's FFT, the float64 sum of three channels
    check_memory(where, "the star kernel", 96.0 * nfft * nfft + 80.0 * fft * fft + 60.0 * size * size)


def _build_star(p: dict, aperture, device) -> torch.Tensor:
    size = p["size"]
    gratings = STAR_POINTS[p["points"]]
    # Per-grating diffracted fraction q: the undiffracted light is (1 - q)^J = 1 - strength.
    q = 1.0 - (1.0 - p["strength"]) ** (1.0 / gratings)
    d = p["spacing_px"] / p["length_px"]
    nfft = 2 * size + 1  # linear (not circular) convolution of the combs, then the centre crop
    c = nfft // 2
    psf_size = min(size, 2 * int(math.ceil(8.0 * p["scale_px"] * 780.0 / DEFAULT_WAVELENGTH_NM)) + 1)
    psf_size = max(psf_size, 3)
    wl = band_wavelengths(p["band"])
    w = spectral_weights(wl)
    acc = torch.zeros(3, size, size, dtype=torch.float64, device=device)
    for i, lam in enumerate(wl):  # a few FFTs per wavelength
        r = lam / DEFAULT_WAVELENGTH_NM
        spec = None
        for j in range(gratings):
            angle = math.radians(p["rotation_deg"] + 180.0 * j / gratings)
            comb = _splat_comb(
                nfft,
                angle,
                p["spacing_px"] * r,
                lambda m: star_order_weights(m, d, q, p["falloff_px"] / p["spacing_px"]),
                device,
            )
            f = torch.fft.rfft2(torch.fft.ifftshift(comb))
            spec = f if spec is None else spec * f
        lattice = torch.fft.fftshift(torch.fft.irfft2(spec, s=(nfft, nfft)))
        lattice[c, c] -= (1.0 - q) ** gratings  # remove the undiffracted order (0, ..., 0)
        psf = fraunhofer_psf(aperture, psf_size, p["scale_px"] * r, device=device, dtype=torch.float64)
        pad = torch.zeros(nfft, nfft, dtype=torch.float64, device=device)
        h = psf_size // 2
        pad[c - h : c + h + 1, c - h : c + h + 1] = psf
        k = torch.fft.fftshift(
            torch.fft.irfft2(
                torch.fft.rfft2(torch.fft.ifftshift(lattice)) * torch.fft.rfft2(torch.fft.ifftshift(pad)),
                s=(nfft, nfft),
            )
        )
        hs = size // 2
        k = k[c - hs : c + hs + 1, c - hs : c + hs + 1].clamp_min(0.0)
        k = k / k.sum()  # unit energy per wavelength (the truncated far tail is folded into the scale)
        acc += torch.as_tensor(w[i], dtype=torch.float64, device=device)[:, None, None] * k
    return (acc / acc.sum(dim=(1, 2), keepdim=True)).to(torch.float32)
