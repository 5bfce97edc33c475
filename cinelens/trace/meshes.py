"""Triangle meshes and NURBS patches through Embree (``embreex``).

Meshes (and patches, tessellated on a parametric grid) are transformed to world millimetres at
the frame time and put into one Embree scene; ``geomID`` maps back to the primitive. Embree
works in float32 on the CPU: rays from another device are copied there and the hits copied back.

Embree's hit parameters ``(u, v)`` are barycentric: ``p = (1 - u - v) p0 + u p1 + v p2``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh

from cinelens.errors import ShotError
from cinelens.scene.types import MeshData, PatchData, Primitive


def _transform_points(M: np.ndarray, p: np.ndarray) -> np.ndarray:
    M = np.asarray(M, np.float64)
    return p @ M[:3, :3].T + M[:3, 3]


@dataclass
class MeshGeometry:
    """One primitive's triangles as handed to Embree.

    Attributes
    ----------
    prim_index : int
        Index of the primitive in ``Scene.primitives``.
    points_obj : numpy.ndarray, (P, 3)
        Object-space points at the frame time.
    triangles : numpy.ndarray, (T, 3) int
    normals : numpy.ndarray or None, (T, 3, 3) object-space corner normals
    uv : numpy.ndarray or None, (T, 3, 2)
    points_open, points_close : numpy.ndarray, (P, 3) object-space points at shutter open / close
    """

    prim_index: int
    points_obj: np.ndarray
    triangles: np.ndarray
    normals: np.ndarray | None
    uv: np.ndarray | None
    points_open: np.ndarray
    points_close: np.ndarray


def nurbs_basis(knots: np.ndarray, order: int, n_ctrl: int, t: np.ndarray) -> np.ndarray:
    """B-spline basis functions (Cox-de Boor), float64, shape (len(t), n_ctrl)."""
    knots = np.asarray(knots, np.float64)
    t = np.asarray(t, np.float64)
    k = order
    # Degree-0 basis; the last non-empty span is closed on the right so t = t_max is covered.
    B = np.zeros((t.size, len(knots) - 1))
    for i in range(len(knots) - 1):
        B[:, i] = (knots[i] <= t) & (t < knots[i + 1])
    last = np.nonzero(knots[1:] > knots[:-1])[0][-1]
    B[t >= knots[last + 1], last] = 1.0
    for p in range(1, k):
        Bn = np.zeros((t.size, len(knots) - 1 - p))
        for i in range(len(knots) - 1 - p):
            d1 = knots[i + p] - knots[i]
            d2 = knots[i + p + 1] - knots[i + 1]
            a = (t - knots[i]) / d1 * B[:, i] if d1 > 0 else 0.0
            b = (knots[i + p + 1] - t) / d2 * B[:, i + 1] if d2 > 0 else 0.0
            Bn[:, i] = a + b
        B = Bn
    return B[:, :n_ctrl]


def tessellate_patch(
    patch: PatchData, path: str = "", resolution: int = 48
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Evaluate a NURBS patch on a ``resolution x resolution`` parametric grid.

    Returns
    -------
    points : (R*R, 3) object-space points; triangles : (2 (R-1)^2, 3); uv : (T, 3, 2) normalised
    parameters in [0, 1]^2 (u along the patch's u, v along its v).
    """
    nu, nv, ku, kv = int(patch.u_count), int(patch.v_count), int(patch.u_order), int(patch.v_order)
    P = np.asarray(patch.points, np.float64).reshape(nv, nu, 3)
    if len(patch.u_knots) != nu + ku or len(patch.v_knots) != nv + kv:
        raise ShotError(
            f"{path}: NurbsPatch knots: expected {nu + ku} u knots and {nv + kv} v knots, got "
            f"{len(patch.u_knots)} and {len(patch.v_knots)}"
        )
    ur = patch.u_range or (patch.u_knots[ku - 1], patch.u_knots[nu])
    vr = patch.v_range or (patch.v_knots[kv - 1], patch.v_knots[nv])
    us = np.linspace(ur[0], ur[1], resolution)
    vs = np.linspace(vr[0], vr[1], resolution)
    Bu = nurbs_basis(patch.u_knots, ku, nu, us)  # (R, nu)
    Bv = nurbs_basis(patch.v_knots, kv, nv, vs)  # (R, nv)
    w = np.ones((nv, nu)) if patch.weights is None else np.asarray(patch.weights, np.float64).reshape(nv, nu)
    num = np.einsum("iv,ju,vuc->ijc", Bv, Bu, P * w[..., None])
    den = np.einsum("iv,ju,vu->ij", Bv, Bu, w)
    pts = (num / den[..., None]).reshape(-1, 3)
    R = resolution
    idx = np.arange(R * R).reshape(R, R)  # [v, u]
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    tris = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]).astype(np.int64)
    gu, gv = np.meshgrid(np.linspace(0, 1, R), np.linspace(0, 1, R))
    st = np.stack([gu.ravel(), gv.ravel()], -1)
    return pts, tris, st[tris]


