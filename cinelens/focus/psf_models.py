"""PSF models: what a sample's point-spread function is, and how it is integrated over pixel squares.

A model turns :class:`PsfSpec` s (one monochromatic PSF each: depth, CoC radius, the dimensionless defocus
u and radius v of P&C 1981 eqs. (15)-(18)) into pixel tables — the energy the PSF puts into each pixel
around a sample at a given sub-pixel offset, the integral of eq. (21), not a sample at the pixel centre.
Tables sum to 1; :mod:`cinelens.focus.psf_bank` builds a bank of them over a depth range.

Models (``PSF_MODELS``): ``"lommel"`` (the paper's diffraction pattern, eq. (13), default), ``"disk"``
(uniform geometric CoC with an exactly anti-aliased edge), ``"gaussian"`` (same second moment as the
disk), ``"polygon"`` (the n-blade iris's geometric CoC). New models register through
:func:`register_psf_model`.

How the Lommel tables are integrated (see docs/psf.md): a radial PSF f(r) puts into a pixel
``∫ f(r) dA_pix(r)``, where ``A_pix(r)`` is the area of the pixel inside the disk of radius r about
the sample (:mod:`cinelens.focus.pixel_area`). On annuli ``[r_m, r_m+1]`` we take the energy of each
annulus exactly (1-D quadrature that resolves every ring) and share it among the pixels in proportion to
the area of the annulus each one covers. That is exact for the energy of every annulus and converges as
the annuli are refined (``radial_step_px``); the cost does not depend on how fine the rings are.

The ``"polygon"`` model's table of a depth is the iris polygon of the lens (``Lens.aperture``: blades,
rotation, curvature) with the area of the disk of radius ``coc_radius_px`` (eq. (8) / 2), integrated over
pixel squares by :func:`cinelens.optics.aperture.coc_kernel`, so defocused highlights take the iris's
shape and orientation. Points nearer than the focus plane get the point-reflected polygon (their ray
bundle crosses before the film). A circular iris (``blades == 0``) gives the uniform disk. Diffraction is
not in these tables: the in-focus pattern of the same iris is the ``diffraction`` filter
(:func:`cinelens.filters.diffraction_filter`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import torch

from cinelens.camera import Lens
from cinelens.errors import OptionError
from cinelens.focus.pixel_area import annulus_weights, disk_pixel_area, pixel_distance_range, window_pixels
from cinelens.optics.aperture import boundary_radius, coc_kernel, equal_area_scale
from cinelens.optics.lommel import AIRY_FIRST_ZERO, TOTAL_ENERGY, annulus_energy, lommel_intensity
from cinelens.threads import torch_threads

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

    def table_radius_bound_px(self, coc_px, airy_px, *, energy_tol: float, max_radius_px: float):
        """An upper bound on the radius of the tables :meth:`tables` builds, px (arrays broadcast).

        Used to estimate a bank's size before building it
        (:func:`cinelens.focus.psf_budget.estimate_psf_bank`).
        ``coc_px`` and ``airy_px`` are the geometric CoC radius and the Airy first-zero radius in pixels. The
        default is the radial models' cap (the CoC plus 12 Airy radii and 2 px, at least ``max_radius_px``).
        """
        coc, airy = np.asarray(coc_px, dtype=np.float64), np.asarray(airy_px, dtype=np.float64)
        return np.maximum(float(max_radius_px), coc + 12.0 * airy + 2.0)


PSF_MODELS: dict[str, PsfModel] = {}


def register_psf_model(name: str, model: PsfModel) -> None:
    """Add (or replace) a model in :data:`PSF_MODELS` under ``name``."""
    if not isinstance(model, PsfModel):
        raise OptionError("psf model", model, "a cinelens.focus.PsfModel instance")
    model.name = name
    PSF_MODELS[name] = model


# --------------------------------------------------------------------------------------------
# models


def _delta_table(offsets: np.ndarray) -> np.ndarray:
    g = offsets.size
    return np.ones((g, g, 1, 1))


class LommelModel(PsfModel):
    """The paper's model: Lommel's defocused diffraction pattern (eq. (13)), Airy at focus."""

    version = 1

    def density(self, spec, x_px, y_px):
        r = np.hypot(x_px, y_px)
        return lommel_intensity(spec.u, r * spec.v_per_px) * spec.v_per_px**2 / TOTAL_ENERGY

    def support_radius_px(self, spec, energy_tol):
        if spec.v_per_px <= 0:
            return 0.0
        # Beyond the shadow the tail is Airy-like: energy left out ≈ 2 / (π v) (Rayleigh).
        return (spec.u + 2.0 / (math.pi * energy_tol) * 1.05 + 20.0) / spec.v_per_px

    def table_radius_bound_px(self, coc_px, airy_px, *, energy_tol, max_radius_px):
        coc, airy = np.asarray(coc_px, dtype=np.float64), np.asarray(airy_px, dtype=np.float64)
        support = coc + (2.0 / (math.pi * energy_tol) * 1.05 + 20.0) * airy / AIRY_FIRST_ZERO
        cap = super().table_radius_bound_px(coc, airy, energy_tol=energy_tol, max_radius_px=max_radius_px)
        return np.minimum(support, cap) + 1.0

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
    specs = list(specs)
    for i in live:
        specs[i] = _widened(model, specs[i], energy_tol, radial_step_px)
    caps = {i: _tail_cap(specs[i], max_radius_px) for i in live}
    supports = [min(model.support_radius_px(specs[i], energy_tol), caps[i]) for i in live]
    edges = _radial_edges([specs[i] for i in live], radial_step_px, supports)
    weights: dict = {}
    # the weight matrices are shared by all specs: built once per offset for the widest support
    half_all = int(math.ceil(min(edges[-1], max(caps.values()))))
    for start in range(0, len(live), chunk):  # bounded memory for long or spectral banks
        part = live[start : start + chunk]
        tabs, radii, left = _radial_chunk(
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


def _widened(model, spec, energy_tol: float, step_px: float):
    """``spec``, its pattern widened to the first annulus edge when all but ``energy_tol`` of its energy lies
    inside it (a pattern far finer than a pixel: a huge pixel pitch). The annulus method only sees the
    energy of each annulus, so the table is the same, and the integration, whose steps are fixed in v,
    stays bounded (each annulus is integrated in steps of a fixed width in v: a pixel 7e9 mm wide would
    need 1e13 of them)."""
    support = model.support_radius_px(spec, energy_tol)
    if 0.0 < support < step_px:
        return replace(spec, v_per_px=spec.v_per_px * support / step_px)
    return spec


def _tail_cap(spec, max_radius_px: float) -> float:
    """The cap on a table's radius: ``max_radius_px``, but never inside the CoC and its edge rings."""
    return max(float(max_radius_px), spec.coc_radius_px + 12.0 * AIRY_FIRST_ZERO / spec.v_per_px + 2.0)


