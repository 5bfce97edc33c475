"""The n-blade iris: pupil masks, the geometric circle of confusion and the Fraunhofer PSF.

The paper's aperture is a circle (P&C 1981, §3: the CoC of eq. (8) and the diffraction pattern of
eqs. (12)-(19)). A real iris is a polygon of ``n`` blades, possibly curved; this module models it so that
one aperture gives both the defocused bokeh (the geometric CoC *is* the polygon) and the in-focus
diffraction pattern (the Fraunhofer pattern of the polygon, with its blade spikes).

Conventions
-----------
* The aperture is described by :class:`ApertureShape` (``blades``, ``rotation_deg``,
  ``curvature``). ``blades == 0`` or ``curvature == 1`` is the paper's circle.
* **Equal area.** Every shape is scaled to the area of the circle of the same f-number, ``π R²`` with
  ``R = F / (2 n)``: the f-number keeps meaning the light the lens passes, so switching the iris shape
  never changes exposure. In *normalised pupil units* (used below) ``R = 1``.
* **Boundary.** The boundary is a radial function ``r(θ)``; straight blades give the polygon
  ``r_p(θ) = cos(π/n) / cos(((θ - θ0) mod 2π/n) - π/n)`` (circumradius 1, a vertex at the rotation angle
  θ0); curved blades blend it with the circle, ``r = (1 - c) r_p + c`` before the equal-area scaling
  (a documented modelling choice: it turns each straight blade into a bulging arc, and ``c = 1`` is exactly
  the circle).
* **Orientation.** Angles are counter-clockwise from image right (+x) *as the image is displayed* (raster
  +y is down, so "up" is -y). ``rotation_deg`` is the iris seen from behind the camera, looking into the
  scene. The displayed bokeh of a point **beyond** the focus plane has that orientation; a point **nearer**
  than focus is imaged through the crossed ray bundle and its bokeh is point-reflected (rotated 180°), which
  matters for odd blade counts only.

References
----------
Potmesil, M., Chakravarty, I. (1981). A lens and aperture camera model for synthetic image generation.
Goodman, J. W. (2005). Introduction to Fourier Optics, 3rd ed., §4.2-4.4 (Fraunhofer diffraction).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from cinelens.errors import LensError, OptionError

#: Straight segments per blade used to approximate curved blades as polygons (:func:`aperture_vertices`).
CURVED_SEGMENTS_PER_BLADE: int = 32

#: Smallest extent, in normalised pupil units, of the FFT grid (the pupil's diameter is 2): the sampled
#: intensity is then exact at every sample (no self-overlap of the periodic pupil).
MIN_PUPIL_GRID: float = 2.5

#: Largest FFT grid side the Fraunhofer builder uses.
MAX_FFT_SIZE: int = 4096

#: Fewest samples across the pupil's diameter in the FFT grid (large patterns get a larger grid).
MIN_PUPIL_SAMPLES: int = 64

#: Largest sub-sampling of a pixel; finer patterns (``scale_px < 2.5 / 63``) give a one-pixel kernel.
MAX_OVERSAMPLE: int = 63


@dataclass(frozen=True)
class ApertureShape:
    """The shape of the iris.

    Attributes
    ----------
    blades : int
        Number of straight iris blades; 0 means a circular aperture (the paper's).
    rotation_deg : float
        Rotation of the polygon, degrees counter-clockwise from +x.
    curvature : float
        Blade curvature in [0, 1]: 0 straight blades, 1 a circle.
    """

    blades: int = 0
    rotation_deg: float = 0.0
    curvature: float = 0.0

    def __post_init__(self) -> None:
        if self.blades != 0 and self.blades < 3:
            raise LensError(f"aperture blades: invalid value {self.blades}: expected 0 (circle) or >= 3")
        if not 0.0 <= self.curvature <= 1.0:
            raise LensError(f"aperture curvature: invalid value {self.curvature}: expected 0..1")

    @property
    def is_circular(self) -> bool:
        return self.blades == 0 or self.curvature >= 1.0


def as_aperture_shape(aperture: ApertureShape | int | None) -> ApertureShape:
    """``aperture`` as an :class:`ApertureShape`: None the round pupil, an int that many straight blades."""
    if aperture is None:
        return ApertureShape()
    if isinstance(aperture, ApertureShape):
        return aperture
    return ApertureShape(blades=int(aperture))


def polygon_radius(theta, blades: int, rotation_deg: float = 0.0):
    """Radial function of the regular ``blades``-gon of circumradius 1 with a vertex at ``rotation_deg``.

    Parameters
    ----------
    theta : torch.Tensor or numpy.ndarray
        Polar angles, radians (counter-clockwise from +x, display orientation).
    blades : int
        Number of sides (>= 3).
    rotation_deg : float
        Angle of the first vertex, degrees.

    Returns
    -------
    Same type as ``theta``: the distance from the centre to the boundary along each angle.
    """
    n = int(blades)
    sector = 2.0 * math.pi / n
    t0 = math.radians(rotation_deg)
    if isinstance(theta, torch.Tensor):
        phi = torch.remainder(theta - t0, sector) - sector / 2
        return math.cos(math.pi / n) / torch.cos(phi)
    phi = np.remainder(np.asarray(theta) - t0, sector) - sector / 2
    return math.cos(math.pi / n) / np.cos(phi)


def _raw_radius(theta, shape: ApertureShape):
    if shape.blades == 0:
        return torch.ones_like(theta) if isinstance(theta, torch.Tensor) else np.ones_like(theta)
    rp = polygon_radius(theta, shape.blades, shape.rotation_deg)
    c = float(shape.curvature)
    return (1.0 - c) * rp + c


def equal_area_scale(aperture: ApertureShape | int | None) -> float:
    """Factor that scales the raw shape (circumradius 1) to the area ``π`` of the unit circle.

    For straight blades the raw area is the polygon's, ``n/2 · sin(2π/n)``; for curved blades
    ``½ ∮ r(θ)² dθ`` is integrated numerically (the midpoint rule on 4096 samples per blade is exact to
    far below float precision for these smooth periodic pieces).
    """
    shape = as_aperture_shape(aperture)
    if shape.is_circular:
        return 1.0
    n = shape.blades
    if shape.curvature == 0.0:
        area = 0.5 * n * math.sin(2.0 * math.pi / n)
    else:
        m = 4096 * n
        th = (np.arange(m) + 0.5) * (2.0 * math.pi / m)
        area = 0.5 * float(np.sum(_raw_radius(th, shape) ** 2)) * (2.0 * math.pi / m)
    return math.sqrt(math.pi / area)


def boundary_radius(theta, aperture: ApertureShape | int | None):
    """Distance from the pupil centre to the iris edge along ``theta``, normalised pupil units.

    The shape has the area of the unit circle (see the module notes). Works on numpy arrays and torch
    tensors (any device).
    """
    shape = as_aperture_shape(aperture)
    return _raw_radius(theta, shape) * equal_area_scale(shape)


def aperture_vertices(aperture: ApertureShape | int | None, *, circle_segments: int = 512) -> np.ndarray:
    """The iris outline as a counter-clockwise polygon, float64 ``(V, 2)``, pupil units (x right, y up).

    Straight blades give the exact ``n`` vertices; curved blades and the circle are polygonised
    (:data:`CURVED_SEGMENTS_PER_BLADE` segments per blade, ``circle_segments`` for the circle). The
    polygonised outline is scaled to the equal area exactly (so its area is ``π``).
    """
    shape = as_aperture_shape(aperture)
    if shape.is_circular:
        th = np.arange(circle_segments) * (2.0 * math.pi / circle_segments)
        r = np.ones_like(th)
    elif shape.curvature == 0.0:
        th = math.radians(shape.rotation_deg) + np.arange(shape.blades) * (2.0 * math.pi / shape.blades)
        r = np.ones_like(th)
    else:
        m = shape.blades * CURVED_SEGMENTS_PER_BLADE
        th = math.radians(shape.rotation_deg) + np.arange(m) * (2.0 * math.pi / m)
        r = _raw_radius(th, shape)
    v = np.stack([r * np.cos(th), r * np.sin(th)], axis=1)
    x, y = v[:, 0], v[:, 1]
    area = 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    return v * math.sqrt(math.pi / area)


def pupil_mask(
    aperture: ApertureShape | int | None,
    size: int,
    spacing: float,
    *,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Anti-aliased pupil transmission on a square grid.

    Parameters
    ----------
    aperture : ApertureShape or int
        The iris (an int is a blade count with straight blades, no rotation).
    size : int
        Grid side, samples. The pupil centre sits at index ``size // 2`` on both axes.
    spacing : float
        Sample spacing, normalised pupil units (the equal-area radius is 1).
    device, dtype
        Where and how to build it.

    Returns
    -------
    torch.Tensor, (size, size)
        Coverage in [0, 1]: 1 inside, 0 outside, a one-sample linear ramp across the edge (the radial
        distance to the boundary divided by the spacing) so the edge carries no staircase. Row index is
        image ``-y`` (raster order), column index ``+x``.
    """
    shape = as_aperture_shape(aperture)
    c = torch.arange(size, device=device, dtype=torch.float64) - size // 2
    y = (-c * spacing)[:, None].expand(size, size)
    x = (c * spacing)[None, :].expand(size, size)
    r = torch.hypot(x, y)
    rb = boundary_radius(torch.atan2(y, x), shape)
    cov = torch.clamp(0.5 + (rb - r) / spacing, 0.0, 1.0)
    return cov.to(dtype)


# --------------------------------------------------------------------------- geometric CoC (bokeh)


def coc_kernel(
    aperture: ApertureShape | int | None,
    radius_px: float,
    *,
    size: int | None = None,
    offset: tuple[float, float] = (0.0, 0.0),
    near: bool = False,
    supersample: int = 4,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """The geometric circle of confusion of the iris, integrated over pixel squares (P&C eq. (21)).

    The polygon of equal area to the disk of radius ``radius_px`` (eq. (8)'s CoC radius in pixels),
    oriented as the module notes say, centred at ``offset`` (fractions of a pixel, +x right, +y down: the
    sample's position inside its pixel relative to the pixel centre).

    Parameters
    ----------
    radius_px : float
        Equal-area radius of the CoC, pixels (>= 0). Below 1/8 pixel the kernel is a single pixel.
    size : int, optional
        Odd kernel side, pixels; default the smallest odd side that holds the polygon.
    offset : (float, float)
        Sub-pixel position (dx, dy) of the point, pixels, raster axes.
    near : bool
        The point is nearer than the focus plane: the bokeh is point-reflected.
    supersample : int
        Sub-samples per pixel side; each sub-sample also carries a linear edge ramp.

    Returns
    -------
    torch.Tensor, (size, size)
        Non-negative, sums to 1. Index ``(size // 2, size // 2)`` is the point's own pixel.
    """
    if not (math.isfinite(radius_px) and radius_px >= 0):
        raise OptionError("radius_px", radius_px, "a finite number >= 0")
    shape = as_aperture_shape(aperture)
    rmax = radius_px * (equal_area_scale(shape) if not shape.is_circular else 1.0)
    if size is None:
        half = int(math.ceil(rmax + max(abs(offset[0]), abs(offset[1])) + 0.75))
        size = 2 * half + 1
    if size % 2 != 1:
        raise OptionError("size", size, "an odd number of pixels")
    if radius_px < 0.125:
        k = torch.zeros(size, size, device=device, dtype=dtype)
        k[size // 2, size // 2] = 1.0
        return k
    s = int(supersample)
    n = size * s
    sub = (torch.arange(n, device=device, dtype=torch.float64) + 0.5) / s - size / 2  # pixel units, centre 0
    x = (sub - offset[0])[None, :].expand(n, n)
    y = -(sub - offset[1])[:, None].expand(n, n)  # display y up
    if near:
        x, y = -x, -y
    r = torch.hypot(x, y) / radius_px
    rb = boundary_radius(torch.atan2(y, x), shape)
    cov = torch.clamp(0.5 + (rb - r) * radius_px * s, 0.0, 1.0)
    k = cov.reshape(size, s, size, s).sum(dim=(1, 3))
    return (k / k.sum()).to(dtype)


# --------------------------------------------------------------------------- Fraunhofer PSF


def pattern_scale_px(wavelength_nm: float, f_number: float, pixel_pitch_mm: float) -> float:
    """Pixels per unit of normalised spatial frequency: ``s = 2 λ n / p``.

    Fraunhofer: the film position of pupil frequency ``ν`` (cycles per pupil radius) is
    ``x = ν λ F / R = 2 ν λ n`` (mm), so in pixels ``x_px = s ν``. The Airy first dark ring is at
    ``ν = 0.6098`` (x = 1.22 λ n: P&C eq. (12)'s first zero).
    """
    return 2.0 * wavelength_nm * 1e-6 * f_number / pixel_pitch_mm


def oversample_factor(scale_px: float) -> int:
    """The odd count of sub-samples per pixel side for a shape drawn at ``scale_px`` px per unit: enough for
    :data:`MIN_PUPIL_GRID` sub-samples per unit, ``MAX_OVERSAMPLE + 2`` where no count up to
    :data:`MAX_OVERSAMPLE` is."""
    if not scale_px * MAX_OVERSAMPLE >= MIN_PUPIL_GRID:  # finer than any sub-sampling (no 1/scale: it
        return MAX_OVERSAMPLE + 2  # overflows for a denormal scale)
    o = max(1, math.ceil(MIN_PUPIL_GRID / scale_px))
    return o if o % 2 == 1 else o + 1


def fraunhofer_psf(
    aperture: ApertureShape | int | None,
    size: int,
    scale_px: float,
    *,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """In-focus diffraction pattern of the iris, ``|FFT(pupil)|²``, integrated over pixel squares.

    Parameters
    ----------
    aperture : ApertureShape or int
    size : int
        Odd kernel side, pixels.
    scale_px : float
        Pixels per unit of normalised pupil frequency, :func:`pattern_scale_px` (``2 λ n / p``); it grows
        with the wavelength, so red patterns are larger than blue ones.
    device, dtype

    Returns
    -------
    torch.Tensor, (size, size)
        Sums to 1 (energy of the pattern inside the kernel; the tail outside is folded back in by the
        FFT's periodicity, so nothing is lost). Centre ``(size // 2, size // 2)``.

    Notes
    -----
    Sub-pixel sampling: each pixel is split into ``o × o`` samples (``o`` odd, the smallest with
    ``o · scale_px >= 2.5``), the FFT grid has ``N = size · o`` samples and spans ``L = o · scale_px``
    pupil units, so one frequency step is one sub-sample. The pupil (diameter 2) fits the grid without
    overlapping its periodic copies, so every sample of the intensity is exact for the sampled pupil; the
    ``o × o`` sums are the pixel integrals of eq. (21) by the midpoint rule.
    """
    if size % 2 != 1 or size < 1:
        raise OptionError("size", size, "an odd number of pixels >= 1")
    if not (math.isfinite(scale_px) and scale_px > 0):
        raise OptionError("scale_px", scale_px, "a finite number > 0")
    o = oversample_factor(scale_px)
    if o > MAX_OVERSAMPLE:
        # The whole pattern is finer than 1/25 px: all but ~0.2 scale_px of its energy (the blade spikes'
        # 1/ν tail beyond one pixel) lies in the centre pixel.
        k = torch.zeros(size, size, device=device, dtype=dtype)
        k[size // 2, size // 2] = 1.0
        return k
    inner = size
    if size * o > MAX_FFT_SIZE:
        # A pattern far finer than a pixel: compute the central part that the FFT size allows; the tail
        # beyond it (energy ~ 1/radius for straight blades, ~ 1/radius² for a circle) is folded back in
        # by the periodic FFT and the normalisation.
        inner = max(1, (MAX_FFT_SIZE // o) - (1 - (MAX_FFT_SIZE // o) % 2))
        if MAX_FFT_SIZE // o < 1:
            k = torch.zeros(size, size, device=device, dtype=dtype)
            k[size // 2, size // 2] = 1.0
            return k
    n = inner * o
    grid = o * scale_px  # the FFT grid's extent in pupil units (one frequency step = one sub-sample)
    # At least MIN_PUPIL_SAMPLES samples across the pupil's diameter: a larger grid at the same extent,
    # whose central n x n frequencies are kept (the tail beyond them is then not folded back in).
    nfft = max(n, min(MAX_FFT_SIZE, int(math.ceil(MIN_PUPIL_SAMPLES * grid / 2.0))))
    nfft += 1 - nfft % 2 if n % 2 == 1 else nfft % 2
    pupil = pupil_mask(aperture, nfft, grid / nfft, device=device, dtype=torch.float32)
    field = torch.fft.fft2(pupil.to(torch.complex64))
    inten = torch.fft.fftshift(field.real**2 + field.imag**2).to(torch.float64)
    c0 = nfft // 2 - n // 2
    inten = inten[c0 : c0 + n, c0 : c0 + n]
    k = inten.reshape(inner, o, inner, o).sum(dim=(1, 3))
    k = k / k.sum()
    if inner < size:
        pad = (size - inner) // 2
        k = torch.nn.functional.pad(k, (pad, pad, pad, pad))
    return k.to(dtype)


def spike_angles_deg(aperture: ApertureShape | int | None) -> np.ndarray:
    """Directions of the diffraction spikes of straight blades, degrees in [0, 360), sorted.

    Each straight edge throws a spike along its normal, both ways: ``n`` distinct directions for even
    ``n`` (opposite edges are parallel, their spikes coincide), ``2n`` for odd ``n``. Empty for a circle.
    """
    shape = as_aperture_shape(aperture)
    if shape.is_circular:
        return np.zeros(0)
    n = shape.blades
    normals = shape.rotation_deg + 180.0 / n + np.arange(n) * 360.0 / n
    both = np.concatenate([normals, normals + 180.0]) % 360.0
    return np.unique(np.round(both, 9))