def mesh_geometry(prim: Primitive, index: int, patch_resolution: int = 48) -> MeshGeometry:
    """The triangles of a ``mesh`` or ``patch`` primitive, checked."""
    if prim.kind == "patch":
        if prim.patch is None:
            raise ShotError(f"{prim.path}: patch primitive without patch data")
        pts, tris, uv = tessellate_patch(prim.patch, prim.path, patch_resolution)
        return MeshGeometry(index, pts, tris, None, uv, pts, pts)
    m: MeshData | None = prim.mesh
    if m is None:
        raise ShotError(f"{prim.path}: mesh primitive without mesh data")
    pts = np.asarray(m.points, np.float64)
    tris = np.asarray(m.triangles, np.int64)
    if tris.ndim != 2 or tris.shape[1] != 3 or (tris.size and (tris.min() < 0 or tris.max() >= len(pts))):
        raise ShotError(f"{prim.path}: mesh triangles must be (T, 3) indices into {len(pts)} points")
    po = pts if m.points_open is None else np.asarray(m.points_open, np.float64)
    pc = pts if m.points_close is None else np.asarray(m.points_close, np.float64)
    return MeshGeometry(
        index,
        pts,
        tris,
        None if m.normals is None else np.asarray(m.normals, np.float64),
        None if m.uv is None else np.asarray(m.uv, np.float64),
        po,
        pc,
    )


class EmbreeMeshes:
    """All mesh-like primitives of a scene in one Embree BVH (world mm, frame time)."""

    def __init__(self, prims: list[Primitive], patch_resolution: int = 48):
        self.geoms: list[MeshGeometry] = []
        self.scene = rtcore_scene.EmbreeScene()
        self.world_points: list[np.ndarray] = []
        for i, prim in enumerate(prims):
            if prim.kind not in ("mesh", "patch"):
                continue
            g = mesh_geometry(prim, i, patch_resolution)
            if len(g.triangles) == 0:
                continue
            wp = _transform_points(prim.world_from_object, g.points_obj)
            TriangleMesh(self.scene, wp.astype(np.float32), g.triangles.astype(np.int32))
            self.geoms.append(g)
            self.world_points.append(wp)
        self.prim_of_geom = np.array([g.prim_index for g in self.geoms], np.int64)

    def __len__(self) -> int:
        return len(self.geoms)

    def intersect(self, o: torch.Tensor, d: torch.Tensor) -> dict[str, np.ndarray]:
        """Nearest hits: ``t`` (inf on miss), ``geom`` (-1 on miss), ``tri``, barycentric ``u``, ``v``."""
        on = np.ascontiguousarray(o.detach().to("cpu", torch.float32).numpy())
        dn = np.ascontiguousarray(d.detach().to("cpu", torch.float32).numpy())
        r = self.scene.run(on, dn, output=1)
        geom = r["geomID"].astype(np.int64)
        t = np.where(geom >= 0, r["tfar"].astype(np.float64), np.inf)
        return {"t": t, "geom": geom, "tri": r["primID"].astype(np.int64), "u": r["u"], "v": r["v"]}

    def occluded(self, o: torch.Tensor, d: torch.Tensor, dist: torch.Tensor) -> np.ndarray:
        """True where something lies on the ray before ``dist``."""
        on = np.ascontiguousarray(o.detach().to("cpu", torch.float32).numpy())
        dn = np.ascontiguousarray(d.detach().to("cpu", torch.float32).numpy())
        dd = np.ascontiguousarray(dist.detach().to("cpu", torch.float32).numpy())
        return self.scene.run(on, dn, dists=dd, query="OCCLUDED") >= 0
