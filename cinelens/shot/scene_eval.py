"""USD prims -> :mod:`cinelens.scene` values at a time: shapes, meshes, patches, materials, lights.

All unit conversion happens here and in :mod:`cinelens.shot.reader`: ``world_from_object`` is
USD's row-vector ``Gf.Matrix4d`` transposed (column vectors) with the stage's ``metersPerUnit``
folded in, so it maps authored object units to world millimetres.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from cinelens.scene.types import Light, Material, MeshData, PatchData, Primitive, Texture
from cinelens.shot._usd import authored_layer, prim_layer
from cinelens.shot.problems import ShotProblem

#: USD prim type names cinelens renders, and the kind each becomes.
SHAPE_KINDS = {
    "Sphere": "sphere",
    "Cube": "cube",
    "Cylinder": "cylinder",
    "Cone": "cone",
    "Capsule": "capsule",
    "Plane": "plane",
    "Mesh": "mesh",
    "NurbsPatch": "patch",
    "Cylinder_1": "cylinder",
    "Capsule_1": "capsule",
}
LIGHT_TYPES = ("SphereLight", "DistantLight", "RectLight")
#: Typed prims that are understood but draw nothing themselves.
IGNORED_TYPES = {
    "",
    "Xform",
    "Scope",
    "Camera",
    "Material",
    "Shader",
    "NodeGraph",
    "RenderSettings",
    "RenderProduct",
    "RenderVar",
    "RenderPass",
    "GeomSubset",
    "Mesh_subset",
}


def mm_matrix(gf_matrix, mm_per_unit: float) -> np.ndarray:
    """USD row-vector local-to-world matrix -> column-vector, world millimetres, (4, 4) float64."""
    m = np.array(gf_matrix, dtype=np.float64).T
    k = np.diag([mm_per_unit, mm_per_unit, mm_per_unit, 1.0])
    return k @ m


def world_mm(cache, prim, mm_per_unit: float) -> np.ndarray:
    """``mm_matrix`` of a prim's local-to-world transform from an ``XformCache``.

    Raises ValueError (with USD's message) for transforms USD cannot evaluate, e.g. an xformOp
    whose value type does not fit its op, and for NaN / infinite results.
    """
    from cinelens.shot._usd import usd_error_text

    try:
        m = mm_matrix(cache.GetLocalToWorldTransform(prim), mm_per_unit)
    except RuntimeError as e:  # Tf.ErrorException
        raise ValueError(f"invalid transform: {usd_error_text(e)[0]}") from None
    if not np.all(np.isfinite(m)):
        raise ValueError("transform holds NaN or infinite values")
    return m


def flattened(primvar, t):
    """A primvar's values at time t with its indices applied; ValueError for bad indices."""
    values = primvar.Get(t)
    if values is None:
        return None
    indices = primvar.GetIndices(t) if primvar.IsIndexed() else None
    if indices is None or len(indices) == 0:
        return values
    idx = np.asarray(indices, dtype=np.int64)
    if idx.min() < 0 or idx.max() >= len(values):
        bad = int(idx[(idx < 0) | (idx >= len(values))][0])
        raise ValueError(f"index {bad} out of range for {len(values)} values")
    return np.asarray(values)[idx]


def rigid(m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split a column-vector transform into a rigid one (nearest rotation, same origin) and its scales.

    Returns
    -------
    rigid : numpy.ndarray, (4, 4)
    scales : numpy.ndarray, (3,)
        Lengths of the three axis images (the scale along each local axis).
    """
    a = np.asarray(m[:3, :3], dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError("transform holds NaN or infinite values")
    try:
        u, _, vt = np.linalg.svd(a)
    except np.linalg.LinAlgError:
        raise ValueError("transform cannot be decomposed (degenerate)") from None
    r = u @ vt
    out = np.eye(4)
    out[:3, :3] = r
    out[:3, 3] = m[:3, 3]
    return out, np.linalg.norm(a, axis=0)


@dataclass
class Renderable:
    """A prim found at read time that frames will evaluate."""

    path: str
    type_name: str
    kind: str  # shape kind or light kind family ("light")
    surface_id: int


class SceneReader:
    """Evaluates the renderable prims of a stage at given times (owned by a :class:`Shot`)."""

    def __init__(
        self,
        stage,
        root_file: str,
        mm_per_unit: float,
        time_codes_per_second: float,
        purposes: tuple[str, ...],
    ):
        self.stage = stage
        self.root_file = root_file
        self.mm = mm_per_unit
        self.tcps = time_codes_per_second
        self.purposes = purposes

    # -- errors ---------------------------------------------------------------------------
    def _file_of(self, obj) -> str:
        f = None
        try:
            f = authored_layer(obj) if hasattr(obj, "GetPropertyStack") else prim_layer(obj)
        except Exception:  # noqa: BLE001
            f = None
        return _short(f) if f else self.root_file

    def problem(self, detail: str, prim=None, attr=None, frame=None, kind: str = "") -> ShotProblem:
        file = self._file_of(attr if attr is not None else prim) if (attr or prim) else self.root_file
        return ShotProblem(
            detail,
            file=file,
            prim=str(prim.GetPath()) if prim is not None else None,
            attribute=attr.GetName() if attr is not None else None,
            frame=frame,
            kind=kind or detail,
        )

    # -- values ---------------------------------------------------------------------------
    def array(self, prim, attr, t, frame, dtype=np.float64, width: int | None = None, required=True):
        """An array attribute at time t as numpy, shape (N,) or (N, width); None when absent."""
        v = attr.Get(t) if attr else None
        if v is None:
            if required:
                raise self.problem("is not authored (a value is required)", prim, attr, frame, "missing")
            return None
        try:
            a = np.asarray(v, dtype=dtype)
        except (TypeError, ValueError):
            raise self.problem(
                f"has values of the wrong type ({attr.GetTypeName()})", prim, attr, frame, "type"
            ) from None
        if width is not None:
            if a.size == 0:
                a = a.reshape(0, width)
            if a.ndim != 2 or a.shape[1] != width:
                raise self.problem(f"expected {width}-component values", prim, attr, frame, "type")
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise self.problem("holds NaN or infinite values", prim, attr, frame, "nonfinite")
        return a

    def scalar(self, prim, attr, t, frame, *, positive=False, nonnegative=False, default=None) -> float:
        v = attr.Get(t) if attr else None
        if v is None:
            if default is not None:
                return float(default)
            raise self.problem("has no value", prim, attr, frame, "missing")
        try:
            x = float(v)
        except (TypeError, ValueError):
            raise self.problem(f"invalid value {v!r}: expected a number", prim, attr, frame, "type") from None
        if not math.isfinite(x):
            raise self.problem(
                f"invalid value {x!r}: expected a finite number", prim, attr, frame, "nonfinite"
            )
        if positive and not x > 0:
            raise self.problem(f"invalid value {x:g}: expected a number > 0", prim, attr, frame, "range")
        if nonnegative and x < 0:
            raise self.problem(f"invalid value {x:g}: expected a number >= 0", prim, attr, frame, "range")
        return x

    # -- the scene --------------------------------------------------------------------------
    def visible(self, prim, t) -> bool:
        from pxr import UsdGeom

        img = UsdGeom.Imageable(prim)
        return img.ComputeVisibility(t) != UsdGeom.Tokens.invisible

    def primitive(self, r: Renderable, t: float, t_open: float, t_close: float, caches, frame) -> Primitive:
        """Evaluate one shape prim at time t (transforms also at shutter open / close)."""
        from pxr import UsdGeom

        prim = self.stage.GetPrimAtPath(r.path)
        c, c0, c1 = caches
        try:
            w, w0, w1 = (world_mm(cache, prim, self.mm) for cache in (c, c0, c1))
        except ValueError as e:
            raise self.problem(str(e), prim, None, frame, "xform") from None
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(w0)) and np.all(np.isfinite(w1))):
            raise self.problem("transform holds NaN or infinite values", prim, None, frame, "xform")
        gp = UsdGeom.Gprim(prim)
        params: dict = {"double_sided": bool(gp.GetDoubleSidedAttr().Get(t))}
        mesh = patch = None
        k = r.kind
        tn = r.type_name
        if tn == "Sphere":
            params["radius"] = self.scalar(
                prim, UsdGeom.Sphere(prim).GetRadiusAttr(), t, frame, positive=True
            )
        elif tn == "Cube":
            params["size"] = self.scalar(prim, UsdGeom.Cube(prim).GetSizeAttr(), t, frame, positive=True)
        elif tn in ("Cylinder", "Cone", "Capsule"):
            s = getattr(UsdGeom, tn)(prim)
            params["radius"] = self.scalar(prim, s.GetRadiusAttr(), t, frame, positive=True)
            params["height"] = self.scalar(
                prim, s.GetHeightAttr(), t, frame, positive=tn != "Capsule", nonnegative=True
            )
            params["axis"] = str(s.GetAxisAttr().Get(t))
        elif tn in ("Cylinder_1", "Capsule_1"):
            s = getattr(UsdGeom, tn)(prim)
            top = self.scalar(prim, s.GetRadiusTopAttr(), t, frame, positive=True)
            bottom = self.scalar(prim, s.GetRadiusBottomAttr(), t, frame, positive=True)
            if abs(top - bottom) > 1e-9 * max(top, bottom):
                raise self.problem(
                    f"radiusTop {top:g} != radiusBottom {bottom:g}: tapered {tn} is not "
                    "supported (use a Cone or a Mesh)",
                    prim,
                    s.GetRadiusTopAttr(),
                    frame,
                    "tapered",
                )
            params["radius"] = top
            params["height"] = self.scalar(prim, s.GetHeightAttr(), t, frame, nonnegative=True)
            params["axis"] = str(s.GetAxisAttr().Get(t))
        elif tn == "Plane":
            s = UsdGeom.Plane(prim)
            params["width"] = self.scalar(prim, s.GetWidthAttr(), t, frame, positive=True)
            params["length"] = self.scalar(prim, s.GetLengthAttr(), t, frame, positive=True)
            params["axis"] = str(s.GetAxisAttr().Get(t))
        elif tn == "Mesh":
            mesh = self.mesh(prim, t, t_open, t_close, frame)
        elif tn == "NurbsPatch":
            patch = self.patch(prim, t, frame)
        if "axis" in params and params["axis"] not in ("X", "Y", "Z"):
            raise self.problem(
                f"invalid axis {params['axis']!r}: expected X, Y or Z", prim, None, frame, "axis"
            )
        return Primitive(
            surface_id=r.surface_id,
            path=r.path,
            kind=k,
            params=params,
            world_from_object=w,
            material=self.material(prim, t, frame),
            world_from_object_open=w0,
            world_from_object_close=w1,
            mesh=mesh,
            patch=patch,
        )

    def mesh(self, prim, t, t_open, t_close, frame) -> MeshData:
        """Triangulate a ``UsdGeom.Mesh`` (fan per polygon); flatten normals and st to triangle corners."""
        from pxr import UsdGeom

        m = UsdGeom.Mesh(prim)
        pts_attr = m.GetPointsAttr()
        pts = self.array(prim, pts_attr, t, frame, width=3)
        counts = self.array(prim, m.GetFaceVertexCountsAttr(), t, frame, dtype=np.int64)
        idx = self.array(prim, m.GetFaceVertexIndicesAttr(), t, frame, dtype=np.int64)
        if counts.ndim != 1 or idx.ndim != 1:
            raise self.problem(
                "face arrays must be flat int arrays", prim, m.GetFaceVertexCountsAttr(), frame
            )
        if np.any(counts < 0) or counts.sum() != idx.size:
            raise self.problem(
                f"faceVertexCounts sum to {int(counts[counts > 0].sum())} but faceVertexIndices "
                f"has {idx.size} entries",
                prim,
                m.GetFaceVertexCountsAttr(),
                frame,
                "topology",
            )
        if idx.size and (idx.min() < 0 or idx.max() >= len(pts)):
            raise self.problem(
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
            normals = self._flatten(
                prim,
                npv.GetAttr(),
                self._flat(prim, npv, t, frame),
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
            normals = self._flatten(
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
            uv = self._flatten(
                prim,
                st.GetAttr(),
                self._flat(prim, st, t, frame),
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
            a = self.array(prim, pts_attr, t_open, frame, width=3)
            b = self.array(prim, pts_attr, t_close, frame, width=3)
            if len(a) == len(pts) and len(b) == len(pts) and (np.any(a != pts) or np.any(b != pts)):
                p_open, p_close = a, b
        vel_attr = m.GetVelocitiesAttr()
        if p_open is None and vel_attr.HasAuthoredValue():
            vel = self.array(prim, vel_attr, t, frame, width=3, required=False)
            if vel is not None and len(vel) == len(pts) and np.any(vel != 0):
                # velocities are scene units per second; shutter offsets are time codes.
                p_open = pts + vel * ((t_open - t) / self.tcps)
                p_close = pts + vel * ((t_close - t) / self.tcps)
        return MeshData(
            points=pts, triangles=tris, normals=normals, uv=uv, points_open=p_open, points_close=p_close
        )

    def _flat(self, prim, primvar, t, frame):
        try:
            return flattened(primvar, t)
        except ValueError as e:
            raise self.problem(str(e), prim, primvar.GetAttr(), frame, "indices") from None

    def _flatten(
        self, prim, attr, values, interp, face_of_tri, tris, corners, n_points, n_faces, n_fv, width, frame
    ) -> np.ndarray | None:
        if values is None:
            return None
        a = np.asarray(values, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != width:
            raise self.problem(f"expected {width}-component values", prim, attr, frame, "type")
        need = {
            "constant": 1,
            "uniform": n_faces,
            "vertex": n_points,
            "varying": n_points,
            "faceVarying": n_fv,
        }.get(str(interp))
        if need is None:
            raise self.problem(f"unknown interpolation {interp!r}", prim, attr, frame, "interp")
        if len(a) < need:
            raise self.problem(
                f"has {len(a)} values; interpolation {interp!r} needs {need}", prim, attr, frame, "count"
            )
        if not np.all(np.isfinite(a)):
            raise self.problem("holds NaN or infinite values", prim, attr, frame, "nonfinite")
        if interp == "constant":
            return np.broadcast_to(a[0], (len(tris), 3, width)).copy()
        if interp == "uniform":
            return np.repeat(a[face_of_tri][:, None, :], 3, axis=1)
        if interp in ("vertex", "varying"):
            return a[tris]
        return a[corners]

    def patch(self, prim, t, frame) -> PatchData:
        from pxr import UsdGeom

        p = UsdGeom.NurbsPatch(prim)
        pts = self.array(prim, p.GetPointsAttr(), t, frame, width=3)
        nu = int(self.scalar(prim, p.GetUVertexCountAttr(), t, frame, positive=True))
        nv = int(self.scalar(prim, p.GetVVertexCountAttr(), t, frame, positive=True))
        ou = int(self.scalar(prim, p.GetUOrderAttr(), t, frame, positive=True))
        ov = int(self.scalar(prim, p.GetVOrderAttr(), t, frame, positive=True))
        uk = self.array(prim, p.GetUKnotsAttr(), t, frame)
        vk = self.array(prim, p.GetVKnotsAttr(), t, frame)
        if len(pts) != nu * nv:
            raise self.problem(
                f"has {len(pts)} points; uVertexCount x vVertexCount is {nu * nv}",
                prim,
                p.GetPointsAttr(),
                frame,
                "topology",
            )
        for knots, n, o, a in ((uk, nu, ou, p.GetUKnotsAttr()), (vk, nv, ov, p.GetVKnotsAttr())):
            if len(knots) != n + o:
                raise self.problem(
                    f"has {len(knots)} knots; expected vertex count + order = {n + o}",
                    prim,
                    a,
                    frame,
                    "topology",
                )
            if np.any(np.diff(knots) < 0):
                raise self.problem("knots must not decrease", prim, a, frame, "topology")
        wts = self.array(prim, p.GetPointWeightsAttr(), t, frame, required=False)
        if wts is not None and (len(wts) == 0):
            wts = None
        if wts is not None and len(wts) != len(pts):
            raise self.problem(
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

    # -- materials --------------------------------------------------------------------------
    def material(self, prim, t, frame) -> Material:
        """The prim's bound ``UsdPreviewSurface`` material at time t (displayColor if none is bound)."""
        from pxr import UsdGeom, UsdShade

        mat, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
        if not mat:
            out = Material()
            dc = UsdGeom.Gprim(prim).GetDisplayColorPrimvar()
            if dc and dc.HasAuthoredValue():
                v = self._flat(prim, dc, t, frame)
                if v is not None and len(v):
                    out.diffuse_color = np.asarray(v[0], dtype=np.float64)
            return out
        out = Material(path=str(mat.GetPath()))
        surface = mat.ComputeSurfaceSource()
        shader = surface[0] if surface else None
        if not shader or shader.GetIdAttr().Get() != "UsdPreviewSurface":
            return out  # reported once at read time (see Shot.warnings)
        colour = lambda name: self._input(shader, name, t, frame, 3)  # noqa: E731
        number = lambda name: self._input(shader, name, t, frame, 1)  # noqa: E731
        for name, field_name in (
            ("diffuseColor", "diffuse_color"),
            ("specularColor", "specular_color"),
            ("emissiveColor", "emissive_color"),
        ):
            v = colour(name)
            if v is not None:
                setattr(out, field_name, v)
        for name, field_name in (
            ("roughness", "roughness"),
            ("metallic", "metallic"),
            ("opacity", "opacity"),
        ):
            v = number(name)
            if v is not None:
                setattr(out, field_name, v)
        ior = number("ior")
        if isinstance(ior, float):
            out.ior = ior
        sw = number("useSpecularWorkflow")
        out.use_specular_workflow = bool(sw) if isinstance(sw, float) else False
        n = self._input(shader, "normal", t, frame, 3)
        out.normal = n if isinstance(n, Texture) else None
        b = self._input(shader, "cinelens:bump", t, frame, 1)
        out.bump = b if isinstance(b, Texture) else None
        bs = number("cinelens:bumpScale")
        if isinstance(bs, float):
            out.bump_scale = bs
        return out

    def _input(self, shader, name, t, frame, width):
        from pxr import UsdShade

        inp = shader.GetInput(name)
        if not inp:
            return None
        attrs = inp.GetValueProducingAttributes()
        if not attrs:
            return None
        src = attrs[0]
        if UsdShade.Utils.GetType(src.GetName()) == UsdShade.AttributeType.Output:
            up = UsdShade.Shader(src.GetPrim())
            out_name = UsdShade.Utils.GetBaseNameAndType(src.GetName())[0]
            if up and up.GetIdAttr().Get() == "UsdUVTexture":
                return self.texture(up, out_name, t, frame)
            return None  # another node (primvar reader, ...) -> keep the default
        v = src.Get(t)
        if v is None:
            return None
        try:
            a = np.asarray(v, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise self.problem(f"invalid value {v!r}", shader.GetPrim(), src, frame, "type") from None
        if not np.all(np.isfinite(a)):
            raise self.problem("holds NaN or infinite values", shader.GetPrim(), src, frame, "nonfinite")
        if width == 1:
            return float(a[0]) if a.size else None
        return a[:3].copy() if a.size >= 3 else np.full(3, float(a[0]))

    def texture(self, shader, channel, t, frame) -> Texture:
        """A ``UsdUVTexture``: its file resolved relative to the layer that names it, checked to exist."""
        from pxr import Sdf

        prim = shader.GetPrim()
        fin = shader.GetInput("file")
        attrs = fin.GetValueProducingAttributes() if fin else []
        attr = attrs[0] if attrs else (fin.GetAttr() if fin else None)
        ap = attr.Get(t) if attr else None
        if not isinstance(ap, Sdf.AssetPath) or not ap.path:
            raise self.problem("UsdUVTexture has no inputs:file", prim, attr, frame, "texture")
        resolved = ap.resolvedPath
        if not resolved or not os.path.isfile(resolved):
            layer = authored_layer(attr) or ""
            expected = ap.path
            try:
                lyr = Sdf.Layer.Find(layer) if layer else None
                if lyr is not None:
                    expected = Sdf.ComputeAssetPathRelativeToLayer(lyr, ap.path)
            except Exception:  # noqa: BLE001
                pass
            raise self.problem(
                f"texture file @{ap.path}@ not found (looked for {expected})", prim, attr, frame, "texture"
            )

        def token(name, default):
            i = shader.GetInput(name)
            v = i.Get(t) if i else None
            return str(v) if v else default

        def vec4(name, default):
            i = shader.GetInput(name)
            v = i.Get(t) if i else None
            return np.asarray(v, dtype=np.float64).reshape(4) if v is not None else np.array(default, float)

        cs = token("sourceColorSpace", "auto")
        if cs not in ("raw", "sRGB"):
            cs = "raw" if os.path.splitext(resolved)[1].lower() in (".exr", ".hdr", ".tx") else "sRGB"
        wraps = []
        for w in ("wrapS", "wrapT"):
            v = token(w, "useMetadata")
            wraps.append("repeat" if v == "useMetadata" else v)
        for w in wraps:
            if w not in ("repeat", "clamp", "mirror", "black"):
                raise self.problem(
                    f"invalid wrap mode {w!r}: expected repeat, clamp, mirror or black",
                    prim,
                    None,
                    frame,
                    "wrap",
                )
        if channel not in ("rgb", "r", "g", "b", "a"):
            channel = "rgb"
        return Texture(
            path=resolved,
            color_space=cs,
            scale=vec4("scale", (1, 1, 1, 1)),
            bias=vec4("bias", (0, 0, 0, 0)),
            wrap_s=wraps[0],
            wrap_t=wraps[1],
            channel=channel,
        )

    # -- lights ---------------------------------------------------------------------------
    def light(self, r: Renderable, t, cache, frame) -> Light:
        """A ``UsdLux`` light: colour = intensity * 2**exposure * color (* blackbody), size in mm."""
        from pxr import UsdLux

        prim = self.stage.GetPrimAtPath(r.path)
        api = UsdLux.LightAPI(prim)
        intensity = self.scalar(prim, api.GetIntensityAttr(), t, frame, nonnegative=True, default=1.0)
        exposure = self.scalar(prim, api.GetExposureAttr(), t, frame, default=0.0)
        col = api.GetColorAttr().Get(t)
        rgb = np.asarray(col if col is not None else (1.0, 1.0, 1.0), dtype=np.float64)
        if not np.all(np.isfinite(rgb)) or np.any(rgb < 0):
            raise self.problem(
                f"invalid colour {tuple(rgb)}: expected finite values >= 0",
                prim,
                api.GetColorAttr(),
                frame,
                "range",
            )
        if api.GetEnableColorTemperatureAttr().Get(t):
            kelvin = self.scalar(prim, api.GetColorTemperatureAttr(), t, frame, positive=True, default=6500)
            rgb = rgb * np.asarray(UsdLux.BlackbodyTemperatureAsRgb(kelvin), dtype=np.float64)
        color = intensity * 2.0**exposure * rgb
        try:
            w, scales = rigid(world_mm(cache, prim, self.mm))
        except ValueError as e:
            raise self.problem(str(e), prim, None, frame, "xform") from None
        out = Light(
            path=r.path,
            kind="point",
            color=color,
            world_from_light=w,
            normalize=bool(api.GetNormalizeAttr().Get(t)),
        )
        out.surface_id = r.surface_id
        if r.type_name == "SphereLight":
            s = UsdLux.SphereLight(prim)
            radius = self.scalar(prim, s.GetRadiusAttr(), t, frame, nonnegative=True, default=0.5)
            treat = bool(s.GetTreatAsPointAttr().Get(t))
            out.kind = "point" if (radius == 0 or treat) else "sphere"
            out.radius_mm = 0.0 if out.kind == "point" else radius * float(np.mean(scales))
        elif r.type_name == "DistantLight":
            out.kind = "distant"
            out.angle_deg = self.scalar(
                prim, UsdLux.DistantLight(prim).GetAngleAttr(), t, frame, nonnegative=True, default=0.53
            )
        else:
            s = UsdLux.RectLight(prim)
            out.kind = "rect"
            out.width_mm = self.scalar(prim, s.GetWidthAttr(), t, frame, positive=True, default=1) * scales[0]
            out.height_mm = (
                self.scalar(prim, s.GetHeightAttr(), t, frame, positive=True, default=1) * scales[1]
            )
        return out


def _short(path: str) -> str:
    """A path relative to the working directory when that is shorter."""
    try:
        rel = os.path.relpath(path)
    except ValueError:
        return path
    return rel if len(rel) < len(path) and not rel.startswith("../../") else path
