"""The USD side of the ``cinelens:`` camera attributes: reading :data:`~cinelens.scene.settings.SETTINGS`
from a camera prim into a :class:`~cinelens.scene.settings.ShotSettings`, and the names cinelens knows.

The table itself (names, types, units, defaults, ranges) is :mod:`cinelens.scene.settings`, which
has no ``pxr`` so that ``filters/``, ``render.py`` and the CLI can read it.
"""

from __future__ import annotations

from typing import Any

from pxr import Sdf

from cinelens.scene.settings import SETTINGS, Setting, ShotSettings
from cinelens.shot.problems import RAISE, ProblemBuilder, ProblemCollector, RaiseFirst
from cinelens.shot.values import tidy

#: The relationship that makes the focus follow a prim (focus tracking).
FOCUS_TARGET = "cinelens:focusTarget"
#: Optional point, in the focus target's object space (authored units), to focus on instead of
#: the centre of its bounding box.
FOCUS_TARGET_POINT = "cinelens:focusTarget:point"

SETTINGS_BY_NAME: dict[str, Setting] = {s.usd_name: s for s in SETTINGS}

#: ``cinelens:`` properties on the camera that are not settings but are understood.
OTHER_NAMES = (FOCUS_TARGET, FOCUS_TARGET_POINT)


def unknown_names(camera_prim) -> list[str]:
    """The camera's ``cinelens:`` properties that cinelens does not know (typos), in USD's order."""
    return [
        a.GetName()
        for a in camera_prim.GetPropertiesInNamespace("cinelens")
        if a.GetName() not in SETTINGS_BY_NAME and a.GetName() not in OTHER_NAMES
    ]


def _type_fits(s: Setting, type_name) -> bool:
    """Whether an attribute of USD type ``type_name`` can hold setting ``s``."""
    return (
        type_name == Sdf.ValueTypeNames.Find(s.sdf_type)
        or (s.sdf_type == "float" and type_name in (Sdf.ValueTypeNames.Double, Sdf.ValueTypeNames.Half))
        or (s.sdf_type == "color3f" and str(type_name) in ("float3", "double3", "color3d", "vector3f"))
        or (s.sdf_type == "token" and type_name == Sdf.ValueTypeNames.String)
    )


def _python_value(s: Setting, v, attr) -> Any:
    """An authored USD value as the setting's Python type (float32 noise undone)."""
    if s.sdf_type == "color3f":
        type_name = str(attr.GetTypeName())
        return tuple(tidy(float(c), attr) if type_name == "color3f" else float(c) for c in v)
    if s.sdf_type == "float":
        return tidy(float(v), attr)
    if s.sdf_type == "int":
        return int(v)
    if s.sdf_type == "bool":
        return bool(v)
    return str(v)


def read_settings(
    camera_prim,
    t: float,
    frame: float,
    problem: ProblemBuilder,
    problems: RaiseFirst | ProblemCollector = RAISE,
) -> ShotSettings:
    """The camera's ``cinelens:`` settings at time code ``t`` (defaults where not authored).

    A value of the wrong type or out of range is a problem naming the attribute and ``frame``;
    a collector gets the setting's default instead.
    """
    out: dict[str, Any] = {}
    for s in SETTINGS:
        attr = camera_prim.GetAttribute(s.usd_name)
        if not attr or not attr.HasValue():
            out[s.key] = s.default
            continue
        tn = attr.GetTypeName()
        if not _type_fits(s, tn):
            wrong = problem(
                f"has type {tn}; expected {s.sdf_type}", prim=camera_prim, attr=attr, frame=frame, kind="type"
            )
            out[s.key] = problems.report(wrong, s.default)
            continue
        v = attr.Get(t)
        if v is None:
            out[s.key] = s.default
            continue
        v = _python_value(s, v, attr)
        why = s.check(v)
        if why:
            v = problems.report(
                problem(why, prim=camera_prim, attr=attr, frame=frame, kind="range"), s.default
            )
        out[s.key] = v
    return ShotSettings(**out)
