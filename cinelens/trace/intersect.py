"""Ray-scene intersection: nearest hits of world rays, and shadow-ray transmittance.

Analytic shapes are intersected one primitive at a time over the whole batch, in object space
(:mod:`cinelens.trace.shapes`), after a bounding-sphere test picks the rays that can reach them;
meshes and patches go through one Embree BVH (:mod:`cinelens.trace.meshes`) and their hits are
completed from the flat triangle tables of :mod:`cinelens.trace.compile`. The slow twin is
``tests.reference.trace.reference_intersect``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from cinelens.scene.types import Texture
from cinelens.trace.compile import SceneTables
from cinelens.trace.shapes import intersect_shape


def normalize(v: torch.Tensor) -> torch.Tensor:
    """Unit vectors along the last axis (zero vectors stay zero)."""
    return v / torch.linalg.norm(v, dim=-1, keepdim=True).clamp_min(1e-30)


@dataclass
class Hits:
    """Nearest hits of a batch of world rays.

    ``prim`` is the primitive index (-1: miss); ``t`` the distance (mm, inf on miss); ``p`` world
    points; ``ng`` unit geometric normals (outward); ``ns`` unit shading normals; ``uv``;
    ``dpdu``/``dpdv`` world tangents; ``tri``/``bary`` the triangle and barycentrics of mesh hits.
    """

    t: torch.Tensor
    prim: torch.Tensor
    p: torch.Tensor
    ng: torch.Tensor
    ns: torch.Tensor
    uv: torch.Tensor
    dpdu: torch.Tensor
    dpdv: torch.Tensor
    tri: torch.Tensor
    bary: torch.Tensor


def intersect(scene: SceneTables, o: torch.Tensor, d: torch.Tensor) -> Hits:
    """Nearest hits of world rays ``o + t d`` (``d`` unit), (N, 3) each, against every primitive."""
    n = o.shape[0]
    dev = o.device
    inf = torch.full((n,), math.inf, device=dev)
    t = inf.clone()
    prim = torch.full((n,), -1, dtype=torch.int64, device=dev)
    z3 = torch.zeros(n, 3, device=dev)
    ng, uv, dpdu, dpdv = z3.clone(), torch.zeros(n, 2, device=dev), z3.clone(), z3.clone()
    source = _common_origin(o) if len(scene.analytic) > 1 else None
    coned = cone_candidates(scene, source, d) if source is not None else {}
    for i in scene.analytic:
        P = scene.prims[i]
        cand = _candidates(scene, i, coned.get(i), o, d, t)
        if cand.numel() == 0:
            continue
        Minv = scene.object_from_world[i]
        oc, dc = o[cand], d[cand]
        h = intersect_shape(P.kind, P.params, oc @ Minv[:3, :3].T + Minv[:3, 3], dc @ Minv[:3, :3].T)
        better = h.t < t[cand]
        if not bool(better.any()):
            continue
        sel = cand[better]
        M = scene.world_from_object[i]
        t[sel] = h.t[better]
        prim[sel] = i
        ng[sel] = h.normal[better] @ Minv[:3, :3]  # n_world = Minv^T n
        uv[sel] = h.uv[better]
        dpdu[sel] = h.dpdu[better] @ M[:3, :3].T
        dpdv[sel] = h.dpdv[better] @ M[:3, :3].T
    tri = torch.full((n,), -1, dtype=torch.int64, device=dev)
    bary = torch.zeros(n, 2, device=dev)
    ns = ng
    tables = scene.mesh_tables
    if tables is not None:
        r = scene.meshes.intersect(o, d)
        mt = torch.as_tensor(r["t"], dtype=torch.float32, device=dev)
        better = mt < t
        if bool(better.any()):
            sel = torch.nonzero(better).flatten()
            geom = torch.as_tensor(r["geom"], device=dev)[sel]
            gt = tables.tri_offset[geom] + torch.as_tensor(r["tri"], device=dev)[sel]
            bu = torch.as_tensor(r["u"], dtype=torch.float32, device=dev)[sel]
            bv = torch.as_tensor(r["v"], dtype=torch.float32, device=dev)[sel]
            V = tables.tri_world[gt]
            e1, e2 = V[:, 1] - V[:, 0], V[:, 2] - V[:, 0]
            ngm = torch.linalg.cross(e1, e2, dim=-1)
            w = torch.stack([1 - bu - bv, bu, bv], -1)
            T = tables.tri_uv[gt]
            uvm = (w[:, :, None] * T).sum(1)
            du1, du2 = T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]
            det = du1[:, 0] * du2[:, 1] - du1[:, 1] * du2[:, 0]
            ok = det.abs() > 1e-12
            sdet = torch.where(ok, det, torch.ones_like(det))
            pu = (du2[:, 1:2] * e1 - du1[:, 1:2] * e2) / sdet[:, None]
            pv = (-du2[:, 0:1] * e1 + du1[:, 0:1] * e2) / sdet[:, None]
            pu = torch.where(ok[:, None], pu, e1)
            pv = torch.where(ok[:, None], pv, e2)
            nsm = (w[:, :, None] * tables.tri_normal[gt]).sum(1)
            nsm = torch.where(tables.tri_has_n[gt][:, None], nsm, ngm)
            t = t.clone()
            t[sel] = mt[sel]
            prim = prim.clone()
            prim[sel] = tables.geom_prim[geom]
            ng = ng.clone()
            ng[sel] = ngm
            uv = uv.clone()
            uv[sel] = uvm
            dpdu = dpdu.clone()
            dpdu[sel] = pu
            dpdv = dpdv.clone()
            dpdv[sel] = pv
            ns = ng.clone()
            ns[sel] = nsm
            tri[sel] = gt
            bary[sel] = torch.stack([bu, bv], -1)
    ng = normalize(ng)
    ns = normalize(ns) if ns is not ng else ng
    p = o + torch.nan_to_num(t, posinf=0.0)[:, None] * d
    return Hits(t, prim, p, ng, ns, uv, dpdu, dpdv, tri, bary)


def bound_candidates(
    scene: SceneTables, i: int, o: torch.Tensor, d: torch.Tensor, t_max: torch.Tensor
) -> torch.Tensor:
    """Indices of the rays that meet primitive ``i``'s bounding box (where it has one,
    :attr:`SceneTables.boxes`) or bounding sphere before ``t_max``."""
    box = scene.boxes.get(i)
    if box is not None:
        return _box_candidates(box, o, d, t_max)
    c, r = scene.bounds[i]
    oc = o - c
    b = (oc * d).sum(-1)
    cc = (oc * oc).sum(-1) - r * r
    disc = b * b - cc
    sq = torch.sqrt(disc.clamp_min(0))
    ok = (disc >= 0) & (-b + sq > 0) & (-b - sq < t_max)
    return torch.nonzero(ok).flatten()


def _candidates(scene: SceneTables, i: int, coned, o: torch.Tensor, d: torch.Tensor, t_max: torch.Tensor):
    """Indices of the rays that may meet primitive ``i`` before ``t_max``: of those its cone cull kept
    (``coned``, :func:`cone_candidates`), the ones that also meet its box where it has one; without a cone
    cull, :func:`bound_candidates`."""
    if coned is None:
        return bound_candidates(scene, i, o, d, t_max)
    box = scene.boxes.get(i)
    if box is None or coned.numel() == 0:
        return coned
    return coned.index_select(0, _box_candidates(box, o[coned], d[coned], t_max[coned]))


def _box_candidates(box, o: torch.Tensor, d: torch.Tensor, t_max: torch.Tensor) -> torch.Tensor:
    """Indices of the rays ``o + t d`` that meet the box ``(lo, hi)`` for some ``0 < t < t_max`` (the slab
    test; a ray parallel to a slab and inside it is not cut by it: ``fmin`` / ``fmax`` ignore the NaN of
    ``0 * inf``, and the box is padded so that a ray on the shape is never exactly on its boundary)."""
    lo, hi = box
    inv = 1.0 / d
    t0 = (lo - o).mul_(inv)
    t1 = (hi - o).mul_(inv)
    near = torch.fmin(t0, t1).amax(-1)
    far = torch.fmax(t0, t1).amin(-1)
    ok = (far >= near) & (far > 0) & (near < t_max)
    return torch.nonzero(ok).flatten()


#: Rays x shapes the point-light cull tests at a time (bounds its (rays, shapes) temporaries).
CONE_CULL_ELEMENTS = 1 << 23


def cone_candidates(
    scene: SceneTables, point: torch.Tensor, u: torch.Tensor, reach: torch.Tensor | None = None
) -> dict[int, torch.Tensor]:
    """For segments that start at one ``point`` (3,) and go along unit directions ``u`` (N, 3) for
    ``reach`` (N,) (None: without end): the indices of those that may meet each analytic shape,
    ``{shape: (m,) indices}``, for the shapes whose bounding sphere does not hold the point (the others
    are left to be culled ray by ray, :func:`bound_candidates`).

    A shape's bounding sphere (centre ``c``, radius ``r``) can be met only by the segments whose direction
    lies within the cone of half-angle ``asin(r / |c - p|)`` about ``c - p`` and that reach at least
    ``|c - p| - r``: one product of the directions with the shapes' (a matrix product over all shapes at
    once) instead of a sphere test per shape. The sphere is padded (by 1e-3 of its radius and 1e-3 mm)
    so that float32 rounding never drops a segment that meets it. A pin-hole camera's rays start at
    its centre; a point light's shadow rays all end at the light (seen from it, they start there)."""
    shapes = [i for i in scene.analytic if i in scene.bounds]
    out: dict[int, torch.Tensor] = {}
    if not shapes or u.shape[0] == 0:
        return out
    centres = torch.stack([scene.bounds[i][0] for i in shapes]).to(u.dtype)
    radii = torch.tensor([scene.bounds[i][1] for i in shapes], dtype=u.dtype, device=u.device)
    radii = radii * 1.001 + 1e-3
    a = centres - point
    a_len = torch.linalg.norm(a, dim=-1)
    keep = [k for k, ok in enumerate((a_len > radii).tolist()) if ok]
    if not keep:
        return out
    kk = torch.tensor(keep, device=u.device)
    a_len, radii = a_len.index_select(0, kk), radii.index_select(0, kk)
    axis = a.index_select(0, kk) / a_len[:, None]
    sin = radii / a_len
    cos = torch.sqrt((1.0 - sin * sin).clamp_min(0.0)) - 1e-6
    near = a_len - radii
    step = max(1, CONE_CULL_ELEMENTS // max(1, u.shape[0]))
    for g0 in range(0, len(keep), step):
        g1 = min(g0 + step, len(keep))
        inside = u @ axis[g0:g1].T >= cos[g0:g1]
        if reach is not None:
            inside &= reach[:, None] >= near[g0:g1]
        inside = inside.T.contiguous()  # (shapes, rays): a shape's rays are one row
        for n, k in enumerate(range(g0, g1)):
            out[shapes[keep[k]]] = torch.nonzero(inside[n]).flatten()
    return out


def point_light_candidates(
    scene: SceneTables, o: torch.Tensor, light: torch.Tensor
) -> dict[int, torch.Tensor]:
    """For shadow rays from ``o`` (N, 3) to one point ``light`` (3,): the indices of the rays that may meet
    each analytic shape (:func:`cone_candidates`, the segments seen from the light)."""
    q = o - light
    dist = torch.linalg.norm(q, dim=-1)
    return cone_candidates(scene, light, q / dist.clamp_min(1e-20)[:, None], dist)


def _common_origin(o: torch.Tensor) -> torch.Tensor | None:
    """The one point every ray starts from (a pin-hole camera's rays), or None."""
    if o.shape[0] < 2 or not bool((o == o[0]).all()):
        return None
    return o[0]


def transmittance(
    scene: SceneTables,
    o: torch.Tensor,
    d: torch.Tensor,
    dist: torch.Tensor,
    light: torch.Tensor | None = None,
) -> torch.Tensor:
    """Fraction of light passing ``o + t d`` for ``0 < t < dist`` (shadow rays), (N,).

    Opaque surfaces block the ray. An analytic shape whose material has a constant
    ``opacity < 1`` lets ``1 - opacity`` through (once per shape, without refraction: the
    classic filtered shadow of Whitted-style tracers); meshes and textured opacity block.
    With ``light`` (3,), every ray goes to that point (a point light's shadow rays): the shapes are
    culled for all rays at once (:func:`point_light_candidates`).
    """
    trans = torch.ones(o.shape[0], dtype=o.dtype, device=o.device)
    coned = point_light_candidates(scene, o, light) if light is not None else {}
    for i in scene.analytic:
        P = scene.prims[i]
        cand = _candidates(scene, i, coned.get(i), o, d, dist)
        if cand.numel() == 0:
            continue
        Minv = scene.object_from_world[i]
        oc, dc = o[cand], d[cand]
        h = intersect_shape(P.kind, P.params, oc @ Minv[:3, :3].T + Minv[:3, 3], dc @ Minv[:3, :3].T)
        op = P.material.opacity
        through = 0.0 if isinstance(op, Texture) else min(max(1.0 - float(op), 0.0), 1.0)
        trans[cand] = torch.where(h.t < dist[cand], trans[cand] * through, trans[cand])
    if scene.mesh_tables is not None:
        occ = torch.as_tensor(scene.meshes.occluded(o, d, dist), device=o.device)
        trans = torch.where(occ, torch.zeros_like(trans), trans)
    return trans
