"""Ray intersection with the paper's planar and quadric surfaces, vectorised in torch (P&C 1981, §3.1).

Every function intersects a batch of rays, given in the shape's **object space** (authored units),
with one canonical USD shape and returns a :class:`ShapeHits`. Directions need not be unit
length: ``t`` is the ray parameter of ``o + t d``, so when the world-space direction is a unit
vector and ``(o, d)`` are its object-space images, ``t`` is the world distance in mm.

Shapes follow the USD schemas: ``Sphere`` (radius), ``Cube`` (size, centred), ``Plane`` (width,
length, axis = normal), ``Cylinder`` (radius, height, axis, capped), ``Cone`` (apex at
``+height/2`` on the axis, capped base), ``Capsule`` (cylinder of ``height`` plus two
hemispherical caps). Axes default to ``"Z"`` as in USD.

Surface parameterisation (``uv``, and the tangents ``dpdu``/``dpdv`` used by bump mapping and
texture filtering) is chosen so that ``dpdu x dpdv`` points outwards and textures read upright:

* sphere: ``u = atan2(x, z) / 2pi + 1/2`` (longitude around +y), ``v = 1/2 + asin(y / r) / pi``;
* cube: each face carries the whole texture, upright for side faces seen from outside with +y up;
* plane: ``u`` along the width axis, ``v`` along the length axis;
* cylinder / cone / capsule body: ``u`` around the axis, ``v`` along it.

The slow float64 twin ``tests.reference.trace.reference_intersect`` marches each ray through the shape's
inside/outside test and bisects the first crossing; tests compare the two.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

#: Object-space axes per USD ``axis`` token: (first tangent, second tangent, axis) — a cyclic
#: permutation, so handedness is kept.
_PERM = {"Z": (0, 1, 2), "X": (1, 2, 0), "Y": (2, 0, 1)}


@dataclass
class ShapeHits:
    """Nearest hits of a ray batch with one shape, in object space.

    Attributes
    ----------
    t : torch.Tensor, (N,)
        Ray parameter of the nearest hit beyond ``t_min``; ``inf`` where the ray misses.
    normal : torch.Tensor, (N, 3)
        Outward geometric normal (not normalised), object space.
    uv : torch.Tensor, (N, 2)
        Surface parameters.
    dpdu, dpdv : torch.Tensor, (N, 3)
        Surface tangents d(point)/du and d(point)/dv, object units per unit of uv.
    """

    t: torch.Tensor
    normal: torch.Tensor
    uv: torch.Tensor
    dpdu: torch.Tensor
    dpdv: torch.Tensor


def _permute(v: torch.Tensor, axis: str) -> torch.Tensor:
    return v[:, list(_PERM[axis])]


def _unpermute(v: torch.Tensor, axis: str) -> torch.Tensor:
    inv = np.argsort(_PERM[axis])
    return v[:, list(inv)]


def _quadratic(a: torch.Tensor, b_half: torch.Tensor, c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Both roots of ``a t^2 + 2 b_half t + c = 0`` (``t0 <= t1``), ``inf`` where none is real.

    Uses the numerically stable form ``q = -(b + sign(b) sqrt(disc))`` for the root far from 0.
    """
    disc = b_half * b_half - a * c
    ok = (disc >= 0) & (a.abs() > 0)
    sq = torch.sqrt(disc.clamp_min(0))
    q = -(b_half + torch.where(b_half >= 0, sq, -sq))
    safe_q = torch.where(q == 0, torch.ones_like(q), q)
    r0 = q / torch.where(ok, a, torch.ones_like(a))
    r1 = c / safe_q
    r1 = torch.where(q == 0, r0, r1)
    t0 = torch.minimum(r0, r1)
    t1 = torch.maximum(r0, r1)
    inf = torch.full_like(t0, math.inf)
    return torch.where(ok, t0, inf), torch.where(ok, t1, inf)


