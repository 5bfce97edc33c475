"""What a shot holds: one traversal at read time finds the prims frames will evaluate.

Shapes and lights get stable surface ids (:func:`cinelens.shot.ids.assign_ids`); what is in the
shot but not rendered (unsupported prim types, subdivision cages, trim curves, non-preview
materials, unknown ``cinelens:`` attributes) becomes a warning line.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pxr import Usd, UsdGeom, UsdShade

from cinelens.shot.attributes import OTHER_NAMES, SETTINGS_BY_NAME, unknown_names
from cinelens.shot.ids import assign_ids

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
#: Prim types whose children are not traversed (shading networks, render settings, instancers).
_PRUNED_TYPES = (
    "Material",
    "Shader",
    "NodeGraph",
    "PointInstancer",
    "RenderSettings",
    "RenderProduct",
    "RenderVar",
)


@dataclass
class Renderable:
    """A prim found at read time that frames will evaluate."""

    path: str
    type_name: str
    kind: str  # shape kind or light kind family ("light")
    surface_id: int


@dataclass
class Inventory:
    """The renderable prims of a shot and what it holds that is not rendered.

    Attributes
    ----------
    shapes, lights : list of Renderable
        In traversal order.
    path_to_id : dict
        Surface id of every shape and light prim path, in sorted path order.
    warnings : list of str
    """

    shapes: list[Renderable] = field(default_factory=list)
    lights: list[Renderable] = field(default_factory=list)
    path_to_id: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)


def take_inventory(stage, camera_prim, purposes: tuple[str, ...], file: str) -> Inventory:
    """Traverse the stage (instance proxies included) for the shapes and lights of ``purposes``."""
    unsupported: dict[str, list[str]] = {}
    shapes: list[tuple[str, str, str]] = []
    lights: list[tuple[str, str]] = []
    cage_meshes: list[str] = []
    trimmed: list[str] = []
    odd_materials: set[str] = set()
    pred = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
    it = iter(Usd.PrimRange(stage.GetPseudoRoot(), pred))
    next(it)  # the pseudo-root
    for q in it:
        tn = str(q.GetTypeName())
        if tn in _PRUNED_TYPES:
            if tn == "PointInstancer":
                unsupported.setdefault(tn, []).append(str(q.GetPath()))
            it.PruneChildren()
            continue
        if tn in IGNORED_TYPES:
            continue
        if tn in SHAPE_KINDS:
            if str(UsdGeom.Imageable(q).ComputePurpose()) not in purposes:
                continue
            shapes.append((str(q.GetPath()), tn, SHAPE_KINDS[tn]))
            if tn == "Mesh" and UsdGeom.Mesh(q).GetSubdivisionSchemeAttr().Get() != UsdGeom.Tokens.none:
                cage_meshes.append(str(q.GetPath()))
            if tn == "NurbsPatch" and UsdGeom.NurbsPatch(q).GetTrimCurveCountsAttr().HasAuthoredValue():
                trimmed.append(str(q.GetPath()))
            _note_material(q, odd_materials)
        elif tn in LIGHT_TYPES:
            if str(UsdGeom.Imageable(q).ComputePurpose()) not in purposes:
                continue
            lights.append((str(q.GetPath()), tn))
        else:
            unsupported.setdefault(tn or "(untyped)", []).append(str(q.GetPath()))
    warns: list[str] = []
    if unsupported:
        parts = [
            f"{tn} ({len(ps)}: {', '.join(ps[:3])}{', ...' if len(ps) > 3 else ''})"
            for tn, ps in sorted(unsupported.items())
        ]
        warns.append(f"{file}: unsupported prim types are not rendered: " + "; ".join(parts))
    if cage_meshes:
        warns.append(
            f"{file}: subdivision meshes are rendered as their polygon cage (author "
            f'subdivisionScheme = "none" to silence this): {", ".join(cage_meshes[:5])}'
            + (", ..." if len(cage_meshes) > 5 else "")
        )
    if trimmed:
        warns.append(f"{file}: NurbsPatch trim curves are ignored: {', '.join(trimmed[:5])}")
    if odd_materials:
        warns.append(
            f"{file}: materials without a UsdPreviewSurface surface render as default grey: "
            + ", ".join(sorted(odd_materials))
        )
    unknown = unknown_names(camera_prim)
    if unknown:
        warns.append(
            f"{file}: <{camera_prim.GetPath()}>: unknown cinelens attributes ignored: {', '.join(unknown)} "
            f"(known: {', '.join(SETTINGS_BY_NAME)}, {', '.join(OTHER_NAMES)})"
        )
    ids = assign_ids([s[0] for s in shapes] + [lg[0] for lg in lights])
    return Inventory(
        shapes=[Renderable(pth, tn, kind, ids[pth]) for pth, tn, kind in shapes],
        lights=[Renderable(pth, tn, "light", ids[pth]) for pth, tn in lights],
        path_to_id=ids,
        warnings=warns,
    )


def _note_material(prim, odd: set[str]) -> None:
    mat, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
    if not mat:
        return
    src = mat.ComputeSurfaceSource()
    shader = src[0] if src else None
    if not shader or shader.GetIdAttr().Get() != "UsdPreviewSurface":
        odd.add(str(mat.GetPath()))
