"""A frame's scene as device tables: what the intersector, the shader and the motion pass read.

:func:`compile_scene` checks the primitives, then turns them into tensors on the tracer's device
once per frame: per-primitive world <-> object matrices and bounding spheres of the analytic
shapes, one Embree BVH with flat per-triangle tables (world corners, shading normals, uv) for
meshes and patches, the surface-id table, the sample points of every light and the texture
cache.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from cinelens.errors import ShotError
from cinelens.scene.types import Frame, Light, Primitive
from cinelens.trace.meshes import EmbreeMeshes
from cinelens.trace.settings import TraceSettings
from cinelens.trace.shapes import ANALYTIC_KINDS, bounding_half_extents, bounding_radius
from cinelens.trace.texture import TextureCache


def matrix_tensor(m, device) -> torch.Tensor:
    """A matrix (or any array) as a float32 tensor on ``device``, through float64."""
    return torch.as_tensor(np.asarray(m, np.float64), dtype=torch.float32, device=device)


@dataclass
class MeshTables:
    """Every triangle of the scene's meshes and patches, concatenated in Embree's geometry order.

    Attributes
    ----------
    tri_offset : torch.Tensor, (G,) int64
        Index of each geometry's first triangle in the flat tables.
    tri_world : torch.Tensor, (T, 3, 3)
        Triangle corners in world mm at the frame time.
    tri_normal : torch.Tensor, (T, 3, 3)
        World shading normals at the corners (zeros where the mesh has none).
    tri_has_n : torch.Tensor, (T,) bool
        Whether the triangle has authored normals.
    tri_uv : torch.Tensor, (T, 3, 2)
        Corner uv (the unit triangle's where the mesh has none).
    geom_prim : torch.Tensor, (G,)
        Primitive index of each geometry.
    """

    tri_offset: torch.Tensor
    tri_world: torch.Tensor
    tri_normal: torch.Tensor
    tri_has_n: torch.Tensor
    tri_uv: torch.Tensor
    geom_prim: torch.Tensor


@dataclass
class LightPoints:
    """A light's shadow-ray targets: world points (K, 3), or the direction to it when ``distant``,
    and their weights (K,)."""

    points: torch.Tensor
    weights: torch.Tensor
    distant: bool


@dataclass
class SceneTables:
    """A frame's scene on the tracer's device.

    Attributes
    ----------
    prims : list[Primitive]
        The scene's primitives; their index is the ``prim`` of a hit.
    analytic : list[int]
        Indices of the analytic shapes (intersected one at a time over the batch).
    world_from_object, object_from_world : list[torch.Tensor]
        (4, 4) matrices per primitive.
    bounds : dict[int, tuple[torch.Tensor, float]]
        World centre (3,) and radius (mm) of a sphere around each analytic shape.
    boxes : dict[int, tuple[torch.Tensor, torch.Tensor]]
        World corners ``(lo (3,), hi (3,))`` mm of an axis-aligned box around each analytic shape that it
        holds much more tightly than its sphere (a cube, a plane, a long cylinder): rays are culled against
        the box instead.
    meshes : EmbreeMeshes or None
        The BVH of the meshes and patches.
    mesh_tables : MeshTables or None
        Their flat triangle tables (None when the scene has no triangle).
    surface_ids : torch.Tensor, (P,) int32
        Stable surface id of each primitive.
    lights : list[Light]
    light_points : list[LightPoints]
        The shadow-ray targets of each light.
    background : numpy.ndarray, (3,)
        Radiance of rays that hit nothing.
    textures : TextureCache
    """

    prims: list[Primitive]
    analytic: list[int]
    world_from_object: list[torch.Tensor]
    object_from_world: list[torch.Tensor]
    bounds: dict[int, tuple[torch.Tensor, float]]
    boxes: dict[int, tuple[torch.Tensor, torch.Tensor]]
    meshes: EmbreeMeshes | None
    mesh_tables: MeshTables | None
    surface_ids: torch.Tensor
    lights: list[Light]
    light_points: list[LightPoints]
    background: np.ndarray
    textures: TextureCache


def check_primitives(prims: list[Primitive]) -> None:
    """Raise :class:`~cinelens.errors.ShotError` for a shape kind or a transform the tracer cannot use."""
    for p in prims:
        if p.kind not in (*ANALYTIC_KINDS, "mesh", "patch"):
            raise ShotError(f"{p.path}: unsupported shape kind {p.kind!r}")
    for p in prims:
        M = np.asarray(p.world_from_object, np.float64)
        if M.shape != (4, 4) or not np.all(np.isfinite(M)) or abs(np.linalg.det(M[:3, :3])) < 1e-300:
            raise ShotError(f"{p.path}: world_from_object must be a finite invertible 4x4 matrix")


#: A shape is culled against its world box instead of its bounding sphere where the box's volume is under
#: this fraction of the sphere's (the box test costs a little more per ray than the sphere's).
BOX_CULL_FRACTION = 0.5


def _world_box(M: np.ndarray, half, radius: float):
    """The world axis-aligned box ``(lo, hi)`` (3,) mm around an object box of half sides ``half`` under
    ``M`` (4, 4), padded by 1e-4 of the bounding ``radius`` (and 1e-3 mm) so that no ray on the shape
    meets the box's boundary only; None where the sphere of ``radius`` is nearly as tight."""
    h = np.asarray(half, np.float64)
    extent = np.abs(M[:3, :3]) @ h  # the box's half sides in world axes
    pad = 1e-4 * radius + 1e-3
    if np.prod(2.0 * (extent + pad)) >= BOX_CULL_FRACTION * (4.0 / 3.0) * math.pi * radius**3:
        return None
    c = M[:3, 3]
    return c - extent - pad, c + extent + pad


def compile_scene(frame: Frame, settings: TraceSettings, device: torch.device) -> SceneTables:
    """The tables of ``frame``'s scene on ``device``; ShotError for a primitive the tracer cannot use."""
    textures = TextureCache(device)
    prims = list(frame.scene.primitives)
    check_primitives(prims)
    analytic = [i for i, p in enumerate(prims) if p.kind in ANALYTIC_KINDS]
    world_from_object = [matrix_tensor(p.world_from_object, device) for p in prims]
    object_from_world = [
        matrix_tensor(np.linalg.inv(np.asarray(p.world_from_object, np.float64)), device) for p in prims
    ]
    bounds, boxes = {}, {}
    for i in analytic:
        M = np.asarray(prims[i].world_from_object, np.float64)
        r = bounding_radius(prims[i].kind, prims[i].params) * np.linalg.norm(M[:3, :3], 2)
        bounds[i] = (torch.as_tensor(M[:3, 3], dtype=torch.float32, device=device), float(r) * 1.0001)
        box = _world_box(M, bounding_half_extents(prims[i].kind, prims[i].params), r)
        if box is not None:
            boxes[i] = tuple(torch.as_tensor(v, dtype=torch.float32, device=device) for v in box)
    meshes = (
        EmbreeMeshes(prims, settings.patch_resolution)
        if any(p.kind in ("mesh", "patch") for p in prims)
        else None
    )
    surface_ids = torch.tensor([p.surface_id for p in prims] or [0], dtype=torch.int32, device=device)
    lights = list(frame.scene.lights)
    return SceneTables(
        prims=prims,
        analytic=analytic,
        world_from_object=world_from_object,
        object_from_world=object_from_world,
        bounds=bounds,
        boxes=boxes,
        meshes=meshes,
        mesh_tables=mesh_tables(meshes, prims, device),
        surface_ids=surface_ids,
        lights=lights,
        light_points=[light_points(L, settings.light_samples, device) for L in lights],
        background=np.asarray(frame.scene.background, np.float64),
        textures=textures,
    )


def mesh_tables(
    meshes: EmbreeMeshes | None, prims: list[Primitive], device: torch.device
) -> MeshTables | None:
    """Flat per-triangle tables of the BVH's geometries (None when it holds no triangle)."""
    if meshes is None or len(meshes) == 0:
        return None
    offs, off = [], 0
    wtri, nrm, uvs, has_n = [], [], [], []
    for g, wp in zip(meshes.geoms, meshes.world_points, strict=True):
        offs.append(off)
        off += len(g.triangles)
        wtri.append(wp[g.triangles])
        prim = prims[g.prim_index]
        if g.normals is not None:
            Minv = np.linalg.inv(np.asarray(prim.world_from_object, np.float64))
            nrm.append(g.normals @ Minv[:3, :3])  # n_world = Minv^T n (row vectors: n @ Minv)
            has_n.append(np.ones(len(g.triangles), bool))
        else:
            nrm.append(np.zeros((len(g.triangles), 3, 3)))
            has_n.append(np.zeros(len(g.triangles), bool))
        if g.uv is not None:
            uvs.append(g.uv)
        else:
            uvs.append(
                np.broadcast_to(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]), (len(g.triangles), 3, 2))
            )
    return MeshTables(
        tri_offset=torch.tensor(offs, dtype=torch.int64, device=device),
        tri_world=torch.as_tensor(np.concatenate(wtri), dtype=torch.float32, device=device),
        tri_normal=torch.as_tensor(np.concatenate(nrm), dtype=torch.float32, device=device),
        tri_has_n=torch.as_tensor(np.concatenate(has_n), device=device),
        tri_uv=torch.as_tensor(np.concatenate(uvs), dtype=torch.float32, device=device),
        geom_prim=torch.as_tensor(meshes.prim_of_geom, device=device),
    )


