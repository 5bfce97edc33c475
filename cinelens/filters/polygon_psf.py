"""The ``"polygon"`` PSF model: the n-blade iris's geometric circle of confusion, for the PSF tables.

Registered in :data:`cinelens.focus.psf.PSF_MODELS` under ``"polygon"`` when :mod:`cinelens.focus.psf` is
imported (a one-line hook at its end imports this module). The table of a depth is the iris polygon of the
lens (``Lens.aperture``: blades, rotation, curvature) with the area of the disk of radius ``coc_radius_px``
(eq. (8) / 2), integrated over pixel squares (eq. (21)) by :func:`cinelens.optics.aperture.coc_kernel`, so
defocused highlights take the iris's shape and orientation. Points nearer than the focus plane get the
point-reflected polygon (their ray bundle crosses before the film). A circular iris (``blades == 0``)
gives the uniform disk. Diffraction is not in these tables: the in-focus pattern of the same iris is the
``diffraction`` filter (:func:`cinelens.filters.diffraction_filter`).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from cinelens.filters.kernels import single_thread
from cinelens.focus.psf import PsfModel, register_psf_model
from cinelens.optics.aperture import boundary_radius, coc_kernel, equal_area_scale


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

    def tables(self, specs, offsets, *, energy_tol, radial_step_px, **_kw) -> list[np.ndarray]:
        """(G, G, S, S) float64 tables summing to 1; sample at ``(offsets[ix], offsets[iy])`` in its pixel."""
        with single_thread():  # many small tables: one CPU thread is far faster on a busy box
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


register_psf_model("polygon", PolygonModel())
