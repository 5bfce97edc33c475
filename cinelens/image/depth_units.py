"""Depth and scene units by name: the one table of millimetres per unit.

``--depth-units``, a file's ``cinelens:depth_units`` attribute (read by
:mod:`cinelens.image.exr_channels`) and the ``depth_units`` cinelens writes for a shot's scene unit
(:mod:`cinelens.image.layers`, through :func:`unit_name`) all use :data:`DEPTH_UNITS_MM`.
"""

from __future__ import annotations

#: Millimetres per unit name (``--depth-units``, ``cinelens:depth_units``, the shot's scene unit).
DEPTH_UNITS_MM: dict[str, float] = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "in": 25.4, "ft": 304.8}


def unit_name(mm_per_unit: float) -> str:
    """``"cm"`` for 10 mm per unit (within a relative 1e-9); ``"<n> mm"`` for a unit without a name."""
    for name, mm in DEPTH_UNITS_MM.items():
        if abs(mm_per_unit - mm) <= 1e-9 * mm:
            return name
    return f"{mm_per_unit:g} mm"
