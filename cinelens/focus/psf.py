"""PSF lookup tables: point-spread functions integrated over pixel squares (P&C 1981, §3.2).

For each depth of a bank, and each sub-pixel offset of a point sample, a table holds the energy
the sample's PSF puts into each pixel around it — the integral of eq. (21), not a sample at the
pixel centre (the Lommel rings of eq. (13) are much finer than a pixel at the paper's own
settings). Tables are normalised to sum to 1; the paper's 1/z^2 attenuation (eq. (20)) is kept
out of them (:meth:`PsfBank.attenuation`).

Models (``PSF_MODELS``): ``"lommel"`` (the paper's diffraction pattern, default), ``"disk"``
(uniform geometric CoC with an exactly anti-aliased edge), ``"gaussian"`` (same second moment as
the disk). New models (an n-blade aperture) register through :func:`register_psf_model`.

How the Lommel tables are integrated (see docs/psf.md): a radial PSF f(r) puts into a pixel
``∫ f(r) dA_pix(r)``, where ``A_pix(r)`` is the area of the pixel inside the disk of radius r about
the sample — a smooth function of r with a closed form. On annuli ``[r_m, r_m+1]`` we take the
energy of each annulus exactly (1-D quadrature that resolves every ring) and share it among the
pixels in proportion to the area of the annulus each one covers. That is exact for the energy of
every annulus and converges as the annuli are refined (``radial_step_px``); the cost does not
depend on how fine the rings are.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from cinelens.camera import Filmback, Lens
from cinelens.errors import InputError, OptionError, check_choice
from cinelens.optics.diffraction import AIRY_FIRST_ZERO
from cinelens.optics.spectrum import DEFAULT_WAVELENGTH_NM
from cinelens.optics.thin_lens import DEFAULT_FILM, FILMS, Film

#: Bump when the numbers a bank holds change for the same parameters (invalidates the cache).
CACHE_VERSION = 2
#: Default energy a table may leave out beyond its support.
DEFAULT_ENERGY_TOL = 1e-4
#: Default cap on a table's radius, px (the Lommel tail is wide; see build_psf_bank).
DEFAULT_MAX_RADIUS_PX = 256.0
#: Default width of the annuli over which the radial PSF is shared among pixels, px.
DEFAULT_RADIAL_STEP_PX = 1.0 / 32.0
SPACINGS = ("error-bounded", "uniform")


# --------------------------------------------------------------------------------------------
# one PSF to tabulate


@dataclass(frozen=True)
class PsfSpec:
    """One monochromatic PSF to tabulate (what a model needs to know).

    Attributes
    ----------
    depth_mm : float
        Object depth, mm.
    coc_radius_px : float
        Geometric CoC radius on the film (eq. (8) / 2, chosen film convention), px.
    u : float
        Dimensionless defocus (eqs. (15), (17)); 0 for a pinhole or at focus.
    v_per_px : float
        Dimensionless radius v per pixel (eqs. (16), (18)); 0 for a pinhole.
    wavelength_nm : float
        Wavelength, nm.
    lens : Lens
        The lens (aperture shape for non-circular models).
    """

    depth_mm: float
    coc_radius_px: float
    u: float
    v_per_px: float
    wavelength_nm: float
    lens: Lens


class PsfModel:
    """Base class of a PSF model: turns :class:`PsfSpec` s into pixel tables.

    Subclasses implement :meth:`tables` (fast path) and :meth:`density` (used by the slow
    reference and by plots). ``name`` and ``version`` enter the cache key.
    """

    name: str = "base"
    version: int = 1
    radial: bool = True

    def tables(
        self,
        specs: Sequence[PsfSpec],
        offsets: np.ndarray,
        *,
        energy_tol: float,
        radial_step_px: float,
        max_radius_px: float = math.inf,
    ) -> list[np.ndarray]:
        """Tables for each spec: (G, G, S, S) float64, summing to 1, S odd.

        ``offsets`` (G,) are the sub-pixel offsets per axis; table ``[iy, ix]`` is for a sample
        at ``(offsets[ix], offsets[iy])`` inside its pixel (rows +y down, raster convention).
        The support leaves out less than ``energy_tol`` of the energy, but its radius stays
        within ``max_radius_px``; ``radial_step_px`` is the integration step of radial models.
        """
        raise NotImplementedError

    def density(self, spec: PsfSpec, x_px: np.ndarray, y_px: np.ndarray) -> np.ndarray:
        """Energy per px² at positions relative to the sample, px (integrates to 1)."""
        raise NotImplementedError

    def support_radius_px(self, spec: PsfSpec, energy_tol: float) -> float:
        """A radius outside which the energy is below ``energy_tol``, px."""
        raise NotImplementedError


PSF_MODELS: dict[str, PsfModel] = {}


def register_psf_model(name: str, model: PsfModel) -> None:
    """Add (or replace) a model in :data:`PSF_MODELS` under ``name``."""
    if not isinstance(model, PsfModel):
        raise OptionError("psf model", model, "a cinelens.focus.psf.PsfModel instance")
    model.name = name
    PSF_MODELS[name] = model


# --------------------------------------------------------------------------------------------
# disk ∩ rectangle areas (the geometry of eq. (21) for radial PSFs)


def _quadrant_area(x: np.ndarray, y: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Signed area of the disk |p| <= r inside the box between the origin and (x, y)."""
    sx, sy = np.sign(x), np.sign(y)
    x = np.minimum(np.abs(x), r)
    y = np.minimum(np.abs(y), r)
    r2 = r * r
    inside = x * x + y * y <= r2
    xc = np.sqrt(np.maximum(r2 - y * y, 0.0))
    xc = np.minimum(xc, x)
    rs = np.where(r > 0, r, 1.0)

    def prim(X):  # ∫0^X sqrt(r² - s²) ds
        return 0.5 * (X * np.sqrt(np.maximum(r2 - X * X, 0.0)) + r2 * np.arcsin(np.clip(X / rs, -1.0, 1.0)))

    out = np.where(inside, x * y, y * xc + prim(x) - prim(xc))
    return sx * sy * np.where(r > 0, out, 0.0)


