"""Lens distortion (Brown–Conrady), its inverse, ST-map export and natural (cos⁴) vignetting.

P&C 1981 §5 lists "lens distortions" among the effects the model makes possible; this module is the
geometric half: the image a distorting lens records, or the undistorted image recovered from it.

Model (Brown 1966; Conrady 1919; the OpenCV convention, so calibrated coefficients paste in unchanged).
Normalised image coordinates ``x = (px - cx) / f``, ``y = (py - cy) / f`` (raster axes: +x right, +y down;
pixel centres at ``j + 0.5``), ``r² = x² + y²``:

    x_d = x (1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2 x²)
    y_d = y (1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2 y²) + 2 p2 x y

``f`` is the focal length in pixels when known (``F / pixel pitch``); by default it is half the image
diagonal, so ``r = 1`` at the corners. ``k1 < 0`` is barrel distortion, ``k1 > 0`` pincushion.

* :func:`undistort_image` — output at undistorted ``x`` samples the input at ``D(x)``.
* :func:`distort_image` — output at distorted ``x_d`` samples the input at ``D⁻¹(x_d)``, found by Newton's
  method on the analytic Jacobian (float64, converged to 1e-10; points where the model folds over have no
  preimage and come out black).

Filtering: bicubic (Keys, a = -0.75, torch ``grid_sample``; each sample clamped to the range of
the 2 x 2 pixels around it, so HDR edges do not ring) or bilinear, with supersampling where the map
minifies: ``supersample="auto"`` takes the largest local compression of the map (the largest singular
value of its Jacobian, in source pixels per output pixel); above 1.25 it rounds it up (2 to 4) and averages
that many samples per output pixel side (up to 1.25 the bicubic filter alone is kept: mild distortion).
Pixel values are radiance: a uniform image stays uniform (the energy rule of a geometric warp), while total
flux changes with the area the map covers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from cinelens.errors import InputError, OptionError
from cinelens.filters.convolve import check_image

FILTERS: tuple[str, ...] = ("bicubic", "bilinear", "nearest")


@dataclass(frozen=True)
class BrownConrady:
    """Radial (k1, k2, k3) and tangential (p1, p2) distortion coefficients (OpenCV order and signs)."""

    k1: float = 0.0
    k2: float = 0.0
    k3: float = 0.0
    p1: float = 0.0
    p2: float = 0.0

    def __post_init__(self) -> None:
        for name in ("k1", "k2", "k3", "p1", "p2"):
            v = getattr(self, name)
            if not math.isfinite(float(v)):
                raise OptionError(name, v, "a finite number")

    @classmethod
    def from_sequence(cls, values, option: str = "distortion") -> BrownConrady:
        """From up to five numbers ``k1, k2, k3, p1, p2`` (missing ones are 0)."""
        vals = [float(v) for v in values]
        if not 1 <= len(vals) <= 5:
            raise OptionError(option, values, "1 to 5 numbers: k1[,k2[,k3[,p1[,p2]]]]")
        return cls(*vals)

    @property
    def is_identity(self) -> bool:
        return self.k1 == self.k2 == self.k3 == self.p1 == self.p2 == 0.0

    def as_tuple(self) -> tuple[float, float, float, float, float]:
        return (self.k1, self.k2, self.k3, self.p1, self.p2)

    def distort(self, x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(x_d, y_d) = D(x, y)`` in normalised coordinates (Brown–Conrady, module notes)."""
        r2 = x * x + y * y
        radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
        xd = x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x)
        yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y
        return xd, yd

    def jacobian(self, x: torch.Tensor, y: torch.Tensor):
        """Partial derivatives ``(∂xd/∂x, ∂xd/∂y, ∂yd/∂x, ∂yd/∂y)`` of :meth:`distort`."""
        r2 = x * x + y * y
        radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
        dr = self.k1 + r2 * (2.0 * self.k2 + 3.0 * self.k3 * r2)  # d radial / d r²
        a = radial + 2.0 * x * x * dr + 2.0 * self.p1 * y + 6.0 * self.p2 * x
        b = 2.0 * x * y * dr + 2.0 * self.p1 * x + 2.0 * self.p2 * y
        c = 2.0 * x * y * dr + 2.0 * self.p1 * x + 2.0 * self.p2 * y
        d = radial + 2.0 * y * y * dr + 6.0 * self.p1 * y + 2.0 * self.p2 * x
        return a, b, c, d

    def undistort(self, xd: torch.Tensor, yd: torch.Tensor, *, iterations: int = 30, tol: float = 1e-10):
        """``(x, y) = D⁻¹(x_d, y_d)`` by Newton's method; NaN where it does not converge (no preimage)."""
        x, y = xd.clone(), yd.clone()
        for it in range(iterations):  # vectorised over all points; stops once every point has converged
            if it % 4 == 3:
                fx, fy = self.distort(x, y)
                if float(torch.nan_to_num((fx - xd).abs() + (fy - yd).abs(), nan=0.0).max()) < tol:
                    break
            fx, fy = self.distort(x, y)
            rx, ry = fx - xd, fy - yd
            a, b, c, d = self.jacobian(x, y)
            det = a * d - b * c
            det = torch.where(det.abs() < 1e-12, torch.full_like(det, 1e-12), det)
            x = x - (d * rx - b * ry) / det
            y = y - (a * ry - c * rx) / det
        fx, fy = self.distort(x, y)
        a, b, c, d = self.jacobian(x, y)
        bad = (
            (torch.hypot(fx - xd, fy - yd) > tol * 1e3)
            | ~torch.isfinite(x)
            | ~torch.isfinite(y)
            | (a * d - b * c <= 0)
            | (a + d <= 0)  # both eigenvalues > 0: the lens's own branch, not a root past its fold
        )
        nan = torch.full_like(x, math.nan)
        return torch.where(bad, nan, x), torch.where(bad, nan, y)


