"""``UsdLux`` lights -> :class:`~cinelens.scene.types.Light` at a time, in world millimetres."""

from __future__ import annotations

import numpy as np
from pxr import UsdLux

from cinelens.scene.types import Light
from cinelens.shot.transforms import rigid, world_mm
from cinelens.shot.values import AttributeReader


def read_light(reader: AttributeReader, prim, surface_id: int, t, cache, frame, mm_per_unit: float) -> Light:
    """A ``UsdLux`` light: colour = intensity * 2**exposure * color (* blackbody), size in mm.

    Parameters
    ----------
    reader : AttributeReader
    prim : Usd.Prim
        A ``SphereLight``, ``DistantLight`` or ``RectLight``.
    surface_id : int
    t : float
        USD time code.
    cache : UsdGeom.XformCache
        At ``t``.
    frame : float
        The frame named in problems.
    mm_per_unit : float
    """
    type_name = str(prim.GetTypeName())
    api = UsdLux.LightAPI(prim)
    intensity = reader.number(prim, api.GetIntensityAttr(), t, frame, nonnegative=True, default=1.0)
    exposure = reader.number(prim, api.GetExposureAttr(), t, frame, default=0.0)
    col = api.GetColorAttr().Get(t)
    try:
        rgb = np.asarray(col if col is not None else (1.0, 1.0, 1.0), dtype=np.float64).reshape(3)
    except (TypeError, ValueError):
        raise reader.problem(
            f"invalid colour {col!r}: expected three numbers", prim, api.GetColorAttr(), frame, "type"
        ) from None
    if not np.all(np.isfinite(rgb)) or np.any(rgb < 0):
        raise reader.problem(
            f"invalid colour {tuple(rgb)}: expected finite values >= 0",
            prim,
            api.GetColorAttr(),
            frame,
            "range",
        )
    if api.GetEnableColorTemperatureAttr().Get(t):
        kelvin = reader.number(prim, api.GetColorTemperatureAttr(), t, frame, positive=True, default=6500)
        rgb = rgb * np.asarray(UsdLux.BlackbodyTemperatureAsRgb(kelvin), dtype=np.float64)
    color = intensity * 2.0**exposure * rgb
    try:
        w, scales = rigid(world_mm(cache, prim, mm_per_unit))
    except ValueError as e:
        raise reader.problem(str(e), prim, None, frame, "xform") from None
    out = Light(
        path=str(prim.GetPath()),
        kind="point",
        color=color,
        world_from_light=w,
        normalize=bool(api.GetNormalizeAttr().Get(t)),
    )
    out.surface_id = surface_id
    if type_name == "SphereLight":
        s = UsdLux.SphereLight(prim)
        radius = reader.number(prim, s.GetRadiusAttr(), t, frame, nonnegative=True, default=0.5)
        treat = bool(s.GetTreatAsPointAttr().Get(t))
        out.kind = "point" if (radius == 0 or treat) else "sphere"
        out.radius_mm = 0.0 if out.kind == "point" else radius * float(np.mean(scales))
    elif type_name == "DistantLight":
        out.kind = "distant"
        out.angle_deg = reader.number(
            prim, UsdLux.DistantLight(prim).GetAngleAttr(), t, frame, nonnegative=True, default=0.53
        )
    else:
        s = UsdLux.RectLight(prim)
        out.kind = "rect"
        out.width_mm = reader.number(prim, s.GetWidthAttr(), t, frame, positive=True, default=1) * scales[0]
        out.height_mm = reader.number(prim, s.GetHeightAttr(), t, frame, positive=True, default=1) * scales[1]
    return out
