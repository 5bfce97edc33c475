"""``UsdGeom.Mesh`` and ``UsdGeom.NurbsPatch`` prims -> :class:`~cinelens.scene.types.MeshData` /
:class:`~cinelens.scene.types.PatchData` at a time, in object units (checked topology).

Meshes are fan-triangulated (``holeIndices`` dropped, ``leftHanded`` winding flipped); normals and
texture coordinates, indexed or not, are flattened from any interpolation to triangle corners.
"""

from __future__ import annotations

import numpy as np
from pxr import UsdGeom

from cinelens.scene.types import MeshData, PatchData
from cinelens.shot.values import AttributeReader


def read_mesh(
    reader: AttributeReader, prim, t, t_open, t_close, frame, time_codes_per_second: float
) -> MeshData:
    """Triangulate a ``UsdGeom.Mesh`` (fan per polygon); flatten normals and st to triangle corners."""
    m = UsdGeom.Mesh(prim)
    pts_attr = m.GetPointsAttr()
    pts = reader.array(prim, pts_attr, t, frame, width=3)
    counts = reader.array(prim, m.GetFaceVertexCountsAttr(), t, frame, dtype=np.int64)
    idx = reader.array(prim, m.GetFaceVertexIndicesAttr(), t, frame, dtype=np.int64)
    if counts.ndim != 1 or idx.ndim != 1:
        raise reader.problem("face arrays must be flat int arrays", prim, m.GetFaceVertexCountsAttr(), frame)
    if np.any(counts < 0) or counts.sum() != idx.size:
        raise reader.problem(
            f"faceVertexCounts sum to {int(counts[counts > 0].sum())} but faceVertexIndices "
            f"has {idx.size} entries",
            prim,
            m.GetFaceVertexCountsAttr(),
            frame,
            "topology",
        )
    if idx.size and (idx.min() < 0 or idx.max() >= len(pts)):
        raise reader.problem(
            f"index {int(idx.max() if idx.max() >= len(pts) else idx.min())} out of range "
            f"for {len(pts)} points",
            prim,
            m.GetFaceVertexIndicesAttr(),
            frame,
            "topology",
        )
    n_faces = counts.size
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64) if n_faces else counts
    keep = counts >= 3
    holes = m.GetHoleIndicesAttr().Get(t)
    if holes is not None and len(holes):
        h = np.asarray(holes, dtype=np.int64)
        keep[h[(h >= 0) & (h < n_faces)]] = False
    faces = np.nonzero(keep)[0]
    ntri = counts[faces] - 2
    face_of_tri = np.repeat(faces, ntri)
    first = np.repeat(np.cumsum(ntri) - ntri, ntri)
    kk = np.arange(int(ntri.sum()), dtype=np.int64) - first
    c0 = starts[face_of_tri]
    c1 = c0 + kk + 1
    c2 = c0 + kk + 2
    if m.GetOrientationAttr().Get(t) == UsdGeom.Tokens.leftHanded:
        c1, c2 = c2, c1
    corners = np.stack([c0, c1, c2], axis=1)  # face-vertex (faceVarying) indices
    tris = idx[corners]
    pv_api = UsdGeom.PrimvarsAPI(prim)
    subdiv = m.GetSubdivisionSchemeAttr().Get(t)
    normals = None
    npv = pv_api.GetPrimvar("normals")
    if npv and npv.HasAuthoredValue():
        normals = _flatten(
            reader,
            prim,
            npv.GetAttr(),
            reader.primvar(prim, npv, t, frame),
            npv.GetInterpolation(),
            face_of_tri,
            tris,
            corners,
            len(pts),
            n_faces,
            idx.size,
            3,
            frame,
        )
    elif m.GetNormalsAttr().HasAuthoredValue() and subdiv == UsdGeom.Tokens.none:
        normals = _flatten(
            reader,
            prim,
            m.GetNormalsAttr(),
            m.GetNormalsAttr().Get(t),
            m.GetNormalsInterpolation(),
            face_of_tri,
            tris,
            corners,
            len(pts),
            n_faces,
            idx.size,
            3,
            frame,
        )
    uv = None
    st = pv_api.GetPrimvar("st")
    if not (st and st.HasAuthoredValue()):
        st = next(
            (
                p
                for p in pv_api.GetPrimvarsWithAuthoredValues()
                if str(p.GetTypeName().role) == "TextureCoordinate"
            ),
            None,
        )
    if st:
        uv = _flatten(
            reader,
            prim,
            st.GetAttr(),
            reader.primvar(prim, st, t, frame),
            st.GetInterpolation(),
            face_of_tri,
            tris,
            corners,
            len(pts),
            n_faces,
            idx.size,
            2,
            frame,
        )
    p_open = p_close = None
    if pts_attr.ValueMightBeTimeVarying():
        a = reader.array(prim, pts_attr, t_open, frame, width=3)
        b = reader.array(prim, pts_attr, t_close, frame, width=3)
        if len(a) == len(pts) and len(b) == len(pts) and (np.any(a != pts) or np.any(b != pts)):
            p_open, p_close = a, b
    vel_attr = m.GetVelocitiesAttr()
    if p_open is None and vel_attr.HasAuthoredValue():
        vel = reader.array(prim, vel_attr, t, frame, width=3, required=False)
        if vel is not None and len(vel) == len(pts) and np.any(vel != 0):
            # velocities are scene units per second; shutter offsets are time codes.
            p_open = pts + vel * ((t_open - t) / time_codes_per_second)
            p_close = pts + vel * ((t_close - t) / time_codes_per_second)
    return MeshData(
        points=pts, triangles=tris, normals=normals, uv=uv, points_open=p_open, points_close=p_close
    )