def _frame(height: int, width: int, focal_px: float | None, centre_px: tuple[float, float] | None):
    f = 0.5 * math.hypot(width, height) if focal_px is None else float(focal_px)
    if not (math.isfinite(f) and f > 0):
        raise OptionError("focal_px", focal_px, "a number of pixels > 0")
    cx, cy = (width / 2.0, height / 2.0) if centre_px is None else (float(centre_px[0]), float(centre_px[1]))
    return f, cx, cy


_MAP_CACHE: dict[tuple, torch.Tensor] = {}


#: Largest spacing, in output samples, of the grid on which the exact map is evaluated before upsampling
#: (small images use a finer grid: the map's curvature in pixels grows as the image shrinks).
MAP_GRID_STEP: int = 8


def _grid_step(height: int, width: int) -> int:
    return int(max(1, min(MAP_GRID_STEP, min(height, width) // 128)))


def _exact_map(
    px: torch.Tensor, py: torch.Tensor, model: BrownConrady, direction: str, f: float, cx: float, cy: float
) -> torch.Tensor:
    y, x = torch.meshgrid((py - cy) / f, (px - cx) / f, indexing="ij")
    if direction == "undistort":
        sx, sy = model.distort(x, y)
    else:
        sx, sy = model.undistort(x, y)
    return torch.stack([sx * f + cx, sy * f + cy], dim=-1)


def source_map(
    height: int,
    width: int,
    model: BrownConrady,
    direction: str = "distort",
    *,
    focal_px: float | None = None,
    centre_px: tuple[float, float] | None = None,
    supersample: int = 1,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Where each output sample reads the input, raster pixels (continuous; NaN: nowhere).

    Parameters
    ----------
    height, width : int
        Image size, pixels (input and output alike).
    model : BrownConrady
    direction : {"distort", "undistort"}
        ``distort``: output is what the distorting lens records (reads at ``D⁻¹``); ``undistort``: output is
        the corrected image (reads at ``D``).
    focal_px, centre_px
        Normalisation (module notes): focal length in pixels (default half the diagonal), principal point
        ``(cx, cy)`` in raster pixels (default the image centre).
    supersample : int
        Samples per output pixel side (their centres at ``(j + (s' + 0.5) / s)``).

    Returns
    -------
    torch.Tensor, (height · s, width · s, 2) float64: ``[..., 0]`` source x, ``[..., 1]`` source y.

    Notes
    -----
    The map is smooth (a polynomial, or its inverse), so it is evaluated exactly (Newton for ``D⁻¹``) on a
    grid every :data:`MAP_GRID_STEP` samples and upsampled bilinearly; the tests check it against the exact
    map at every sample (their reference twin) to ~1e-3 px. Maps are cached by their
    parameters, so a sequence pays once.
    """
    if direction not in ("distort", "undistort"):
        raise OptionError("direction", direction, "distort or undistort")
    f, cx, cy = _frame(height, width, focal_px, centre_px)
    s = int(supersample)
    key = (height, width, model.as_tuple(), direction, f, cx, cy, s, str(device))
    hit = _MAP_CACHE.get(key)
    if hit is not None:
        return hit
    q = _grid_step(height * s, width * s)
    nh, nw = height * s, width * s
    gh, gw = -(-(nh - 1) // q) + 1, -(-(nw - 1) // q) + 1  # coarse points at sample indices 0, q, 2q, ...
    px = (torch.arange(gw, device=device, dtype=torch.float64) * q + 0.5) / s
    py = (torch.arange(gh, device=device, dtype=torch.float64) * q + 0.5) / s
    coarse = _exact_map(px, py, model, direction, f, cx, cy).permute(2, 0, 1)[None]
    # Bilinear, not bicubic: torch's cubic (a = -0.75) does not reproduce linear ramps; bilinear's error is
    # q² |map''| / 8, about 0.01 px for q = 8 on any realistic lens.
    fine = F.interpolate(
        coarse, size=((gh - 1) * q + 1, (gw - 1) * q + 1), mode="bilinear", align_corners=True
    )
    out = fine[0, :, :nh, :nw].permute(1, 2, 0).contiguous()
    if len(_MAP_CACHE) >= 8:
        _MAP_CACHE.pop(next(iter(_MAP_CACHE)))
    _MAP_CACHE[key] = out
    return out


def map_compression(src: torch.Tensor, step: int = 1, *, quantile: bool = True) -> float:
    """Largest singular value of the map's Jacobian (source pixels per output sample), over the frame.

    ``step`` > 1 estimates it from every ``step``-th sample (finite differences over ``step`` samples);
    ``quantile`` takes the 99th percentile over the frame instead of the maximum.
    """
    src = src[::step, ::step]
    dx = (src[:, 1:, :] - src[:, :-1, :]) / step
    dy = (src[1:, :, :] - src[:-1, :, :]) / step
    a, c = dx[:-1, :, 0], dx[:-1, :, 1]
    b, d = dy[:, :-1, 0], dy[:, :-1, 1]
    # singular values of [[a, b], [c, d]]
    s1 = a * a + b * b + c * c + d * d
    s2 = torch.sqrt(torch.clamp((a * a + c * c - b * b - d * d) ** 2 + 4 * (a * b + c * d) ** 2, min=0.0))
    smax = torch.sqrt(0.5 * (s1 + s2))
    smax = smax[torch.isfinite(smax)]
    if not smax.numel():
        return 1.0
    # The 99th percentile, not the maximum: next to a fold of the model (no preimage) the Jacobian diverges
    # on a handful of samples that come out black anyway.
    return float(torch.quantile(smax.flatten()[:16_000_000], 0.99)) if quantile else float(smax.max())


def remap(
    image: torch.Tensor,
    src_px: torch.Tensor,
    *,
    filter: str = "bicubic",
    supersample: int = 1,
) -> torch.Tensor:
    """Sample ``image`` at source positions and average ``supersample²`` samples per output pixel.

    Parameters
    ----------
    image : torch.Tensor, (B, C, H, W)
    src_px : torch.Tensor, (H' · s, W' · s, 2)
        Source raster positions (x, y) in pixels; NaN or outside the frame reads black.
    filter : {"bicubic", "bilinear", "nearest"}
    supersample : int
        ``s``: the output is (B, C, H', W').
    """
    check_image(image)
    if filter not in FILTERS:
        raise OptionError("filter", filter, "one of " + ", ".join(FILTERS))
    _, _, h, w = image.shape
    s = int(supersample)
    src = src_px.to(image.device)
    gx = src[..., 0] * (2.0 / w) - 1.0  # align_corners=False: pixel centres at (j + 0.5)
    gy = src[..., 1] * (2.0 / h) - 1.0
    grid = torch.stack([gx, gy], dim=-1)
    grid = torch.nan_to_num(grid, nan=-10.0).to(image.dtype)[None].expand(image.shape[0], -1, -1, -1)
    out = F.grid_sample(image, grid, mode=filter, padding_mode="zeros", align_corners=False)
    if filter == "bicubic":
        out = _clamp_to_neighbourhood(out, image, grid)
    if s > 1:
        out = F.avg_pool2d(out, s)
    return out


def _clamp_to_neighbourhood(out: torch.Tensor, image: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
    """Clamp bicubic samples to the range of the 2 x 2 pixels around each source position.

    The Keys cubic has negative lobes: across an HDR edge (a 1000-unit lamp beside black) it
    undershoots below zero and overshoots above the highlight, and the rings survive into the
    frame as dark halos. Each sample is clamped between the smallest and the largest of the four
    pixels bilinear interpolation would use (the anti-ringing of production resamplers), so the
    output never leaves the input's local range (>= 0 for a non-negative image); where the image
    is smooth the bounds are slack and the cubic is unchanged.

    Shapes: ``out`` (B, C, H', W'), ``image`` (B, C, H, W), ``grid`` (B, H', W', 2).
    """
    b, c, h, w = image.shape
    # min / max over every 2 x 2 block of the image padded with the black it reads as outside the
    # frame: block (i, j) covers pixels (i - 1 .. i, j - 1 .. j)
    p = F.pad(image, (1, 1, 1, 1))
    tl, tr, bl, br = p[..., :-1, :-1], p[..., :-1, 1:], p[..., 1:, :-1], p[..., 1:, 1:]
    lo = torch.minimum(torch.minimum(tl, tr), torch.minimum(bl, br)).contiguous()
    hi = torch.maximum(torch.maximum(tl, tr), torch.maximum(bl, br)).contiguous()
    # the block of the four pixels bilinear interpolation reads at each source position (x, y) px
    bj = torch.floor((grid[..., 0] + 1.0) * (w / 2.0) - 0.5).clamp_(-1, w - 1).add_(1)
    bi = torch.floor((grid[..., 1] + 1.0) * (h / 2.0) - 0.5).clamp_(-1, h - 1).add_(1)
    index = (bi.mul_(w + 1).add_(bj)).long().reshape(b, 1, -1).expand(-1, c, -1)
    shape = (b, c, *grid.shape[1:3])
    lo = lo.reshape(b, c, -1).gather(2, index).reshape(shape)
    hi = hi.reshape(b, c, -1).gather(2, index).reshape(shape)
    return torch.maximum(torch.minimum(out, hi, out=hi), lo, out=lo)


#: ``supersample="auto"`` leaves minification up to this factor to the bicubic filter alone.
AUTO_SUPERSAMPLE_ABOVE: float = 1.25


def _supersample(option, src1: torch.Tensor) -> int:
    if option == "auto":
        c = map_compression(src1, max(1, _grid_step(*src1.shape[:2]) // 2))
        return 1 if c <= AUTO_SUPERSAMPLE_ABOVE else int(min(4, math.ceil(c - 1e-6)))
    s = int(option)
    if not 1 <= s <= 8:
        raise OptionError("supersample", option, "auto or 1 to 8")
    return s


def warp_image(
    image: torch.Tensor,
    model: BrownConrady,
    direction: str,
    *,
    focal_px: float | None = None,
    centre_px: tuple[float, float] | None = None,
    filter: str = "bicubic",
    supersample: int | str = "auto",
) -> torch.Tensor:
    """Distort (``direction="distort"``) or undistort an image; see the module notes.

    Shape: (B, C, H, W) in and out (same size).
    """
    check_image(image)
    _, _, h, w = image.shape
    if model.is_identity:
        return image.clone()
    src1 = source_map(h, w, model, direction, focal_px=focal_px, centre_px=centre_px, device=image.device)
    s = _supersample(supersample, src1)
    src = (
        src1
        if s == 1
        else source_map(
            h, w, model, direction, focal_px=focal_px, centre_px=centre_px, supersample=s, device=image.device
        )
    )
    return remap(image, src, filter=filter, supersample=s)


def distort_image(image: torch.Tensor, model: BrownConrady, **kw) -> torch.Tensor:
    """The image a lens with distortion ``model`` records of the ideal (pinhole) ``image``."""
    return warp_image(image, model, "distort", **kw)


def undistort_image(image: torch.Tensor, model: BrownConrady, **kw) -> torch.Tensor:
    """Remove the distortion ``model`` from an image recorded through it."""
    return warp_image(image, model, "undistort", **kw)


def st_map(
    height: int,
    width: int,
    model: BrownConrady,
    direction: str = "distort",
    *,
    focal_px: float | None = None,
    centre_px: tuple[float, float] | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """ST (UV) map of the warp for compositors: where each output pixel reads its input, normalised.

    Returns
    -------
    torch.Tensor, (height, width, 2) float32
        ``u = x_src / width``, ``v = 1 - y_src / height`` (Nuke's STMap convention: origin at the bottom-left
        corner, the identity map has ``u = (j + 0.5) / W``, ``v = 1 - (i + 0.5) / H``). NaN where the warp
        has no source (the caller decides what to store).
    """
    src = source_map(height, width, model, direction, focal_px=focal_px, centre_px=centre_px, device=device)
    return torch.stack([src[..., 0] / width, 1.0 - src[..., 1] / height], dim=-1).to(torch.float32)


def apply_st_map(image: torch.Tensor, st: torch.Tensor, *, filter: str = "bicubic") -> torch.Tensor:
    """Warp ``image`` (B, C, H, W) by an ST map (H', W', 2) as :func:`st_map` writes it (Nuke's STMap)."""
    check_image(image)
    if st.ndim != 3 or st.shape[-1] < 2:
        raise InputError(f"ST map: expected (H, W, 2) u, v channels, got {tuple(st.shape)}")
    _, _, h, w = image.shape
    st = st.to(device=image.device, dtype=torch.float64)
    src = torch.stack([st[..., 0] * w, (1.0 - st[..., 1]) * h], dim=-1)
    return remap(image, src, filter=filter)


def cos4_factor(
    height: int,
    width: int,
    *,
    focal_length_mm: float,
    filmback_width_mm: float,
    image_distance_mm: float | None = None,
    centre_px: tuple[float, float] | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Natural vignetting ``cos⁴ θ`` per pixel, (H, W) float32.

    ``θ`` is the angle at the exit pupil between the axis and the ray to the pixel centre:
    ``cos² θ = d² / (d² + r²)`` with ``r`` the pixel's distance from the principal point on the film (mm,
    square pixels of pitch ``filmback_width_mm / width``) and ``d`` the film distance (the focal length by
    default, as in the fixed-fov film convention; pass the focused image distance for eq. (1)'s film).
    """
    for name, v in (("focal_length_mm", focal_length_mm), ("filmback_width_mm", filmback_width_mm)):
        if not (math.isfinite(float(v)) and float(v) > 0):
            raise OptionError(name, v, "a number of mm > 0")
    d = float(focal_length_mm if image_distance_mm is None else image_distance_mm)
    if not (math.isfinite(d) and d > 0):
        raise OptionError("image_distance_mm", image_distance_mm, "a number of mm > 0")
    pitch = float(filmback_width_mm) / width
    cx, cy = (width / 2.0, height / 2.0) if centre_px is None else centre_px
    px = torch.arange(width, device=device, dtype=torch.float64) + 0.5 - cx
    py = torch.arange(height, device=device, dtype=torch.float64) + 0.5 - cy
    r2 = (py[:, None] ** 2 + px[None, :] ** 2) * pitch**2
    cos2 = d * d / (d * d + r2)
    return (cos2 * cos2).to(torch.float32)


def vignette(
    image: torch.Tensor,
    *,
    focal_length_mm: float,
    filmback_width_mm: float,
    image_distance_mm: float | None = None,
    centre_px: tuple[float, float] | None = None,
) -> torch.Tensor:
    """Multiply the image by its natural (cos⁴) vignetting, :func:`cos4_factor`. Shape (B, C, H, W)."""
    check_image(image)
    _, _, h, w = image.shape
    k = cos4_factor(
        h,
        w,
        focal_length_mm=focal_length_mm,
        filmback_width_mm=filmback_width_mm,
        image_distance_mm=image_distance_mm,
        centre_px=centre_px,
        device=image.device,
    )
    return image * k.to(image.dtype)


class LensDistortion(torch.nn.Module):
    """Module twin of :func:`warp_image`: ``LensDistortion(BrownConrady(-0.05))(image)`` distorts."""

    def __init__(self, model: BrownConrady, direction: str = "distort", **kwargs):
        super().__init__()
        if direction not in ("distort", "undistort"):
            raise OptionError("direction", direction, "distort or undistort")
        self.model, self.direction, self.kwargs = model, direction, kwargs

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return warp_image(image, self.model, self.direction, **self.kwargs)
