"""USD prims -> :mod:`cinelens.scene` values at a time: the shapes and lights of a shot's frames.

Shape parameters stay in object units; ``world_from_object`` maps them to world millimetres
(:mod:`cinelens.shot.transforms`). Meshes and patches are :mod:`cinelens.shot.meshes`, materials
:mod:`cinelens.shot.materials`, lights :mod:`cinelens.shot.lights`.
"""

from __future__ import annotations

import numpy as np
from pxr import UsdGeom

from cinelens.scene.types import Light, Primitive
from cinelens.shot.inventory import Renderable
from cinelens.shot.lights import read_light
from cinelens.shot.materials import read_material
from cinelens.shot.meshes import read_mesh, read_patch
from cinelens.shot.transforms import world_mm
from cinelens.shot.values import AttributeReader

#: Largest shape dimension (radius, size, height, width, length) in world mm: 1e15 mm, a million
#: kilometres (the tracer squares it in float32, whose range ends at 3.4e38).
MAX_SHAPE_MM = 1e15


class SceneReader:
    """Evaluates the renderable prims of a stage at given times (owned by a :class:`~cinelens.shot.Shot`).

    Parameters
    ----------
    stage : Usd.Stage
    values : AttributeReader
        Reads (and locates the problems of) every attribute.
    mm_per_unit : float
        Millimetres per scene unit.
    time_codes_per_second : float
    """

    def __init__(self, stage, values: AttributeReader, mm_per_unit: float, time_codes_per_second: float):
        self.stage = stage
        self.values = values
        self.mm_per_unit = mm_per_unit
        self.tcps = time_codes_per_second

    def visible(self, r: Renderable, t: float) -> bool:
        """Whether the prim is visible at time ``t`` (``visibility`` of it and its ancestors)."""
        img = UsdGeom.Imageable(self.stage.GetPrimAtPath(r.path))
        return img.ComputeVisibility(t) != UsdGeom.Tokens.invisible

    def primitive(self, r: Renderable, t: float, t_open: float, t_close: float, caches, frame) -> Primitive:
        """Evaluate one shape prim at time t (transforms also at shutter open / close)."""
        prim = self.stage.GetPrimAtPath(r.path)
        c, c0, c1 = caches
        try:
            w, w0, w1 = (world_mm(cache, prim, self.mm_per_unit) for cache in (c, c0, c1))
        except ValueError as e:
            raise self.values.problem(str(e), prim, None, frame, "xform") from None
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(w0)) and np.all(np.isfinite(w1))):
            raise self.values.problem("transform holds NaN or infinite values", prim, None, frame, "xform")
        gp = UsdGeom.Gprim(prim)
        params: dict = {"double_sided": bool(gp.GetDoubleSidedAttr().Get(t))}
        mesh = patch = None
        k = r.kind
        tn = r.type_name
        if tn == "Sphere":
            params["radius"] = self.values.number(
                prim, UsdGeom.Sphere(prim).GetRadiusAttr(), t, frame, positive=True
            )
        elif tn == "Cube":
            params["size"] = self.values.number(
                prim, UsdGeom.Cube(prim).GetSizeAttr(), t, frame, positive=True
            )
        elif tn in ("Cylinder", "Cone", "Capsule"):
            s = getattr(UsdGeom, tn)(prim)
            params["radius"] = self.values.number(prim, s.GetRadiusAttr(), t, frame, positive=True)
            params["height"] = self.values.number(
                prim, s.GetHeightAttr(), t, frame, positive=tn != "Capsule", nonnegative=True
            )
            params["axis"] = str(s.GetAxisAttr().Get(t))
        elif tn in ("Cylinder_1", "Capsule_1"):
            s = getattr(UsdGeom, tn)(prim)
            top = self.values.number(prim, s.GetRadiusTopAttr(), t, frame, positive=True)
            bottom = self.values.number(prim, s.GetRadiusBottomAttr(), t, frame, positive=True)
            if abs(top - bottom) > 1e-9 * max(top, bottom):
                raise self.values.problem(
                    f"radiusTop {top:g} != radiusBottom {bottom:g}: tapered {tn} is not "
                    "supported (use a Cone or a Mesh)",
                    prim,
                    s.GetRadiusTopAttr(),
                    frame,
                    "tapered",
                )
            params["radius"] = top
            params["height"] = self.values.number(prim, s.GetHeightAttr(), t, frame, nonnegative=True)
            params["axis"] = str(s.GetAxisAttr().Get(t))
        elif tn == "Plane":
            s = UsdGeom.Plane(prim)
            params["width"] = self.values.number(prim, s.GetWidthAttr(), t, frame, positive=True)
            params["length"] = self.values.number(prim, s.GetLengthAttr(), t, frame, positive=True)
            params["axis"] = str(s.GetAxisAttr().Get(t))
        elif tn == "Mesh":
            mesh = read_mesh(self.values, prim, t, t_open, t_close, frame, self.tcps)
        elif tn == "NurbsPatch":
            patch = read_patch(self.values, prim, t, frame)
        if "axis" in params and params["axis"] not in ("X", "Y", "Z"):
            raise self.values.problem(
                f"invalid axis {params['axis']!r}: expected X, Y or Z", prim, None, frame, "axis"
            )
        for name, v in params.items():
            size_mm = abs(v) * self.mm_per_unit if isinstance(v, float) else 0.0
            if size_mm > MAX_SHAPE_MM:
                raise self.values.problem(
                    f"{name} {v:g} is {size_mm:g} mm: at most {MAX_SHAPE_MM:g} mm is supported "
                    "(the tracer intersects in float32, where its square would overflow)",
                    prim,
                    None,
                    frame,
                    "range",
                )
        return Primitive(
            surface_id=r.surface_id,
            path=r.path,
            kind=k,
            params=params,
            world_from_object=w,
            material=read_material(self.values, prim, t, frame),
            world_from_object_open=w0,
            world_from_object_close=w1,
            mesh=mesh,
            patch=patch,
        )

    def light(self, r: Renderable, t: float, cache, frame) -> Light:
        """Evaluate one light prim at time t (``cache``: an ``XformCache`` at t)."""
        prim = self.stage.GetPrimAtPath(r.path)
        return read_light(self.values, prim, r.surface_id, t, cache, frame, self.mm_per_unit)