def _radial_chunk(specs, offsets, edges, energy_tol, caps, weights, half_all):
    """The (G, G, S, S) tables of one chunk of specs on the shared annulus ``edges`` (px), each cut at the
    first edge leaving out less than ``energy_tol`` (at most its cap, px): ``(tables, radii_px, left_out)``.
    ``weights`` caches the annulus-to-pixel matrices per (half side, offset) across chunks."""
    n = len(specs)
    m_count = edges.size - 1
    # energy of every annulus of every spec (one vectorised call)
    uu = np.repeat([s.u for s in specs], m_count)
    vpp = np.repeat([s.v_per_px for s in specs], m_count)
    r0 = np.tile(edges[:-1], n)
    r1 = np.tile(edges[1:], n)
    d_e = annulus_energy(uu, r0 * vpp, r1 * vpp, 1.5, 5, wide=(6.0, 9)).reshape(n, m_count)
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


def _radial_edges(specs, step, supports) -> np.ndarray:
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

    def table_radius_bound_px(self, coc_px, airy_px, *, energy_tol, max_radius_px):
        return np.asarray(coc_px, dtype=np.float64) + 1.0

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
                    x0, x1, y0, y1 = window_pixels(half, float(ox), float(oy))
                    a = disk_pixel_area(x0, x1, y0, y1, np.full(x0.shape, r))
                    a[pixel_distance_range(x0, x1, y0, y1)[0] >= r] = 0.0  # exact zeros outside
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

    def table_radius_bound_px(self, coc_px, airy_px, *, energy_tol, max_radius_px):
        return np.asarray(coc_px, dtype=np.float64) / 2.0 * math.sqrt(2.0 * math.log(1.0 / energy_tol)) + 1.0

    def tables(self, specs, offsets, *, energy_tol, radial_step_px, max_radius_px=math.inf):
        from scipy.special import erf  # here: scipy's start-up only where a table is built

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