def _nearest(
    cands: list[tuple[torch.Tensor, torch.Tensor]], t_min: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pick the nearest valid candidate: returns (t, index of the candidate)."""
    ts = torch.stack(
        [torch.where(valid & (t > t_min), t, torch.full_like(t, math.inf)) for t, valid in cands]
    )
    t, idx = ts.min(dim=0)
    return t, idx


def _generic_tangents(
    n: torch.Tensor, axis_vec: torch.Tensor, scale: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Tangents around an axis for surfaces without a closed-form parameterisation (caps, cones)."""
    nn_ = n / torch.linalg.norm(n, dim=-1, keepdim=True).clamp_min(1e-30)
    du = torch.linalg.cross(axis_vec.expand_as(nn_), nn_, dim=-1)
    small = torch.linalg.norm(du, dim=-1, keepdim=True) < 1e-6
    alt = torch.linalg.cross(
        torch.tensor([1.0, 0.0, 0.0], dtype=n.dtype, device=n.device).expand_as(nn_), nn_, dim=-1
    )
    du = torch.where(small, alt, du)
    du = du / torch.linalg.norm(du, dim=-1, keepdim=True).clamp_min(1e-30)
    dv = torch.linalg.cross(nn_, du, dim=-1)
    return du * scale, dv * scale


def intersect_sphere(o: torch.Tensor, d: torch.Tensor, radius: float, t_min: float = 0.0) -> ShapeHits:
    """Rays against the sphere ``|p| = radius`` (USD ``Sphere``)."""
    a = (d * d).sum(-1)
    b = (o * d).sum(-1)
    c = (o * o).sum(-1) - radius * radius
    t0, t1 = _quadratic(a, b, c)
    t = torch.where(t0 > t_min, t0, torch.where(t1 > t_min, t1, torch.full_like(t0, math.inf)))
    p = o + torch.nan_to_num(t, posinf=0.0)[:, None] * d
    return _sphere_surface(p, t, radius)


def _sphere_surface(p: torch.Tensor, t: torch.Tensor, radius: float) -> ShapeHits:
    x, y, z = p.unbind(-1)
    rho = torch.sqrt(x * x + z * z).clamp_min(1e-12 * max(radius, 1e-30))
    u = torch.atan2(x, z) / (2 * math.pi) + 0.5
    v = 0.5 + torch.asin((y / radius).clamp(-1, 1)) / math.pi
    dpdu = 2 * math.pi * torch.stack([z, torch.zeros_like(z), -x], -1)
    dpdv = math.pi * torch.stack([-y * x / rho, rho, -y * z / rho], -1)
    return ShapeHits(t, p, torch.stack([u, v], -1), dpdu, dpdv)


#: Cube faces: (axis index, sign, u axis, v axis) — upright texture seen from outside, +y up.
_CUBE_FACES = (
    (0, 1.0, (0, 0, -1), (0, 1, 0)),
    (0, -1.0, (0, 0, 1), (0, 1, 0)),
    (1, 1.0, (1, 0, 0), (0, 0, -1)),
    (1, -1.0, (1, 0, 0), (0, 0, 1)),
    (2, 1.0, (1, 0, 0), (0, 1, 0)),
    (2, -1.0, (-1, 0, 0), (0, 1, 0)),
)


def intersect_cube(o: torch.Tensor, d: torch.Tensor, size: float, t_min: float = 0.0) -> ShapeHits:
    """Rays against the axis-aligned cube of edge ``size`` centred on the origin (USD ``Cube``).

    Slab method (Kay & Kajiya 1986): the entry distance is the largest of the three near-slab
    distances, the exit the smallest far one; a ray starting inside takes the exit.
    """
    h = 0.5 * size
    inv = 1.0 / torch.where(d == 0, torch.full_like(d, 1e-30), d)
    ta = (-h - o) * inv
    tb = (h - o) * inv
    tn, an = torch.minimum(ta, tb).max(dim=-1)
    tf, af = torch.maximum(ta, tb).min(dim=-1)
    ok = tn <= tf
    use_near = tn > t_min
    t = torch.where(use_near, tn, tf)
    ax = torch.where(use_near, an, af)
    ok = ok & (t > t_min)
    t = torch.where(ok, t, torch.full_like(t, math.inf))
    p = o + torch.nan_to_num(t, posinf=0.0)[:, None] * d
    pa = p.gather(1, ax[:, None])[:, 0]
    face = ax * 2 + (pa < 0).long()
    table = torch.tensor(
        [[*(np.eye(3)[a] * sg), *ua, *va] for a, sg, ua, va in _CUBE_FACES], dtype=o.dtype, device=o.device
    )
    rows = table[face]
    normal, ua, va = rows[:, 0:3], rows[:, 3:6], rows[:, 6:9]
    u = (p * ua).sum(-1) / size + 0.5
    v = (p * va).sum(-1) / size + 0.5
    return ShapeHits(t, normal, torch.stack([u, v], -1), ua * size, va * size)


def bounding_radius(kind: str, params: dict) -> float:
    """Radius of a sphere about the object origin that holds the whole shape, object units."""
    if kind == "sphere":
        return float(params.get("radius", 1.0))
    if kind == "cube":
        return 0.5 * float(params.get("size", 2.0)) * math.sqrt(3.0)
    if kind == "plane":
        return 0.5 * math.hypot(float(params.get("width", 2.0)), float(params.get("length", 2.0)))
    if kind == "capsule":
        return float(params.get("radius", 0.5)) + 0.5 * float(params.get("height", 1.0))
    return math.hypot(float(params.get("radius", 1.0)), 0.5 * float(params.get("height", 2.0)))


def bounding_half_extents(kind: str, params: dict) -> tuple[float, float, float]:
    """Half sides ``(x, y, z)`` of a box about the object origin, along the object axes, that holds the whole
    shape, object units (a plane's is flat along its normal)."""
    axis = "XYZ".index(str(params.get("axis", "Z")).upper())
    if kind == "sphere":
        r = float(params.get("radius", 1.0))
        return (r, r, r)
    if kind == "cube":
        h = 0.5 * float(params.get("size", 2.0))
        return (h, h, h)
    if kind == "plane":
        _, u_axis, v_axis = _PLANE_AXES["XYZ"[axis]]
        half = [0.0, 0.0, 0.0]
        for direction, side in (
            (u_axis, float(params.get("width", 2.0))),
            (v_axis, float(params.get("length", 2.0))),
        ):
            half[int(np.argmax(np.abs(direction)))] = 0.5 * side
        return tuple(half)
    r = float(params.get("radius", 0.5 if kind == "capsule" else 1.0))
    h = 0.5 * float(params.get("height", 1.0 if kind == "capsule" else 2.0))
    half = [r, r, r]
    half[axis] = h + r if kind == "capsule" else h
    return tuple(half)


#: Plane tangents per axis: (normal, u axis along the width, v axis along the length); USD aligns
#: width with x for axis Z/Y and with z for axis X; length with y for axis Z/X and z for axis Y.
_PLANE_AXES = {
    "Z": ((0, 0, 1), (1, 0, 0), (0, 1, 0)),
    "Y": ((0, 1, 0), (1, 0, 0), (0, 0, -1)),
    "X": ((1, 0, 0), (0, 0, -1), (0, 1, 0)),
}


def intersect_plane(
    o: torch.Tensor,
    d: torch.Tensor,
    width: float,
    length: float,
    axis: str = "Z",
    double_sided: bool = True,
    t_min: float = 0.0,
) -> ShapeHits:
    """Rays against the rectangle ``width x length`` through the origin normal to ``axis`` (USD ``Plane``).

    A single-sided plane is hit only from the side its normal points to.
    """
    n_, ua_, va_ = (torch.tensor(v, dtype=o.dtype, device=o.device) for v in _PLANE_AXES[axis])
    dn = d @ n_
    safe = torch.where(dn == 0, torch.ones_like(dn), dn)
    t = -(o @ n_) / safe
    p = o + torch.nan_to_num(t, nan=0.0, posinf=0.0, neginf=0.0)[:, None] * d
    u = (p @ ua_) / width + 0.5
    v = (p @ va_) / length + 0.5
    valid = (dn != 0) & (u >= 0) & (u <= 1) & (v >= 0) & (v <= 1) & (t > t_min)
    if not double_sided:
        valid &= dn < 0
    t = torch.where(valid, t, torch.full_like(t, math.inf))
    n = n_.expand_as(p)
    return ShapeHits(t, n, torch.stack([u, v], -1), (ua_ * width).expand_as(p), (va_ * length).expand_as(p))


def intersect_cylinder(
    o: torch.Tensor, d: torch.Tensor, radius: float, height: float, axis: str = "Z", t_min: float = 0.0
) -> ShapeHits:
    """Rays against the capped cylinder of ``radius`` and ``height`` along ``axis`` (USD ``Cylinder``)."""
    o, d = _permute(o, axis), _permute(d, axis)
    h = 0.5 * height
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = o[:, 0] * d[:, 0] + o[:, 1] * d[:, 1]
    c = o[:, 0] ** 2 + o[:, 1] ** 2 - radius * radius
    t0, t1 = _quadratic(a, b, c)
    cands = []
    for tb in (t0, t1):
        z = o[:, 2] + torch.nan_to_num(tb, posinf=0.0) * d[:, 2]
        cands.append((tb, torch.isfinite(tb) & (z.abs() <= h)))
    for zc in (h, -h):
        safe = torch.where(d[:, 2] == 0, torch.ones_like(d[:, 2]), d[:, 2])
        tc = (zc - o[:, 2]) / safe
        p = o + torch.nan_to_num(tc, nan=0.0, posinf=0.0, neginf=0.0)[:, None] * d
        cands.append((tc, (d[:, 2] != 0) & (p[:, 0] ** 2 + p[:, 1] ** 2 <= radius * radius)))
    t, which = _nearest(cands, t_min)
    p = o + torch.nan_to_num(t, posinf=0.0)[:, None] * d
    body = which < 2
    zero = torch.zeros_like(t)
    n_body = torch.stack([p[:, 0], p[:, 1], zero], -1)
    n_cap = torch.stack([zero, zero, torch.where(which == 2, 1.0, -1.0).to(t.dtype)], -1)
    n = torch.where(body[:, None], n_body, n_cap)
    u = torch.where(body, torch.atan2(p[:, 1], p[:, 0]) / (2 * math.pi) + 0.5, p[:, 0] / (2 * radius) + 0.5)
    v = torch.where(body, p[:, 2] / height + 0.5, p[:, 1] / (2 * radius) + 0.5)
    du_b = 2 * math.pi * torch.stack([-p[:, 1], p[:, 0], zero], -1)
    dv_b = torch.stack([zero, zero, torch.full_like(t, height)], -1)
    ex = torch.tensor([2 * radius, 0.0, 0.0], dtype=o.dtype, device=o.device).expand_as(p)
    ey = torch.tensor([0.0, 2 * radius, 0.0], dtype=o.dtype, device=o.device).expand_as(p)
    ey = ey * torch.where(which == 2, 1.0, -1.0).to(t.dtype)[:, None]  # keep du x dv outward on both caps
    dpdu = torch.where(body[:, None], du_b, ex)
    dpdv = torch.where(body[:, None], dv_b, ey)
    return ShapeHits(
        t, _unpermute(n, axis), torch.stack([u, v], -1), _unpermute(dpdu, axis), _unpermute(dpdv, axis)
    )


def intersect_cone(
    o: torch.Tensor, d: torch.Tensor, radius: float, height: float, axis: str = "Z", t_min: float = 0.0
) -> ShapeHits:
    """Rays against the cone with apex at ``+height/2`` and a capped base of ``radius`` at ``-height/2``."""
    o, d = _permute(o, axis), _permute(d, axis)
    h = 0.5 * height
    k2 = (radius / height) ** 2
    w0 = h - o[:, 2]  # (apex height - z) at the origin; along the ray it changes by -d_z per unit t
    a = d[:, 0] ** 2 + d[:, 1] ** 2 - k2 * d[:, 2] ** 2
    b = o[:, 0] * d[:, 0] + o[:, 1] * d[:, 1] + k2 * w0 * d[:, 2]
    c = o[:, 0] ** 2 + o[:, 1] ** 2 - k2 * w0 * w0
    t0, t1 = _quadratic(a, b, c)
    cands = []
    for tb in (t0, t1):
        z = o[:, 2] + torch.nan_to_num(tb, posinf=0.0) * d[:, 2]
        cands.append((tb, torch.isfinite(tb) & (z <= h) & (z >= -h)))
    safe = torch.where(d[:, 2] == 0, torch.ones_like(d[:, 2]), d[:, 2])
    tc = (-h - o[:, 2]) / safe
    p = o + torch.nan_to_num(tc, nan=0.0, posinf=0.0, neginf=0.0)[:, None] * d
    cands.append((tc, (d[:, 2] != 0) & (p[:, 0] ** 2 + p[:, 1] ** 2 <= radius * radius)))
    t, which = _nearest(cands, t_min)
    p = o + torch.nan_to_num(t, posinf=0.0)[:, None] * d
    body = which < 2
    zero = torch.zeros_like(t)
    n_body = torch.stack([p[:, 0], p[:, 1], k2 * (h - p[:, 2])], -1)
    n_cap = torch.stack([zero, zero, -torch.ones_like(t)], -1)
    n = torch.where(body[:, None], n_body, n_cap)
    u = torch.where(body, torch.atan2(p[:, 1], p[:, 0]) / (2 * math.pi) + 0.5, p[:, 0] / (2 * radius) + 0.5)
    v = torch.where(body, p[:, 2] / height + 0.5, p[:, 1] / (2 * radius) + 0.5)
    axis_vec = torch.tensor([0.0, 0.0, 1.0], dtype=o.dtype, device=o.device)
    dpdu, dpdv = _generic_tangents(n, axis_vec, max(radius, height))
    return ShapeHits(
        t, _unpermute(n, axis), torch.stack([u, v], -1), _unpermute(dpdu, axis), _unpermute(dpdv, axis)
    )


def intersect_capsule(
    o: torch.Tensor, d: torch.Tensor, radius: float, height: float, axis: str = "Z", t_min: float = 0.0
) -> ShapeHits:
    """Rays against the capsule: an open cylinder of ``height`` and two hemispheres of ``radius``."""
    o, d = _permute(o, axis), _permute(d, axis)
    h = 0.5 * height
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = o[:, 0] * d[:, 0] + o[:, 1] * d[:, 1]
    c = o[:, 0] ** 2 + o[:, 1] ** 2 - radius * radius
    t0, t1 = _quadratic(a, b, c)
    cands = []
    for tb in (t0, t1):
        z = o[:, 2] + torch.nan_to_num(tb, posinf=0.0) * d[:, 2]
        cands.append((tb, torch.isfinite(tb) & (z.abs() <= h)))
    aa = (d * d).sum(-1)
    for zc in (h, -h):
        oc = o - torch.tensor([0.0, 0.0, zc], dtype=o.dtype, device=o.device)
        s0, s1 = _quadratic(aa, (oc * d).sum(-1), (oc * oc).sum(-1) - radius * radius)
        for ts in (s0, s1):
            z = o[:, 2] + torch.nan_to_num(ts, posinf=0.0) * d[:, 2]
            cands.append((ts, torch.isfinite(ts) & ((z >= h) if zc > 0 else (z <= -h))))
    t, which = _nearest(cands, t_min)
    p = o + torch.nan_to_num(t, posinf=0.0)[:, None] * d
    zero = torch.zeros_like(t)
    zc = torch.where(
        which < 2, p[:, 2], torch.where(which < 4, torch.full_like(t, h), torch.full_like(t, -h))
    )
    n = torch.stack([p[:, 0], p[:, 1], p[:, 2] - zc], -1)
    n = torch.where((which < 2)[:, None], torch.stack([p[:, 0], p[:, 1], zero], -1), n)
    u = torch.atan2(p[:, 1], p[:, 0]) / (2 * math.pi) + 0.5
    v = (p[:, 2] + h + radius) / (height + 2 * radius)
    axis_vec = torch.tensor([0.0, 0.0, 1.0], dtype=o.dtype, device=o.device)
    dpdu, dpdv = _generic_tangents(n, axis_vec, max(radius, height))
    return ShapeHits(
        t, _unpermute(n, axis), torch.stack([u, v], -1), _unpermute(dpdu, axis), _unpermute(dpdv, axis)
    )


#: Shape kinds handled here.
ANALYTIC_KINDS = ("sphere", "cube", "plane", "cylinder", "cone", "capsule")


def intersect_shape(
    kind: str, params: dict, o: torch.Tensor, d: torch.Tensor, t_min: float = 0.0
) -> ShapeHits:
    """Dispatch on the USD shape ``kind`` with its ``params`` (object units; USD fallbacks)."""
    axis = str(params.get("axis", "Z")).upper()
    if kind == "sphere":
        return intersect_sphere(o, d, float(params.get("radius", 1.0)), t_min)
    if kind == "cube":
        return intersect_cube(o, d, float(params.get("size", 2.0)), t_min)
    if kind == "plane":
        return intersect_plane(
            o,
            d,
            float(params.get("width", 2.0)),
            float(params.get("length", 2.0)),
            axis,
            bool(params.get("double_sided", True)),
            t_min,
        )
    if kind == "cylinder":
        return intersect_cylinder(
            o, d, float(params.get("radius", 1.0)), float(params.get("height", 2.0)), axis, t_min
        )
    if kind == "cone":
        return intersect_cone(
            o, d, float(params.get("radius", 1.0)), float(params.get("height", 2.0)), axis, t_min
        )
    if kind == "capsule":
        return intersect_capsule(
            o, d, float(params.get("radius", 0.5)), float(params.get("height", 1.0)), axis, t_min
        )
    raise ValueError(f"not an analytic shape: {kind!r}")