def disk_pixel_area(x0, x1, y0, y1, r) -> np.ndarray:
    """Area of the disk of radius r about the origin inside the rectangle [x0, x1] x [y0, y1]."""
    return (
        _quadrant_area(x1, y1, r)
        - _quadrant_area(x0, y1, r)
        - _quadrant_area(x1, y0, r)
        + _quadrant_area(x0, y0, r)
    )


def _window_pixels(half: int, ox: float, oy: float):
    """Pixel rectangles of a (2 half + 1)^2 window relative to a sample at (ox, oy) in pixel 0."""
    idx = np.arange(-half, half + 1, dtype=np.float64)
    x0 = np.broadcast_to(idx[None, :] - ox, (idx.size, idx.size)).ravel()
    y0 = np.broadcast_to(idx[:, None] - oy, (idx.size, idx.size)).ravel()
    return x0, x0 + 1.0, y0, y0 + 1.0


def _pixel_distance_range(x0, x1, y0, y1):
    """Nearest and farthest distance from the origin to each rectangle."""
    nx = np.maximum(np.maximum(x0, -x1), 0.0)
    ny = np.maximum(np.maximum(y0, -y1), 0.0)
    fx = np.maximum(np.abs(x0), np.abs(x1))
    fy = np.maximum(np.abs(y0), np.abs(y1))
    return np.hypot(nx, ny), np.hypot(fx, fy)


def annulus_weights(edges: np.ndarray, half: int, ox: float, oy: float):
    """Sparse matrix W (P x M): W[p, m] = area of pixel p inside annulus [edges[m], edges[m+1]].

    P = (2 half + 1)^2 pixels in row-major order, sample at (ox, oy) inside the centre pixel.
    """
    from scipy import sparse

    x0, x1, y0, y1 = _window_pixels(half, ox, oy)
    dmin, dmax = _pixel_distance_range(x0, x1, y0, y1)
    m_count = edges.size - 1
    lo = np.clip(np.searchsorted(edges, dmin, side="right") - 1, 0, m_count - 1)
    hi = np.clip(np.searchsorted(edges, dmax, side="left"), 1, m_count)  # exclusive annulus index
    valid = dmin < edges[-1]
    lo, hi = lo[valid], hi[valid]
    pix = np.flatnonzero(valid)
    n = np.maximum(hi - lo, 0)
    # areas at edges lo..hi for every pixel (ragged, flattened)
    n_e = n + 1
    owner = np.repeat(np.arange(pix.size), n_e)
    first = np.repeat(np.cumsum(n_e) - n_e, n_e)
    m = lo[owner] + (np.arange(owner.size) - first)
    p = pix[owner]
    area = disk_pixel_area(x0[p], x1[p], y0[p], y1[p], edges[m])
    # differences between consecutive edges of the same pixel
    keep = np.ones(owner.size, dtype=bool)
    keep[np.cumsum(n_e) - 1] = False  # last edge of each pixel has no successor
    d_area = area[1:] - area[:-1]
    rows = p[:-1][keep[:-1]]
    cols = m[:-1][keep[:-1]]
    vals = d_area[keep[:-1]]
    size = (2 * half + 1) ** 2
    return sparse.csr_matrix((vals, (rows, cols)), shape=(size, m_count))


# --------------------------------------------------------------------------------------------
# models


def _delta_table(offsets: np.ndarray) -> np.ndarray:
    g = offsets.size
    return np.ones((g, g, 1, 1))


