"""Motion over the shutter: where each primary hit is at shutter open and close, and its film motion.

A hit on a rigid primitive moves with the primitive's transform (its object-space point mapped
by the open and close matrices); a hit on a deforming mesh follows its triangle's corners
(the same barycentrics on the open and close points). The film motion vector is the difference
of the two points' projections through the camera at shutter open and close.
"""

from __future__ import annotations

import numpy as np
import torch

from cinelens.scene.types import Frame
from cinelens.trace.compile import SceneTables, matrix_tensor
from cinelens.trace.intersect import Hits


def shutter_points(scene: SceneTables, hits: Hits) -> tuple[torch.Tensor, torch.Tensor]:
    """World points of the primary hits at shutter open and close, (N, 3) each."""
    device = hits.p.device
    p_open = hits.p.clone()
    p_close = hits.p.clone()
    for i in torch.unique(hits.prim).tolist():
        if i < 0:
            continue
        P = scene.prims[i]
        sel = torch.nonzero(hits.prim == i).flatten()
        Mo = matrix_tensor(P.world_from_object_open, device)
        Mc = matrix_tensor(P.world_from_object_close, device)
        deforming = (
            P.kind in ("mesh", "patch")
            and P.mesh is not None
            and (P.mesh.points_open is not None or P.mesh.points_close is not None)
        )
        if deforming:
            g = next(g for g in scene.meshes.geoms if g.prim_index == i)
            gi = scene.meshes.geoms.index(g)
            local_tri = (hits.tri[sel] - scene.mesh_tables.tri_offset[gi]).cpu().numpy()
            b = hits.bary[sel].cpu().numpy().astype(np.float64)
            w = np.stack([1 - b[:, 0] - b[:, 1], b[:, 0], b[:, 1]], -1)
            corners = g.triangles[local_tri]
            po = (w[:, :, None] * g.points_open[corners]).sum(1)
            pc = (w[:, :, None] * g.points_close[corners]).sum(1)
            po_t = torch.as_tensor(po, dtype=torch.float32, device=device)
            pc_t = torch.as_tensor(pc, dtype=torch.float32, device=device)
        else:
            Minv = scene.object_from_world[i]
            pobj = hits.p[sel] @ Minv[:3, :3].T + Minv[:3, 3]
            po_t = pc_t = pobj
        p_open[sel] = po_t @ Mo[:3, :3].T + Mo[:3, 3]
        p_close[sel] = pc_t @ Mc[:3, :3].T + Mc[:3, 3]
    return p_open, p_close


def motion_vectors(
    scene: SceneTables,
    frame: Frame,
    hits: Hits,
    o: torch.Tensor,
    d: torch.Tensor,
    depth: torch.Tensor,
    miss_depth: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Film motion from shutter open to close, px (N, 2), and the depths at open and close, mm (N,).

    ``o``, ``d`` are the primary rays, ``depth`` their depth at the frame time (``miss_depth`` where
    they miss). With a closed shutter nothing moves: zero motion and ``depth`` at both ends.
    """
    motion = torch.zeros(o.shape[0], 2, device=depth.device)
    d_open = depth.clone()
    d_close = depth.clone()
    if frame.camera.shutter.duration > 0:
        miss = hits.prim < 0
        p_open, p_close = shutter_points(scene, hits)
        far = 1e4 * miss_depth
        # Rays that miss: a point (almost) at infinity along the frame's ray, so only the
        # camera's rotation moves it.
        p_open = torch.where(miss[:, None], o + far * d, p_open).to(torch.float64)
        p_close = torch.where(miss[:, None], o + far * d, p_close).to(torch.float64)
        xo, yo, zo = frame.camera_open.project(p_open)
        xc, yc, zc = frame.camera_close.project(p_close)
        motion = torch.stack([xc - xo, yc - yo], -1).to(torch.float32)
        d_open = torch.where(miss, depth, zo.to(torch.float32))
        d_close = torch.where(miss, depth, zc.to(torch.float32))
    return motion, d_open, d_close