class PolygonModel(PsfModel):
    """Uniform n-gon CoC of the lens's iris (equal area to the paper's disk); exact zeros outside."""

    version = 1
    radial = False

    @staticmethod
    def _near(spec) -> bool:
        return float(spec.depth_mm) < float(spec.lens.focus_distance_mm)

    def density(self, spec, x_px: np.ndarray, y_px: np.ndarray) -> np.ndarray:
        """1 / (π r²) inside the polygon (raster axes, +y down), 0 outside."""
        r = float(spec.coc_radius_px)
        x, y = np.asarray(x_px, dtype=np.float64), -np.asarray(y_px, dtype=np.float64)
        if self._near(spec):
            x, y = -x, -y
        inside = np.hypot(x, y) <= r * boundary_radius(np.arctan2(y, x), spec.lens.aperture)
        return np.where(inside, 1.0 / (math.pi * r * r), 0.0)

    def support_radius_px(self, spec, energy_tol: float) -> float:
        shape = spec.lens.aperture
        return float(spec.coc_radius_px) * (1.0 if shape.is_circular else equal_area_scale(shape))

    def table_radius_bound_px(self, coc_px, airy_px, *, energy_tol, max_radius_px):
        # equal_area_scale <= 1.6 for any iris of >= 3 blades (the triangle's circumradius ratio is 1.56)
        return np.asarray(coc_px, dtype=np.float64) * 1.6 + 2.0

    def tables(self, specs, offsets, *, energy_tol, radial_step_px, **_kw) -> list[np.ndarray]:
        """(G, G, S, S) float64 tables summing to 1; sample at ``(offsets[ix], offsets[iy])`` in its pixel."""
        with torch_threads(1):  # many small tables: torch on one CPU thread
            return self._tables(specs, offsets, energy_tol)

    def _tables(self, specs, offsets, energy_tol) -> list[np.ndarray]:
        out = []
        g = offsets.size
        for s in specs:
            r = float(s.coc_radius_px)
            if r < 0.125:  # below 1/8 px the polygon is a point: all in the sample's own pixel
                out.append(np.ones((g, g, 1, 1)))
                continue
            half = int(math.ceil(self.support_radius_px(s, energy_tol) + 1.0))
            size = 2 * half + 1
            ss = int(min(16, max(1, math.ceil(32.0 / r))))  # the edge ramp anti-aliases wide CoCs by itself
            t = np.empty((g, g, size, size))
            for iy, oy in enumerate(offsets):  # G² tables (4 for the paper's offsets): not a hot loop
                for ix, ox in enumerate(offsets):
                    k = coc_kernel(
                        s.lens.aperture,
                        r,
                        size=size,
                        offset=(float(ox) - 0.5, float(oy) - 0.5),
                        near=self._near(s),
                        supersample=ss,
                        dtype=torch.float64,
                    )
                    t[iy, ix] = k.numpy()
            out.append(t)
        return out


register_psf_model("lommel", LommelModel())
register_psf_model("disk", DiskModel())
register_psf_model("gaussian", GaussianModel())
register_psf_model("polygon", PolygonModel())

#: The models cinelens itself registers, in the order ``--help`` lists them (a program may add more).
BUILT_IN_MODELS: tuple[str, ...] = tuple(PSF_MODELS)