class LommelModel(PsfModel):
    """The paper's model: Lommel's defocused diffraction pattern (eq. (13)), Airy at focus."""

    version = 1

    def density(self, spec, x_px, y_px):
        from cinelens.optics.diffraction import TOTAL_ENERGY, lommel_intensity

        r = np.hypot(x_px, y_px)
        return lommel_intensity(spec.u, r * spec.v_per_px) * spec.v_per_px**2 / TOTAL_ENERGY

    def support_radius_px(self, spec, energy_tol):
        if spec.v_per_px <= 0:
            return 0.0
        # Beyond the shadow the tail is Airy-like: energy left out ≈ 2 / (π v) (Rayleigh).
        return (spec.u + 2.0 / (math.pi * energy_tol) * 1.05 + 20.0) / spec.v_per_px

    def tables(self, specs, offsets, *, energy_tol, radial_step_px, max_radius_px=math.inf):
        return radial_tables(
            self,
            specs,
            offsets,
            energy_tol=energy_tol,
            radial_step_px=radial_step_px,
            max_radius_px=max_radius_px,
        )[0]


def radial_tables(
    model: PsfModel,
    specs,
    offsets,
    *,
    energy_tol,
    radial_step_px,
    max_radius_px: float = math.inf,
    chunk: int = 64,
):
    """Pixel tables of the Lommel pattern by the annulus method (module docstring).

    The support of each table is the first annulus edge where the energy left out falls below
    ``energy_tol``, but at most ``max_radius_px`` (or the CoC radius plus 12 Airy radii and 2 px,
    whichever is larger: the cap trims the faint tail, never the pattern itself). Returns
    ``(tables, radii_px, left_out)``: the (G, G, S, S) tables, the radius each was cut at, and the
    fraction of energy beyond it.
    """
    out: list[np.ndarray | None] = [None] * len(specs)
    radii_out = [0.0] * len(specs)
    left_out = [0.0] * len(specs)
    live = [i for i, s in enumerate(specs) if s.v_per_px > 0 and math.isfinite(s.v_per_px)]
    for i in set(range(len(specs))) - set(live):
        out[i] = _delta_table(offsets)
    if not live:
        return out, radii_out, left_out
    caps = {i: _tail_cap(specs[i], max_radius_px) for i in live}
    supports = [min(model.support_radius_px(specs[i], energy_tol), caps[i]) for i in live]
    edges = _radial_edges([specs[i] for i in live], energy_tol, radial_step_px, supports)
    weights: dict = {}
    # the weight matrices are shared by all specs: built once per offset for the widest support
    half_all = int(math.ceil(min(edges[-1], max(caps.values()))))
    for start in range(0, len(live), chunk):  # bounded memory for long or spectral banks
        part = live[start : start + chunk]
        tabs, radii, left = _radial_chunk(
            model,
            [specs[i] for i in part],
            offsets,
            edges,
            energy_tol,
            [caps[i] for i in part],
            weights,
            half_all,
        )
        for j, i in enumerate(part):
            out[i], radii_out[i], left_out[i] = tabs[j], radii[j], left[j]
    return out, radii_out, left_out


def _tail_cap(spec, max_radius_px: float) -> float:
    """The cap on a table's radius: ``max_radius_px``, but never inside the CoC and its edge rings."""
    return max(float(max_radius_px), spec.coc_radius_px + 12.0 * AIRY_FIRST_ZERO / spec.v_per_px + 2.0)


def _radial_chunk(model, specs, offsets, edges, energy_tol, caps, weights, half_all):
    from cinelens.optics.diffraction import _annulus_energy

    n = len(specs)
    m_count = edges.size - 1
    # energy of every annulus of every spec (one vectorised call)
    uu = np.repeat([s.u for s in specs], m_count)
    vpp = np.repeat([s.v_per_px for s in specs], m_count)
    r0 = np.tile(edges[:-1], n)
    r1 = np.tile(edges[1:], n)
    d_e = _annulus_energy(uu, r0 * vpp, r1 * vpp, 1.5, 5, wide=(6.0, 9)).reshape(n, m_count)
    cum = np.cumsum(d_e, axis=1)
    radii, left = [], []
    for j in range(n):
        lo = 1.0 - cum[j]  # energy left out beyond each outer edge (the total is exactly 1)
        ok = np.flatnonzero(lo < energy_tol)
        m_stop = int(ok[0]) + 1 if ok.size else m_count
        m_stop = max(1, min(m_stop, int(np.searchsorted(edges, caps[j], side="right")) - 1))
        d_e[j, m_stop:] = 0.0
        radii.append(float(edges[m_stop]))
        left.append(float(max(lo[m_stop - 1], 0.0)))
    rho = d_e / (math.pi * (edges[1:] ** 2 - edges[:-1] ** 2))[None, :]  # mean energy per px²
    half_max = max(half_all, int(math.ceil(max(radii))))
    side = 2 * half_max + 1
    g = offsets.size
    halves = [int(math.ceil(r)) for r in radii]
    tabs = [np.empty((g, g, 2 * h + 1, 2 * h + 1)) for h in halves]
    for iy, oy in enumerate(offsets):
        for ix, ox in enumerate(offsets):
            if ix < iy:  # a radial PSF: offset (x, y) is the transpose of offset (y, x)
                for t in tabs:
                    t[iy, ix] = t[ix, iy].T
                continue
            key = (half_max, float(ox), float(oy))
            if key not in weights:
                weights[key] = annulus_weights(edges, half_max, float(ox), float(oy))
            full = np.maximum(weights[key] @ rho.T, 0.0).T.reshape(n, side, side)
            for j, h in enumerate(halves):
                tabs[j][iy, ix] = full[j, half_max - h : half_max + h + 1, half_max - h : half_max + h + 1]
    for t in tabs:
        t /= t.sum(axis=(-1, -2), keepdims=True)
    return tabs, radii, left


