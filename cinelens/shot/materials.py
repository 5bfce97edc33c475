"""``UsdShade`` materials -> :class:`~cinelens.scene.types.Material` at a time.

A bound ``UsdPreviewSurface`` gives the inputs (constants, or ``UsdUVTexture`` files resolved
relative to the layer that names them and checked to exist); without a binding the prim's
``displayColor`` is the diffuse colour.
"""

from __future__ import annotations

import os

import numpy as np
from pxr import Sdf, UsdGeom, UsdShade

from cinelens.scene.types import Material, Texture
from cinelens.shot._usd import authored_layer
from cinelens.shot.values import AttributeReader


def read_material(reader: AttributeReader, prim, t, frame) -> Material:
    """The prim's bound ``UsdPreviewSurface`` material at time t (displayColor if none is bound)."""
    mat, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
    if not mat:
        out = Material()
        dc = UsdGeom.Gprim(prim).GetDisplayColorPrimvar()
        if dc and dc.HasAuthoredValue():
            v = reader.primvar(prim, dc, t, frame)
            if v is not None and len(v):
                out.diffuse_color = np.asarray(v[0], dtype=np.float64)
        return out
    out = Material(path=str(mat.GetPath()))
    surface = mat.ComputeSurfaceSource()
    shader = surface[0] if surface else None
    if not shader or shader.GetIdAttr().Get() != "UsdPreviewSurface":
        return out  # reported once at read time (see Shot.warnings)
    colour = lambda name: _input(reader, shader, name, t, frame, 3)  # noqa: E731
    number = lambda name: _input(reader, shader, name, t, frame, 1)  # noqa: E731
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
    n = _input(reader, shader, "normal", t, frame, 3)
    out.normal = n if isinstance(n, Texture) else None
    b = _input(reader, shader, "cinelens:bump", t, frame, 1)
    out.bump = b if isinstance(b, Texture) else None
    bs = number("cinelens:bumpScale")
    if isinstance(bs, float):
        out.bump_scale = bs
    return out


def _input(reader: AttributeReader, shader, name, t, frame, width):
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
            return read_texture(reader, up, out_name, t, frame)
        return None  # another node (primvar reader, ...) -> keep the default
    v = src.Get(t)
    if v is None:
        return None
    try:
        a = np.asarray(v, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise reader.problem(f"invalid value {v!r}", shader.GetPrim(), src, frame, "type") from None
    if not np.all(np.isfinite(a)):
        raise reader.problem("holds NaN or infinite values", shader.GetPrim(), src, frame, "nonfinite")
    if width == 1:
        return float(a[0]) if a.size else None
    return a[:3].copy() if a.size >= 3 else np.full(3, float(a[0]))


def read_texture(reader: AttributeReader, shader, channel, t, frame) -> Texture:
    """A ``UsdUVTexture``: its file resolved relative to the layer that names it, checked to exist."""
    prim = shader.GetPrim()
    fin = shader.GetInput("file")
    attrs = fin.GetValueProducingAttributes() if fin else []
    attr = attrs[0] if attrs else (fin.GetAttr() if fin else None)
    ap = attr.Get(t) if attr else None
    if not isinstance(ap, Sdf.AssetPath) or not ap.path:
        raise reader.problem("UsdUVTexture has no inputs:file", prim, attr, frame, "texture")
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
        raise reader.problem(
            f"texture file @{ap.path}@ not found (looked for {expected})", prim, attr, frame, "texture"
        )

    def token(name, default):
        i = shader.GetInput(name)
        v = i.Get(t) if i else None
        return str(v) if v else default

    def vec4(name, default):
        i = shader.GetInput(name)
        v = i.Get(t) if i else None
        if v is None:
            return np.array(default, float)
        try:
            return np.asarray(v, dtype=np.float64).reshape(4)
        except (TypeError, ValueError):
            raise reader.problem(
                f"invalid value {v!r}: expected four numbers", shader.GetPrim(), i.GetAttr(), frame, "type"
            ) from None

    cs = token("sourceColorSpace", "auto")
    if cs not in ("raw", "sRGB"):
        cs = "raw" if os.path.splitext(resolved)[1].lower() in (".exr", ".hdr", ".tx") else "sRGB"
    wraps = []
    for w in ("wrapS", "wrapT"):
        v = token(w, "useMetadata")
        wraps.append("repeat" if v == "useMetadata" else v)
    for w in wraps:
        if w not in ("repeat", "clamp", "mirror", "black"):
            raise reader.problem(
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
