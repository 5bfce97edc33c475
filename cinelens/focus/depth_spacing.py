"""Depth spacing of a PSF bank: the depths whose tables the accumulation interpolates between.

``"error-bounded"`` spaces the depths so that neighbouring tables' CoC radii differ by at most
``max_step_px`` up to :data:`RELATIVE_FROM_PX`, and beyond it by at most ``relative_step`` of the radius
(:func:`radius_nodes`; uniform in 1/z, where the CoC radius is linear: eq. (8), within each part);
``"uniform"`` is the paper's fixed step in depth (§4: tables every 10 mm).

Why relative beyond 25 px. Interpolating between the tables of radii ``r`` and ``r (1 + d)`` blends two
discs whose rims are ``d r`` apart: a highlight's rim (10-90 %) widens by at most ``d r`` and its
encircled energy moves by second order in ``d``. What a viewer sees of a large disc is its rim against
its size, so above :data:`RELATIVE_FROM_PX` the step is a fraction of the radius: at 1.5 % the rim stays
within ``max(2 px, r / 40)`` with the pixel's own ~0.8 px (docs/psf.md, "Depth spacing"), and a wide
aperture's bank needs as many tables per doubling of the blur as per 25 px below it, not hundreds.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from cinelens.camera import Lens

#: The spacings :func:`depth_nodes` knows.
SPACINGS = ("error-bounded", "uniform")
#: The default relative step of neighbouring tables' CoC radii above :data:`RELATIVE_FROM_PX`.
RELATIVE_STEP = 0.015
#: The CoC radius (px) above which tables are spaced by :data:`RELATIVE_STEP` of their radius.
RELATIVE_FROM_PX = 25.0


def _knee(max_step_px: float, relative_step: float) -> float:
    """The radius (px) from which steps are relative: :data:`RELATIVE_FROM_PX`, or where the relative
    step first exceeds ``max_step_px`` if later; never without a relative step."""
    return max(RELATIVE_FROM_PX, max_step_px / relative_step) if relative_step > 0 else math.inf


def radius_nodes(r0: float, r1: float, max_step_px: float, relative_step: float = 0.0) -> np.ndarray:
    """Radii from ``r0`` to ``r1`` (0 <= r0 < r1, px), both included, ascending: equal steps of at most
    ``max_step_px`` up to :data:`RELATIVE_FROM_PX`, then (with ``relative_step`` > 0) equal ratios of at most
    ``1 + relative_step`` (no step smaller than ``max_step_px``)."""
    knee = _knee(max_step_px, relative_step)
    parts = []
    if r0 < knee:
        top = min(r1, knee)
        n = max(1, int(math.ceil((top - r0) / max_step_px - 1e-9)))
        parts.append(np.linspace(r0, top, n + 1))
    if r1 > knee:
        low = max(r0, knee)
        m = max(1, int(math.ceil(math.log(r1 / low) / math.log1p(relative_step) - 1e-9)))
        geo = low * np.exp(np.linspace(0.0, math.log(r1 / low), m + 1))
        geo[-1] = r1
        parts.append(geo[1:] if parts else geo)
    return np.concatenate(parts)


def step_at(r: float, max_step_px: float, relative_step: float = 0.0) -> float:
    """The largest step (px) :func:`radius_nodes` allows between a radius ``r`` and the next one."""
    knee = _knee(max_step_px, relative_step)
    return max(max_step_px, relative_step * r) if r >= knee else max_step_px


def depth_nodes(
    lens: Lens,
    depth_min_mm: float,
    depth_max_mm: float,
    radius_px: Callable,
    *,
    spacing: str,
    max_step_px: float,
    uniform_step_mm: float,
    relative_step: float = 0.0,
) -> np.ndarray:
    """The depths a bank is built at, ascending.

    ``"error-bounded"``: the CoC radius is linear in 1/z on each side of the focus distance, so
    nodes at the radii of :func:`radius_nodes` (steps of at most ``max_step_px``, and of
    ``relative_step`` of the radius beyond :data:`RELATIVE_FROM_PX`) placed linearly in 1/z on each side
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
            w.extend(_segment(a, b, radius_px, max_step_px, relative_step)[1:].tolist())
        z = np.sort(1.0 / np.asarray(w))
        z[0], z[-1] = zmin, zmax
    z = np.unique(z)
    if z.size < 2:  # a single depth: a second node a hair behind, so k0 + 1 always exists
        z = np.array([zmin, zmin + max(1e-3, 1e-6 * zmin)])
    return z


def _segment(a: float, b: float, radius_px: Callable, max_step_px: float, relative_step: float) -> np.ndarray:
    """Nodes in 1/z from ``a`` to ``b`` (both included) on one side of the focus distance, where the CoC
    radius is linear in 1/z: at the radii of :func:`radius_nodes` (evenly in 1/z within each part; all
    evenly where the radii stay below :data:`RELATIVE_FROM_PX`)."""
    ra, rb = float(radius_px(1.0 / a)), float(radius_px(1.0 / b))
    lo, hi = min(ra, rb), max(ra, rb)
    radii = radius_nodes(lo, hi, max_step_px, relative_step) if hi > lo else np.array([lo, hi])
    if radii.size == 2 or hi <= _knee(max_step_px, relative_step):
        return np.linspace(a, b, radii.size)
    t = (radii - lo) / (hi - lo)  # 0 .. 1 from the smaller radius to the larger
    if ra > rb:
        t = 1.0 - t[::-1]
    w = a + t * (b - a)
    w[0], w[-1] = a, b
    return w


def node_count(
    lens, zmin, zmax, radius_px, spacing, max_step_px, uniform_step_mm, relative_step: float = 0.0
) -> float:
    """How many depths :func:`depth_nodes` would list (an upper bound), without listing them."""
    if spacing == "uniform":
        return (zmax - zmin) / uniform_step_mm + 2.0
    U = lens.focus_distance_mm
    ends = [zmin, U, zmax] if zmin < U < zmax else [zmin, zmax]
    r = [float(radius_px(z)) for z in ends]
    knee = _knee(max_step_px, relative_step)
    total = 2.0
    for a, b in zip(r[:-1], r[1:], strict=True):
        lo, hi = min(a, b), max(a, b)
        total += (min(hi, knee) - lo) / max_step_px + 1.0 if lo < knee else 0.0
        if hi > knee:
            total += math.log(hi / max(lo, knee)) / math.log1p(relative_step) + 1.0
    return total