def _radial_edges(specs, energy_tol, step, supports) -> np.ndarray:
    """Annulus edges shared by a group of specs, px: fine near the centre and across every CoC,
    geometrically coarser in the faint outer tail."""
    step = float(step)
    airy = [AIRY_FIRST_ZERO / s.v_per_px for s in specs]
    h_min = max(min(min(airy) / 24.0, step), 1e-5)
    r_fine = max(s.coc_radius_px + 12.0 * a for s, a in zip(specs, airy, strict=True)) + 2.0
    r_max = max(supports) + 1.0
    e = [0.0]
    h = h_min
    while e[-1] < r_fine:
        e.append(e[-1] + h)
        h = min(h * 1.25, step)
    h_coarse = max(step, 0.5)
    while e[-1] < r_max:
        e.append(e[-1] + h)
        h = min(h * 1.05, h_coarse)
    return np.asarray(e)


class DiskModel(PsfModel):
    """A uniform disk of the geometric CoC radius (no diffraction); exact pixel coverage."""

    def density(self, spec, x_px, y_px):
        r = spec.coc_radius_px
        return np.where(np.hypot(x_px, y_px) <= r, 1.0 / (math.pi * r * r), 0.0)

    def support_radius_px(self, spec, energy_tol):
        return spec.coc_radius_px

    def tables(self, specs, offsets, *, energy_tol, radial_step_px, max_radius_px=math.inf):
        out = []
        for s in specs:
            r = s.coc_radius_px
            if r < 1e-6:
                out.append(_delta_table(offsets))
                continue
            half = int(math.ceil(r))
            g = offsets.size
            t = np.empty((g, g, 2 * half + 1, 2 * half + 1))
            for iy, oy in enumerate(offsets):
                for ix, ox in enumerate(offsets):
                    x0, x1, y0, y1 = _window_pixels(half, float(ox), float(oy))
                    a = disk_pixel_area(x0, x1, y0, y1, np.full(x0.shape, r))
                    a[_pixel_distance_range(x0, x1, y0, y1)[0] >= r] = 0.0  # exact zeros outside
                    t[iy, ix] = np.maximum(a, 0.0).reshape(t.shape[-2:])
            t /= t.sum(axis=(-1, -2), keepdims=True)
            out.append(t)
        return out


class GaussianModel(PsfModel):
    """A Gaussian with the disk's second moment (σ = R/2), integrated exactly over pixels (erf)."""

    def sigma_px(self, spec):
        return spec.coc_radius_px / 2.0

    def density(self, spec, x_px, y_px):
        s = self.sigma_px(spec)
        return np.exp(-(x_px**2 + y_px**2) / (2 * s * s)) / (2 * math.pi * s * s)

    def support_radius_px(self, spec, energy_tol):
        return self.sigma_px(spec) * math.sqrt(2.0 * math.log(1.0 / energy_tol))

    def tables(self, specs, offsets, *, energy_tol, radial_step_px, max_radius_px=math.inf):
        from scipy.special import erf

        out = []
        for s in specs:
            sig = self.sigma_px(s)
            if sig < 1e-3:
                out.append(_delta_table(offsets))
                continue
            half = int(math.ceil(self.support_radius_px(s, energy_tol)))  # compact: no cap needed
            idx = np.arange(-half, half + 2, dtype=np.float64)
            g = offsets.size
            # 1-D pixel integrals for each offset: (G, S)
            cdf = 0.5 * (1 + erf((idx[None, :] - offsets[:, None]) / (sig * math.sqrt(2.0))))
            p1 = np.diff(cdf, axis=1)
            t = p1[:, None, :, None] * p1[None, :, None, :]  # (Gy, Gx, Sy, Sx)
            t = t.reshape(g, g, 2 * half + 1, 2 * half + 1)
            t /= t.sum(axis=(-1, -2), keepdims=True)
            out.append(t)
        return out