def light_points(L: Light, light_samples: int, device: torch.device) -> LightPoints:
    """A light's shadow-ray targets.

    A distant light is one direction (towards the light). A rect light is a stratified
    ``k x k`` grid over its area, a sphere light ``k^2`` points on a Fibonacci spiral over its
    surface (``k = round(sqrt(light_samples))``); any other light is its position. The weights
    are equal and sum to 1.
    """
    M = np.asarray(L.world_from_light, np.float64)
    if L.kind == "distant":
        return LightPoints(
            matrix_tensor(-L.direction[None, :], device)[:, :3].reshape(1, 3),
            torch.ones(1, device=device),
            True,
        )
    k = max(1, round(math.sqrt(light_samples)))
    g = (np.arange(k) + 0.5) / k
    if L.kind == "rect" and (L.width_mm > 0 or L.height_mm > 0):
        # Light-space rect in z = 0, centred; widths in world mm (scale folded by shot/).
        gx, gy = np.meshgrid((g - 0.5) * L.width_mm, (g - 0.5) * L.height_mm)
        loc = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], -1)
        lx = M[:3, 0] / np.linalg.norm(M[:3, 0])
        ly = M[:3, 1] / np.linalg.norm(M[:3, 1])
        pts = M[:3, 3] + loc[:, :1] * lx + loc[:, 1:2] * ly
    elif L.kind == "sphere" and L.radius_mm > 0:
        n = k * k
        i = np.arange(n) + 0.5
        z = 1 - 2 * i / n
        phi = math.pi * (1 + 5**0.5) * i
        r = np.sqrt(1 - z * z)
        pts = M[:3, 3] + L.radius_mm * np.stack([r * np.cos(phi), r * np.sin(phi), z], -1)
    else:
        pts = M[:3, 3][None, :]
    w = np.full(len(pts), 1.0 / len(pts))
    return LightPoints(
        matrix_tensor(pts, device), torch.as_tensor(w, dtype=torch.float32, device=device), False
    )
