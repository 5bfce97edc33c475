"""Reference twins of the tracer: brute-force ray marching and the plainly recursive adaptive sampler."""

from __future__ import annotations

import numpy as np

from cinelens.image.srgb import encode_srgb
from cinelens.trace.shapes import _PERM, _PLANE_AXES


def inside_shape(kind: str, params: dict, p: np.ndarray) -> np.ndarray:
    """Plain float64 inside test of the closed solid, ``p`` (..., 3) object units."""
    axis = str(params.get("axis", "Z")).upper()
    q = p[..., list(_PERM[axis])]
    x, y, z = q[..., 0], q[..., 1], q[..., 2]
    if kind == "sphere":
        r = float(params.get("radius", 1.0))
        return (p**2).sum(-1) <= r * r
    if kind == "cube":
        return np.all(np.abs(p) <= 0.5 * float(params.get("size", 2.0)), axis=-1)
    r = float(params.get("radius", 1.0 if kind != "capsule" else 0.5))
    hh = 0.5 * float(params.get("height", 2.0 if kind != "capsule" else 1.0))
    if kind == "cylinder":
        return (x * x + y * y <= r * r) & (np.abs(z) <= hh)
    if kind == "cone":
        rho = r * (hh - z) / (2 * hh)
        return (x * x + y * y <= rho * rho) & (np.abs(z) <= hh)
    if kind == "capsule":
        zc = np.clip(z, -hh, hh)
        return x * x + y * y + (z - zc) ** 2 <= r * r
    raise ValueError(kind)


def reference_intersect(
    kind: str, params: dict, o: np.ndarray, d: np.ndarray, t_max: float, steps: int = 4000
) -> np.ndarray:
    """Brute-force nearest hit distances (float64): march ``steps`` points to ``t_max``, bisect the first
    change of the inside test. ``inf`` where no change is found. Planes are solved in closed form."""
    o = np.asarray(o, np.float64)
    d = np.asarray(d, np.float64)
    n = o.shape[0]
    if kind == "plane":
        nv, ua, va = (np.array(v, float) for v in _PLANE_AXES[str(params.get("axis", "Z")).upper()])
        t = -(o @ nv) / (d @ nv)
        p = o + t[:, None] * d
        ok = (np.abs(p @ ua) <= params["width"] / 2) & (np.abs(p @ va) <= params["length"] / 2) & (t > 0)
        return np.where(ok, t, np.inf)
    ts = np.linspace(0.0, t_max, steps)
    start = inside_shape(kind, params, o)
    out = np.full(n, np.inf)
    lo = np.zeros(n)
    hi = np.zeros(n)
    found = np.zeros(n, bool)
    for k in range(1, steps):
        ins = inside_shape(kind, params, o + ts[k] * d)
        new = (~found) & (ins != start)
        lo[new], hi[new] = ts[k - 1], ts[k]
        found |= new
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        ins = inside_shape(kind, params, o + mid[:, None] * d)
        same = ins == start
        lo = np.where(same, mid, lo)
        hi = np.where(same, hi, mid)
    out[found] = 0.5 * (lo + hi)[found]
    return out


def reference_adaptive_sample(
    width_px: int, height_px: int, margin_px: int, levels: int, threshold: float, rgb_at
) -> dict[tuple[int, int], object]:
    """Slow, plainly recursive twin of :func:`cinelens.trace.sampler.adaptive_sample`.

    Visits every pixel square and splits it recursively, tracing each lattice point once through
    a dict. ``rgb_at(x_px, y_px) -> (3,)`` linear RGB. Returns ``{(X, Y): rgb}`` on the lattice.
    """
    S = 1 << int(levels)
    seen: dict[tuple[int, int], object] = {}

    def val(X, Y):
        if (X, Y) not in seen:
            seen[(X, Y)] = np.asarray(rgb_at(X / S - margin_px, Y / S - margin_px), np.float64)
        return seen[(X, Y)]

    def square(X, Y, s, level):
        corners = [encode_srgb(val(X + dx * s, Y + dy * s)) for dy in (0, 1) for dx in (0, 1)]
        mean = sum(corners) / 4
        if level < levels and max(float(np.abs(c - mean).max()) for c in corners) > threshold / 255.0:
            h = s // 2
            for dy in (0, 1):
                for dx in (0, 1):
                    square(X + dx * h, Y + dy * h, h, level + 1)

    for j in range(height_px + 2 * margin_px):
        for i in range(width_px + 2 * margin_px):
            square(i * S, j * S, S, 0)
    return seen