register_psf_model("lommel", LommelModel())
register_psf_model("disk", DiskModel())
register_psf_model("gaussian", GaussianModel())


# --------------------------------------------------------------------------------------------
# the slow reference twin (tests only)


def reference_table(
    model: PsfModel,
    spec: PsfSpec,
    ox: float,
    oy: float,
    half: int,
    *,
    nodes: int = 48,
    r_max_px: float = math.inf,
    normalise: bool = True,
) -> np.ndarray:
    """Eq. (21) by brute force: ``nodes x nodes`` Gauss-Legendre points in every pixel, one pixel
    at a time, the PSF cut at ``r_max_px``. Slow and plainly right; for tests.
    Returns (2 half + 1, 2 half + 1) float64."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    x = 0.5 * (x + 1.0)
    w = 0.5 * w
    size = 2 * half + 1
    cells = np.arange(size, dtype=np.float64) - half
    # every node of every pixel at once: (row a, column b, node i, node j)
    px = (cells[None, :, None, None] - ox) + x[None, None, None, :]
    py = (cells[:, None, None, None] - oy) + x[None, None, :, None]
    px, py = np.broadcast_arrays(px, py)
    f = model.density(spec, px, py) * (np.hypot(px, py) <= r_max_px)
    out = np.einsum("abij,i,j->ab", f, w, w)
    if normalise:
        out /= out.sum()
    return out


# --------------------------------------------------------------------------------------------
# the bank


@dataclass(frozen=True)
class PsfBank:
    """PSF tables at a set of depths (see docs/psf.md and the PSF contract).

    Attributes
    ----------
    depths_mm : (K,) float64 tensor, strictly ascending
    coc_radius_px : (K,) float64 tensor: geometric CoC radius (eq. (8) / 2) at each depth, px
    offsets : (G,) float64 tensor: sub-pixel offsets per axis, ``offsets[g] = g / G``
    tables : list of K float32 tensors (C, G, G, S_k, S_k), S_k odd; ``tables[k][c, iy, ix]`` is
        the PSF for a sample at ``(j + offsets[ix], i + offsets[iy])`` in pixel (i, j); entry
        ``(S_k // 2, S_k // 2)`` is that pixel. Each sums to 1.
    model, film : str
    params : dict — every parameter of the build (JSON-able); ``params["cache_key"]``.
    """

    depths_mm: torch.Tensor
    coc_radius_px: torch.Tensor
    offsets: torch.Tensor
    tables: list[torch.Tensor]
    model: str
    film: str
    params: dict = field(default_factory=dict)

    @property
    def channels(self) -> int:
        return int(self.tables[0].shape[0])

    @property
    def sizes(self) -> list[int]:
        """S_k for each table."""
        return [int(t.shape[-1]) for t in self.tables]

    def lookup(self, depth_mm: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(k0, t): weight (1 - t) on table k0 and t on table k0 + 1 (P&C 1981 §3.2's linear
        interpolation between the two nearest tables); clamped at both ends. k0 is in
        [0, K - 2] (K >= 2 always), t in [0, 1]."""
        d = torch.as_tensor(depth_mm, dtype=torch.float64)
        depths = self.depths_mm.to(d.device)
        k = depths.numel()
        k0 = torch.searchsorted(depths, d.contiguous(), right=True) - 1
        k0 = k0.clamp(0, max(k - 2, 0))
        if k < 2:
            return k0, torch.zeros_like(d)
        z0 = depths[k0]
        z1 = depths[k0 + 1]
        t = ((d - z0) / (z1 - z0)).clamp(0.0, 1.0)
        return k0, t

    @staticmethod
    def attenuation(depth_mm):
        """The paper's 1/z^2 factor of eq. (20) (z in mm), kept out of the tables; multiply a
        sample's weight by it to get the paper's behaviour, or leave it out."""
        return 1.0 / (depth_mm * depth_mm)

    def table_for(self, depth_mm: float) -> torch.Tensor:
        """The interpolated table (C, G, G, S, S) for one depth (sizes padded to the larger)."""
        k0, t = self.lookup(torch.tensor([float(depth_mm)], dtype=torch.float64))
        k0, t = int(k0[0]), float(t[0])
        a = self.tables[k0]
        b = self.tables[min(k0 + 1, len(self.tables) - 1)]
        s = max(a.shape[-1], b.shape[-1])
        return (1 - t) * _pad_to(a, s) + t * _pad_to(b, s)

    def to(self, device) -> PsfBank:
        return PsfBank(
            self.depths_mm.to(device),
            self.coc_radius_px.to(device),
            self.offsets.to(device),
            [t.to(device) for t in self.tables],
            self.model,
            self.film,
            dict(self.params),
        )


def _pad_to(t: torch.Tensor, s: int) -> torch.Tensor:
    p = (s - t.shape[-1]) // 2
    return torch.nn.functional.pad(t, (p, p, p, p)) if p else t


def depth_nodes(
    lens: Lens,
    depth_min_mm: float,
    depth_max_mm: float,
    radius_px: Callable,
    *,
    spacing: str,
    max_step_px: float,
    uniform_step_mm: float,
) -> np.ndarray:
    """The depths a bank is built at, ascending.

    ``"error-bounded"``: the CoC radius is linear in 1/z on each side of the focus distance, so
    nodes uniform in 1/z on each side with at most ``max_step_px`` between neighbours' radii
    (the focus distance itself is a node when inside the range). ``"uniform"``: the paper's
    equal depth steps of at most ``uniform_step_mm`` (its 10 mm).
    """
    zmin, zmax = float(depth_min_mm), float(depth_max_mm)
    if spacing == "uniform":
        n = max(2, int(math.ceil((zmax - zmin) / uniform_step_mm - 1e-9)) + 1)
        z = np.linspace(zmin, zmax, n)
    else:
        U = lens.focus_distance_mm
        cuts = [1.0 / zmax, 1.0 / zmin]
        if zmin < U < zmax:
            cuts.insert(1, 1.0 / U)
        w = [cuts[0]]
        for a, b in zip(cuts[:-1], cuts[1:], strict=True):
            dr = abs(float(radius_px(1.0 / b)) - float(radius_px(1.0 / a)))
            n = max(1, int(math.ceil(dr / max_step_px - 1e-9)))
            w.extend(np.linspace(a, b, n + 1)[1:].tolist())
        z = np.sort(1.0 / np.asarray(w))
        z[0], z[-1] = zmin, zmax
    z = np.unique(z)
    if z.size < 2:  # a single depth: a second node a hair behind, so k0 + 1 always exists
        z = np.array([zmin, zmin + max(1e-3, 1e-6 * zmin)])
    return z


def default_cache_dir() -> Path:
    """$CINELENS_CACHE_DIR, else $XDG_CACHE_HOME/cinelens/psf, else ~/.cache/cinelens/psf."""
    env = os.environ.get("CINELENS_CACHE_DIR")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".cache"
    return base / "cinelens" / "psf"


def build_psf_bank(
    lens: Lens,
    filmback: Filmback,
    depth_min_mm: float,
    depth_max_mm: float,
    *,
    model: str = "lommel",
    film: Film = DEFAULT_FILM,
    wavelength_nm=DEFAULT_WAVELENGTH_NM,
    chromatic: bool | str = False,
    offsets: int = 2,
    spacing: str = "error-bounded",
    max_step_px: float = 0.25,
    uniform_step_mm: float = 10.0,
    device="cpu",
    cache_dir=None,
    cache: bool = True,
    energy_tol: float = DEFAULT_ENERGY_TOL,
    radial_step_px: float = DEFAULT_RADIAL_STEP_PX,
    max_radius_px: float = DEFAULT_MAX_RADIUS_PX,
) -> PsfBank:
    """Build (or load from the disk cache) the PSF tables for a frame's depth range.

    Parameters
    ----------
    lens, filmback : Lens, Filmback
        The camera. A pinhole (f-number 0) gives 1x1 tables.
    depth_min_mm, depth_max_mm : float
        Depth range of the frame's samples, mm (> focal length).
    model : str
        A key of :data:`PSF_MODELS`: ``"lommel"`` (default), ``"disk"``, ``"gaussian"``.
    film : {"fixed-fov", "paper"}
        Film at the focal length (default) or at the focused image distance (eq. (8)).
    wavelength_nm : float
        Wavelength of the monochrome PSF, nm.
    chromatic : bool or str
        ``False`` (default, one channel), ``True``/``"rgb"`` (610/550/465 nm), ``"spectral"``
        (CIE-weighted 400-700 nm) or three wavelengths; see
        :func:`cinelens.optics.diffraction.chromatic_channels`.
    offsets : int
        G, sub-pixel offsets per axis (``g / G``); 2 gives the paper's four.
    spacing : {"error-bounded", "uniform"}
        Depth spacing (:func:`depth_nodes`).
    max_step_px, uniform_step_mm : float
        Bound on neighbouring CoC radii (px) / the uniform step (mm).
    device : str or torch.device
        Where the tables live.
    cache_dir : path or None
        Cache folder (default :func:`default_cache_dir`); ``cache=False`` disables the cache.
    energy_tol : float
        Energy a table may leave out beyond its support (default 1e-4).
    radial_step_px : float
        Annulus width of the pixel integration of radial models, px (refine to converge).
    max_radius_px : float
        Largest table radius, px (default 256): bounds the memory of high-resolution banks, where
        the Lommel tail would otherwise need ``2 / (π energy_tol)`` v units of radius.

    Returns
    -------
    PsfBank
    """
    from cinelens.optics.diffraction import chromatic_channels

    if model not in PSF_MODELS:
        raise OptionError("psf model", model, "one of " + ", ".join(PSF_MODELS))
    check_choice("film", film, FILMS)
    if spacing not in SPACINGS:
        raise OptionError("spacing", spacing, "one of " + ", ".join(SPACINGS))
    for name, val, lo in (
        ("max_step_px", max_step_px, 0.0),
        ("uniform_step_mm", uniform_step_mm, 0.0),
        ("energy_tol", energy_tol, 0.0),
        ("radial_step_px", radial_step_px, 0.0),
        ("max_radius_px", max_radius_px, 0.0),
    ):
        if not (isinstance(val, int | float) and math.isfinite(val) and val > lo):
            raise OptionError(name, val, "a number > 0")
    if not (isinstance(offsets, int) and 1 <= offsets <= 16):
        raise OptionError("offsets", offsets, "an integer 1..16")
    F = lens.focal_length_mm
    zmin, zmax = float(depth_min_mm), float(depth_max_mm)
    if not (math.isfinite(zmin) and math.isfinite(zmax) and F < zmin <= zmax):
        raise InputError(
            f"depth range: invalid [{depth_min_mm}, {depth_max_mm}] mm: expected "
            f"focal length {F} mm < min <= max"
        )
    wavelengths, weights = chromatic_channels(chromatic, wavelength_nm)
    pitch = filmback.pixel_pitch_mm
    U = lens.focus_distance_mm

    def radius_px(z):
        return lens.coc_radius_px(z, filmback, film)

    depths = depth_nodes(
        lens, zmin, zmax, radius_px, spacing=spacing, max_step_px=max_step_px, uniform_step_mm=uniform_step_mm
    )
    params = {
        "version": CACHE_VERSION,
        "model": model,
        "model_version": PSF_MODELS[model].version,
        "film": film,
        "focal_length_mm": F,
        "f_number": lens.f_number,
        "focus_distance_mm": U,
        "aperture": [lens.aperture.blades, lens.aperture.rotation_deg, lens.aperture.curvature],
        "gate_mm": [filmback.width_mm, filmback.height_mm],
        "raster_px": [filmback.width_px, filmback.height_px],
        "depth_range_mm": [zmin, zmax],
        "wavelengths_nm": wavelengths.tolist(),
        "weights": weights.tolist(),
        "offsets": offsets,
        "spacing": spacing,
        "max_step_px": max_step_px,
        "uniform_step_mm": uniform_step_mm,
        "energy_tol": energy_tol,
        "radial_step_px": radial_step_px,
        "max_radius_px": max_radius_px,
    }
    key = hashlib.sha256(json.dumps(params, sort_keys=True).encode()).hexdigest()[:32]
    params["cache_key"] = key
    path = None
    if cache:
        path = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        path = path / f"psf-{key}.pt"
        if path.exists():
            try:
                data = torch.load(path, map_location="cpu", weights_only=True)
                return _bank_from(data, params, device)
            except Exception:  # noqa: BLE001 - a corrupt cache entry is rebuilt, not fatal
                pass
    offs = np.arange(offsets, dtype=np.float64) / offsets
    r_px = np.asarray(radius_px(depths), dtype=np.float64)
    tables = [
        torch.from_numpy(t.astype(np.float32))
        for t in _tabulate(
            lens,
            pitch,
            depths,
            r_px,
            wavelengths,
            weights,
            offs,
            model,
            film,
            energy_tol=energy_tol,
            radial_step_px=radial_step_px,
            max_radius_px=max_radius_px,
        )
    ]
    data = {
        "depths_mm": torch.from_numpy(depths),
        "coc_radius_px": torch.from_numpy(r_px),
        "offsets": torch.from_numpy(offs),
        "tables": tables,
    }
    if path is not None:
        _atomic_save(data, path)
    return _bank_from(data, params, device)


def _tabulate(
    lens,
    pitch,
    depths,
    r_px,
    wavelengths,
    weights,
    offs,
    model,
    film,
    *,
    energy_tol,
    radial_step_px,
    max_radius_px,
) -> list[np.ndarray]:
    """(C, G, G, S, S) float64 tables, one per depth: monochrome model tables mixed into channels."""
    from cinelens.optics.diffraction import defocus

    specs = []
    for z, r in zip(depths, r_px, strict=True):
        for wl in wavelengths:
            if lens.is_pinhole:
                specs.append(PsfSpec(float(z), 0.0, 0.0, 0.0, float(wl), lens))
            else:
                p = defocus(
                    z,
                    lens.focus_distance_mm,
                    lens.focal_length_mm,
                    lens.f_number,
                    wavelength_nm=wl,
                    film=film,
                )
                specs.append(
                    PsfSpec(float(z), float(r), float(p["u"]), float(p["v_per_mm"]) * pitch, float(wl), lens)
                )
    mono = PSF_MODELS[model].tables(
        specs, offs, energy_tol=energy_tol, radial_step_px=radial_step_px, max_radius_px=max_radius_px
    )
    n_wl = len(wavelengths)
    tables = []
    for k in range(len(depths)):
        per_wl = mono[k * n_wl : (k + 1) * n_wl]
        s = max(t.shape[-1] for t in per_wl)
        if len(per_wl) == 1 and weights.shape == (1, 1):
            chans = per_wl[0][None]  # (1, G, G, S, S), already normalised
        else:
            stack = np.stack([_pad_np(t, s) for t in per_wl])  # (L, G, G, S, S)
            chans = np.einsum("cl,l...->c...", weights, stack)  # (C, G, G, S, S)
            chans /= chans.sum(axis=(-1, -2), keepdims=True)
        tables.append(chans)
    return tables


def psf_table(
    lens: Lens,
    filmback: Filmback,
    depth_mm: float,
    *,
    offset=(0.5, 0.5),
    model: str = "lommel",
    film: Film = DEFAULT_FILM,
    wavelength_nm=DEFAULT_WAVELENGTH_NM,
    chromatic: bool | str = False,
    energy_tol: float = DEFAULT_ENERGY_TOL,
    radial_step_px: float = DEFAULT_RADIAL_STEP_PX,
    max_radius_px: float = DEFAULT_MAX_RADIUS_PX,
) -> np.ndarray:
    """The PSF of one depth integrated over pixel squares (eq. (21)) for a sample at any offset.

    Parameters
    ----------
    offset : (float, float)
        Sample position inside its pixel, ``(x, y)`` in [0, 1) px from the pixel's top-left corner.
    Others as :func:`build_psf_bank` (no cache: one table is cheap).

    Returns
    -------
    (C, S, S) float64 array summing to 1 per channel; entry (S//2, S//2) is the sample's pixel.
    """
    from cinelens.optics.diffraction import chromatic_channels

    if model not in PSF_MODELS:
        raise OptionError("psf model", model, "one of " + ", ".join(PSF_MODELS))
    check_choice("film", film, FILMS)
    try:
        ox, oy = (float(o) for o in offset)
    except (TypeError, ValueError):
        raise OptionError("offset", offset, "two numbers in [0, 1)") from None
    if not (0.0 <= ox < 1.0 and 0.0 <= oy < 1.0):
        raise OptionError("offset", offset, "two numbers in [0, 1)")
    z = float(depth_mm)
    if not (math.isfinite(z) and z > lens.focal_length_mm):
        raise InputError(
            f"depth: invalid value {depth_mm} mm: expected more than the focal length "
            f"{lens.focal_length_mm} mm"
        )
    wavelengths, weights = chromatic_channels(chromatic, wavelength_nm)
    r = lens.coc_radius_px(z, filmback, film)
    offs = np.array([ox]) if ox == oy else np.array([ox, oy])
    (t,) = _tabulate(
        lens,
        filmback.pixel_pitch_mm,
        [z],
        [r],
        wavelengths,
        weights,
        offs,
        model,
        film,
        energy_tol=energy_tol,
        radial_step_px=radial_step_px,
        max_radius_px=max_radius_px,
    )
    return t[:, -1, 0] if offs.size == 2 else t[:, 0, 0]  # [iy -> oy, ix -> ox]


def _pad_np(t: np.ndarray, s: int) -> np.ndarray:
    p = (s - t.shape[-1]) // 2
    return np.pad(t, [(0, 0)] * (t.ndim - 2) + [(p, p), (p, p)]) if p else t


def _bank_from(data: dict, params: dict, device) -> PsfBank:
    return PsfBank(
        depths_mm=data["depths_mm"].to(torch.float64).to(device),
        coc_radius_px=data["coc_radius_px"].to(torch.float64).to(device),
        offsets=data["offsets"].to(torch.float64).to(device),
        tables=[t.to(device) for t in data["tables"]],
        model=params["model"],
        film=params["film"],
        params=dict(params),
    )


def _atomic_save(data: dict, path: Path) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".psf-", suffix=".tmp", dir=path.parent)
        os.close(fd)
        torch.save(data, tmp)
        os.replace(tmp, path)
    except OSError:  # a read-only or full cache folder only costs the next build time
        try:
            os.unlink(tmp)
        except (OSError, UnboundLocalError):
            pass


import cinelens.filters.polygon_psf  # noqa: E402, F401  (registers the "polygon" n-blade iris model, issue 7)
