"""Depth spacing of a PSF bank: the depths whose tables the accumulation interpolates between.

``"error-bounded"`` spaces the depths so that neighbouring tables' CoC radii differ by at most
``max_step_px`` (uniform in 1/z, where the CoC radius is linear: eq. (8)); ``"uniform"`` is the
paper's fixed step in depth (§4: tables every 10 mm).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from cinelens.camera import Lens

#: The spacings :func:`depth_nodes` knows.
SPACINGS = ("error-bounded", "uniform")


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


def node_count(lens, zmin, zmax, radius_px, spacing, max_step_px, uniform_step_mm) -> float:
    """How many depths :func:`depth_nodes` would list (an upper bound), without listing them."""
    if spacing == "uniform":
        return (zmax - zmin) / uniform_step_mm + 2.0
    U = lens.focus_distance_mm
    ends = [zmin, U, zmax] if zmin < U < zmax else [zmin, zmax]
    r = [float(radius_px(z)) for z in ends]
    return sum(abs(b - a) / max_step_px + 1.0 for a, b in zip(r[:-1], r[1:], strict=True)) + 2.0
