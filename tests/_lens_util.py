"""Lens helpers shared by tests and benchmarks: the depth at which a lens blurs by a given CoC."""

from __future__ import annotations


def depth_for_coc_radius(lens, filmback, radius_px: float, front: bool, film: str = "fixed-fov") -> float:
    """The depth (mm) in front of (``front``) or behind the focus distance at which ``lens`` on
    ``filmback`` has a CoC radius of ``radius_px`` (bisection on ``Lens.coc_radius_px``; behind focus up
    to 1e7 mm, where the radius nears its value at infinity)."""
    lo, hi = (lens.focal_length_mm * 1.2, lens.focus_distance_mm) if front else (lens.focus_distance_mm, 1e7)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        bigger = float(lens.coc_radius_px(mid, filmback, film)) > radius_px
        lo, hi = ((mid, hi) if bigger else (lo, mid)) if front else ((lo, mid) if bigger else (mid, hi))
    return 0.5 * (lo + hi)