def _flatten(
    reader: AttributeReader,
    prim,
    attr,
    values,
    interp,
    face_of_tri,
    tris,
    corners,
    n_points,
    n_faces,
    n_fv,
    width,
    frame,
) -> np.ndarray | None:
    if values is None:
        return None
    try:
        a = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise reader.problem(
            f"has values of the wrong type ({attr.GetTypeName()})", prim, attr, frame, "type"
        ) from None
    if a.ndim != 2 or a.shape[1] != width:
        raise reader.problem(f"expected {width}-component values", prim, attr, frame, "type")
    need = {
        "constant": 1,
        "uniform": n_faces,
        "vertex": n_points,
        "varying": n_points,
        "faceVarying": n_fv,
    }.get(str(interp))
    if need is None:
        raise reader.problem(f"unknown interpolation {interp!r}", prim, attr, frame, "interp")
    if len(a) < need:
        raise reader.problem(
            f"has {len(a)} values; interpolation {interp!r} needs {need}", prim, attr, frame, "count"
        )
    if not np.all(np.isfinite(a)):
        raise reader.problem("holds NaN or infinite values", prim, attr, frame, "nonfinite")
    if interp == "constant":
        return np.broadcast_to(a[0], (len(tris), 3, width)).copy()
    if interp == "uniform":
        return np.repeat(a[face_of_tri][:, None, :], 3, axis=1)
    if interp in ("vertex", "varying"):
        return a[tris]
    return a[corners]


def read_patch(reader: AttributeReader, prim, t, frame) -> PatchData:
    """A ``UsdGeom.NurbsPatch``: points, counts, orders, knots (checked), weights and ranges."""
    p = UsdGeom.NurbsPatch(prim)
    pts = reader.array(prim, p.GetPointsAttr(), t, frame, width=3)
    nu = int(reader.number(prim, p.GetUVertexCountAttr(), t, frame, positive=True))
    nv = int(reader.number(prim, p.GetVVertexCountAttr(), t, frame, positive=True))
    ou = int(reader.number(prim, p.GetUOrderAttr(), t, frame, positive=True))
    ov = int(reader.number(prim, p.GetVOrderAttr(), t, frame, positive=True))
    uk = reader.array(prim, p.GetUKnotsAttr(), t, frame)
    vk = reader.array(prim, p.GetVKnotsAttr(), t, frame)
    if len(pts) != nu * nv:
        raise reader.problem(
            f"has {len(pts)} points; uVertexCount x vVertexCount is {nu * nv}",
            prim,
            p.GetPointsAttr(),
            frame,
            "topology",
        )
    for knots, n, o, a in ((uk, nu, ou, p.GetUKnotsAttr()), (vk, nv, ov, p.GetVKnotsAttr())):
        if len(knots) != n + o:
            raise reader.problem(
                f"has {len(knots)} knots; expected vertex count + order = {n + o}",
                prim,
                a,
                frame,
                "topology",
            )
        if np.any(np.diff(knots) < 0):
            raise reader.problem("knots must not decrease", prim, a, frame, "topology")
    wts = reader.array(prim, p.GetPointWeightsAttr(), t, frame, required=False)
    if wts is not None and (len(wts) == 0):
        wts = None
    if wts is not None and len(wts) != len(pts):
        raise reader.problem(
            f"has {len(wts)} weights for {len(pts)} points",
            prim,
            p.GetPointWeightsAttr(),
            frame,
            "topology",
        )
    ur = p.GetURangeAttr().Get(t)
    vr = p.GetVRangeAttr().Get(t)
    return PatchData(
        points=pts,
        u_count=nu,
        v_count=nv,
        u_order=ou,
        v_order=ov,
        u_knots=uk,
        v_knots=vk,
        weights=wts,
        u_range=tuple(map(float, ur)) if ur is not None else None,
        v_range=tuple(map(float, vr)) if vr is not None else None,
    )
